//! A folder of meshes as the objects of a scenario (`objects:DIR`), loaded once per
//! environment and drawn from at every reset.
//!
//! Every `.obj` and `.stl` file directly in the folder is an object candidate (with its
//! optional `NAME.toml`, see [`crate::mesh_object`]), in file-name order. A mesh that
//! cannot be made into an object is skipped with a warning that names the file and the
//! cause; the set is refused only when no mesh is usable. An episode draws its objects
//! without replacement while the set is large enough, and with replacement beyond that.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use rand::Rng;
use rand::seq::SliceRandom;

use crate::convex::{DecompositionCache, DecompositionParams};
use crate::error::SimError;
use crate::mesh_io::MeshFormat;
use crate::mesh_object::{FitRule, MeshObject, load_mesh_object};
use crate::objects::ObjectSpec;

/// The usable meshes of a folder, and what was skipped.
#[derive(Debug, Clone)]
pub struct ObjectSet {
    pub dir: PathBuf,
    pub objects: Vec<Arc<MeshObject>>,
    /// Meshes refused, with the reason.
    pub skipped: Vec<(PathBuf, String)>,
    /// Seconds the load took (reading, repair, decomposition or cache hits).
    pub load_s: f64,
}

impl ObjectSet {
    /// Loads every mesh in `dir` (see the module docs).
    pub fn load(
        dir: &Path,
        cache: &DecompositionCache,
        params: &DecompositionParams,
        fit: &FitRule,
    ) -> Result<Self, SimError> {
        Self::load_selected(dir, &|_| true, cache, params, fit)
    }

    /// Loads the meshes in `dir` whose file stem `select` accepts (a domain's split side,
    /// [`crate::domains`]); the others are not read at all.
    pub fn load_selected(
        dir: &Path,
        select: &dyn Fn(&str) -> bool,
        cache: &DecompositionCache,
        params: &DecompositionParams,
        fit: &FitRule,
    ) -> Result<Self, SimError> {
        let start = Instant::now();
        let entries = std::fs::read_dir(dir).map_err(|e| SimError::Io { path: dir.to_path_buf(), source: e })?;
        let mut files: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && MeshFormat::of(p).is_some())
            .filter(|p| p.file_stem().and_then(|s| s.to_str()).is_some_and(select))
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(SimError::InvalidConfig(format!(
                "{} holds no .obj or .stl mesh (of those asked for)",
                dir.display()
            )));
        }
        let (mut objects, mut skipped) = (Vec::new(), Vec::new());
        for f in files {
            match load_mesh_object(&f, cache, params, fit) {
                Ok(o) => {
                    tracing::debug!(mesh = %f.display(), fit_scale = o.fit_scale, pieces = o.pieces.len(), cached = o.cached, "object loaded");
                    objects.push(Arc::new(o));
                }
                Err(e) => {
                    tracing::warn!("skipped: {e}");
                    skipped.push((f, e.to_string()));
                }
            }
        }
        if objects.is_empty() {
            let first = skipped.first().map_or_else(String::new, |(_, why)| format!(" (first: {why})"));
            return Err(SimError::InvalidConfig(format!(
                "no usable mesh in {}: all {} were refused{first}",
                dir.display(),
                skipped.len()
            )));
        }
        Ok(Self { dir: dir.to_path_buf(), objects, skipped, load_s: start.elapsed().as_secs_f64() })
    }

    /// `count` objects for one episode, named `obj0..` (see the module docs).
    pub fn sample(&self, count: usize, rng: &mut impl Rng) -> Vec<ObjectSpec> {
        let mut order: Vec<usize> = (0..self.objects.len()).collect();
        order.shuffle(rng);
        (0..count)
            .map(|slot| {
                let k = if slot < order.len() { order[slot] } else { rng.gen_range(0..self.objects.len()) };
                ObjectSpec::mesh(slot, Arc::clone(&self.objects[k]))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::tests::box_mesh;
    use crate::mesh_io::write_obj;
    use crate::objects::ObjectShape;
    use rand::SeedableRng;

    #[test]
    fn a_folder_loads_skips_what_is_broken_and_samples_by_seed() {
        let dir = tempfile::tempdir().unwrap();
        for (name, a) in [("a", 0.02), ("b", 0.03), ("c", 0.04)] {
            write_obj(
                &[box_mesh(a, a, a)],
                &mut std::fs::File::create(dir.path().join(format!("{name}.obj"))).unwrap(),
            )
            .unwrap();
        }
        std::fs::write(dir.path().join("broken.stl"), b"not an stl").unwrap();
        std::fs::write(dir.path().join("notes.txt"), b"ignored").unwrap();
        let cache = DecompositionCache::new(dir.path().join("cache"));
        let set = ObjectSet::load(dir.path(), &cache, &DecompositionParams::default(), &FitRule::default()).unwrap();
        assert_eq!(set.objects.len(), 3);
        assert_eq!(set.skipped.len(), 1);
        assert!(set.skipped[0].1.contains("broken.stl"), "{:?}", set.skipped);
        let draw = |seed| set.sample(5, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed));
        let names = |v: Vec<ObjectSpec>| {
            v.iter()
                .map(|o| match &o.shape {
                    ObjectShape::Mesh(m) => m.name.clone(),
                    ObjectShape::Block { .. } => unreachable!(),
                })
                .collect::<Vec<_>>()
        };
        let (first, again) = (names(draw(7)), names(draw(7)));
        assert_eq!(first, again);
        // The first three are the three objects, each once.
        let mut head = first[..3].to_vec();
        head.sort();
        assert_eq!(head, ["a", "b", "c"]);
    }

    #[test]
    fn a_folder_without_a_usable_mesh_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let cache = DecompositionCache::new(dir.path().join("cache"));
        let load = |d: &Path| ObjectSet::load(d, &cache, &DecompositionParams::default(), &FitRule::default());
        let e = load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("no .obj or .stl"), "{e}");
        std::fs::write(dir.path().join("empty.obj"), b"# nothing\n").unwrap();
        let e = load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("no usable mesh") && e.contains("no triangles"), "{e}");
        let e = load(&dir.path().join("missing")).unwrap_err().to_string();
        assert!(e.contains("missing"), "{e}");
    }
}
