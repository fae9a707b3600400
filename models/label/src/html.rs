//! The HTML shared by every page: escaping, the page frame with its style sheet, progress
//! bars and the error page. Pages are plain strings built with `format!`; every value
//! from the database or the request goes through [`escape`].

use std::fmt::Write;

use axum::http::StatusCode;

/// `s` safe inside HTML text and double-quoted attributes.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// A whole page: `title` (escaped here) and `body` (already HTML).
pub fn page(title: &str, body: &str) -> String {
    format!(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <title>{title}</title><style>{STYLE}</style></head>\n<body>\n{body}\n</body></html>\n",
        title = escape(title)
    )
}

/// A labelled progress bar: `done` of `total`.
pub fn progress_bar(label: &str, done: u64, total: u64) -> String {
    let pct = if total == 0 { 0.0 } else { 100.0 * done as f64 / total as f64 };
    let mut s = String::new();
    let _ = write!(
        s,
        "<div class=\"progress\"><span class=\"plabel\">{label}</span>\
         <span class=\"bar\"><span class=\"fill\" style=\"width:{pct:.1}%\"></span></span>\
         <span class=\"pnum\">{done} / {total}</span></div>",
        label = escape(label)
    );
    s
}

/// The page for a failed request: the status, the message and a way back.
pub fn error_page(status: StatusCode, message: &str) -> String {
    let body = format!(
        "<main class=\"narrow\"><h1>{code} {reason}</h1><p class=\"error\">{msg}</p>\
         <p><a href=\"/\">Back to the start page</a></p></main>",
        code = status.as_u16(),
        reason = escape(status.canonical_reason().unwrap_or("")),
        msg = escape(message)
    );
    page(&format!("{} - HPSG labelling", status.as_u16()), &body)
}

/// A share as a percentage with one decimal, or a dash.
pub fn percent(share: Option<f64>) -> String {
    share.map_or_else(|| "&ndash;".into(), |s| format!("{:.1}%", 100.0 * s))
}

/// A number with two decimals, or a dash.
pub fn decimal(x: Option<f64>) -> String {
    x.map_or_else(|| "&ndash;".into(), |x| format!("{x:.2}"))
}

/// Milliseconds as seconds with one decimal, or a dash.
pub fn seconds(ms: Option<u64>) -> String {
    ms.map_or_else(|| "&ndash;".into(), |ms| format!("{:.1} s", ms as f64 / 1000.0))
}

const STYLE: &str = r#"
*{box-sizing:border-box}
body{margin:0;font:15px/1.4 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;background:#f3f4f6;color:#111827}
a{color:#1d4ed8}
header{display:flex;flex-wrap:wrap;align-items:center;gap:12px 28px;padding:10px 18px;background:#111827;color:#f9fafb}
header h1{font-size:17px;margin:0;font-weight:600}
header a{color:#93c5fd}
header .who{font-weight:600}
.progress{display:flex;align-items:center;gap:8px;font-size:13px}
.bar{display:inline-block;width:140px;height:9px;border-radius:5px;background:#4b5563;overflow:hidden}
.fill{display:block;height:100%;background:#34d399}
main{padding:14px 18px}
main.narrow{max-width:640px;margin:40px auto;background:#fff;border-radius:10px;padding:24px 30px;box-shadow:0 1px 3px #0002}
.error{color:#b91c1c;font-weight:600}
.layout{display:grid;grid-template-columns:minmax(0,1fr) 310px;gap:16px;align-items:start}
@media (max-width:1100px){.layout{grid-template-columns:1fr}}
.cards{display:grid;grid-template-columns:repeat(4,minmax(0,1fr));gap:12px}
.card{background:#fff;border:3px solid #e5e7eb;border-radius:10px;padding:8px;position:relative}
.card.ranked{border-color:#2563eb}
.card .top{display:flex;align-items:center;justify-content:space-between;margin-bottom:6px}
.key{display:inline-flex;align-items:center;justify-content:center;width:30px;height:30px;border-radius:6px;background:#111827;color:#fff;font-weight:700;font-size:17px}
.facts{font-size:12px;color:#4b5563;text-align:right}
.place{position:absolute;top:6px;left:50%;transform:translateX(-50%);min-width:44px;padding:2px 8px;border-radius:14px;background:#2563eb;color:#fff;font-weight:700;text-align:center;visibility:hidden}
.card.ranked .place{visibility:visible}
figure{margin:0 0 6px}
figure img{display:block;width:100%;height:auto;max-height:max(160px,calc((100vh - 440px) / 2));object-fit:contain;border-radius:4px;min-height:40px}
figure img.strip{max-height:none}
figure img{cursor:zoom-in}
#zoom{position:fixed;inset:0;z-index:10;background:#000d;display:flex;flex-direction:column;align-items:center;justify-content:center;cursor:zoom-out}
#zoom[hidden]{display:none}
#zoom img{width:96vw;height:86vh;object-fit:contain}
#zoom p{color:#e5e7eb;margin:8px 0 0;font-size:13px}
figcaption{font-size:11px;color:#6b7280;text-transform:uppercase;letter-spacing:.04em}
.rankbar{position:sticky;top:0;z-index:2;margin-bottom:12px;box-shadow:0 1px 4px #0002;background:#fff;border-radius:10px;padding:10px 14px;display:flex;flex-wrap:wrap;align-items:center;gap:10px}
.rankbar .label{font-weight:600}
#order{display:flex;gap:8px;list-style:none;margin:0;padding:0}
.chip{display:flex;align-items:center;gap:6px;padding:6px 12px;border-radius:8px;border:2px dashed #9ca3af;color:#6b7280;background:#f9fafb;cursor:grab;user-select:none;font-weight:600}
.chip.ranked{border:2px solid #2563eb;color:#1e3a8a;background:#dbeafe}
.chip.over{outline:3px solid #f59e0b}
button{font:inherit;padding:6px 14px;border-radius:8px;border:1px solid #9ca3af;background:#fff;cursor:pointer}
button.primary{background:#2563eb;border-color:#2563eb;color:#fff;font-weight:600}
button:disabled{opacity:.45;cursor:default}
#status{font-size:13px;color:#374151}
#status.error{color:#b91c1c}
kbd{display:inline-block;padding:0 5px;border:1px solid #9ca3af;border-bottom-width:2px;border-radius:4px;background:#fff;font:12px ui-monospace,monospace;color:#111827}
aside{background:#fff;border-radius:10px;padding:12px 14px}
aside h2{font-size:15px;margin:0 0 6px}
aside ol{margin:0;padding-left:0;list-style:none}
aside li{padding:6px 8px;margin:3px 0;border-radius:6px;border:1px solid #e5e7eb;cursor:pointer;font-size:13.5px}
aside li .n{font-weight:700;margin-right:4px}
aside li.chosen{background:#fef3c7;border-color:#f59e0b}
aside .hint{font-size:12px;color:#6b7280;margin:8px 0 0}
.help{font-size:13px;color:#374151;margin-top:8px}
table{border-collapse:collapse;background:#fff;margin:8px 0 20px}
th,td{border:1px solid #e5e7eb;padding:5px 9px;text-align:right;font-size:13.5px}
th{background:#f9fafb}
td.name,th.name{text-align:left}
form input[type=text]{font:inherit;padding:7px 10px;border:1px solid #9ca3af;border-radius:8px;width:260px}
"#;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_markup_and_quotes() {
        assert_eq!(escape(r#"<a href="x">'&'</a>"#), "&lt;a href=&quot;x&quot;&gt;&#39;&amp;&#39;&lt;/a&gt;");
    }

    #[test]
    fn formats() {
        assert_eq!(percent(Some(0.9166)), "91.7%");
        assert_eq!(percent(None), "&ndash;");
        assert_eq!(seconds(Some(2500)), "2.5 s");
        assert!(progress_bar("You", 1, 4).contains("width:25.0%"));
        assert!(progress_bar("All", 0, 0).contains("width:0.0%"));
    }
}
