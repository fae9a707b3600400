//! A minimal mutable XML tree: just enough to read the robosuite MJCF files, edit them
//! (the gripper fixes, absolute mesh paths, dropping visual meshes) and write the merged
//! scene back out as text for MuJoCo's compiler. Comments and processing instructions are
//! dropped; text content is kept only where MJCF uses it (nowhere in these assets).

use std::fmt::Write as _;
use xml::reader::{EventReader, XmlEvent};

/// One element: name, attributes in file order, children.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct Element {
    pub name: String,
    pub attrs: Vec<(String, String)>,
    pub children: Vec<Element>,
}

impl Element {
    /// An element with attributes.
    pub fn new(name: &str, attrs: &[(&str, &str)]) -> Self {
        Self {
            name: name.to_string(),
            attrs: attrs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect(),
            children: Vec::new(),
        }
    }

    /// Parse a whole document and return its root element.
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut stack: Vec<Element> = Vec::new();
        let mut root: Option<Element> = None;
        for event in EventReader::from_str(text) {
            match event.map_err(|e| e.to_string())? {
                XmlEvent::StartElement { name, attributes, .. } => {
                    let attrs = attributes.into_iter().map(|a| (a.name.local_name, a.value)).collect();
                    stack.push(Element { name: name.local_name, attrs, children: Vec::new() });
                }
                XmlEvent::EndElement { .. } => {
                    let done = stack.pop().ok_or("unbalanced end tag")?;
                    match stack.last_mut() {
                        Some(parent) => parent.children.push(done),
                        None => root = Some(done),
                    }
                }
                _ => {}
            }
        }
        root.ok_or_else(|| "document has no root element".to_string())
    }

    /// Attribute value.
    pub fn attr(&self, key: &str) -> Option<&str> {
        self.attrs.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
    }

    /// Set (or add) an attribute.
    pub fn set(&mut self, key: &str, value: impl Into<String>) -> &mut Self {
        let value = value.into();
        match self.attrs.iter_mut().find(|(k, _)| k == key) {
            Some((_, v)) => *v = value,
            None => self.attrs.push((key.to_string(), value)),
        }
        self
    }

    /// Builder form of [`Element::set`].
    pub fn with(mut self, key: &str, value: impl Into<String>) -> Self {
        self.set(key, value);
        self
    }

    /// Append a child and return it.
    pub fn push(&mut self, child: Element) -> &mut Element {
        self.children.push(child);
        let last = self.children.len() - 1;
        &mut self.children[last]
    }

    /// First direct child named `name`.
    pub fn child(&self, name: &str) -> Option<&Element> {
        self.children.iter().find(|c| c.name == name)
    }

    /// First direct child named `name`, mutable.
    pub fn child_mut(&mut self, name: &str) -> Option<&mut Element> {
        self.children.iter_mut().find(|c| c.name == name)
    }

    /// Remove and return every direct child named `name`.
    pub fn take_children(&mut self, name: &str) -> Vec<Element> {
        let (taken, kept): (Vec<_>, Vec<_>) =
            std::mem::take(&mut self.children).into_iter().partition(|c| c.name == name);
        self.children = kept;
        taken
    }

    /// Visit this element and every descendant, depth first.
    pub fn visit_mut(&mut self, f: &mut impl FnMut(&mut Element)) {
        f(self);
        for c in &mut self.children {
            c.visit_mut(f);
        }
    }

    /// Remove, anywhere below this element, children for which `drop` is true.
    pub fn retain_deep(&mut self, drop: &impl Fn(&Element) -> bool) {
        self.children.retain(|c| !drop(c));
        for c in &mut self.children {
            c.retain_deep(drop);
        }
    }

    /// The descendant `<name name="id">` (depth first), mutable.
    pub fn find_named_mut(&mut self, tag: &str, id: &str) -> Option<&mut Element> {
        if self.name == tag && self.attr("name") == Some(id) {
            return Some(self);
        }
        self.children.iter_mut().find_map(|c| c.find_named_mut(tag, id))
    }

    /// Serialise (no XML declaration; two-space indentation).
    pub fn to_xml(&self) -> String {
        let mut out = String::with_capacity(64 * 1024);
        self.write(&mut out, 0);
        out
    }

    fn write(&self, out: &mut String, depth: usize) {
        for _ in 0..depth {
            out.push_str("  ");
        }
        out.push('<');
        out.push_str(&self.name);
        for (k, v) in &self.attrs {
            let _ = write!(out, " {k}=\"{}\"", escape(v));
        }
        if self.children.is_empty() {
            out.push_str("/>\n");
            return;
        }
        out.push_str(">\n");
        for c in &self.children {
            c.write(out, depth + 1);
        }
        for _ in 0..depth {
            out.push_str("  ");
        }
        let _ = writeln!(out, "</{}>", self.name);
    }
}

fn escape(v: &str) -> String {
    let mut s = String::with_capacity(v.len());
    for ch in v.chars() {
        match ch {
            '&' => s.push_str("&amp;"),
            '<' => s.push_str("&lt;"),
            '>' => s.push_str("&gt;"),
            '"' => s.push_str("&quot;"),
            c => s.push(c),
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_edits_and_writes_back() {
        let mut e = Element::parse(
            r#"<?xml version="1.0"?><!-- c --><mujoco model="m"><asset><mesh name="a" file="x.stl"/></asset><worldbody><body name="b"><geom size="1"/></body></worldbody></mujoco>"#,
        )
        .unwrap();
        assert_eq!(e.name, "mujoco");
        assert_eq!(e.attr("model"), Some("m"));
        e.find_named_mut("body", "b").unwrap().set("pos", "0 0 1");
        e.child_mut("asset").unwrap().children[0].set("file", "/abs/x&y.stl");
        let text = e.to_xml();
        assert!(text.contains(r#"<body name="b" pos="0 0 1">"#), "{text}");
        assert!(text.contains("x&amp;y.stl"));
        let again = Element::parse(&text).unwrap();
        assert_eq!(again, e);
        assert!(Element::parse("<a><b></a>").is_err());
        assert!(Element::parse("").is_err());
    }
}
