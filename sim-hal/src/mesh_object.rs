//! One mesh file made into a simulated object: read, scaled to metres, repaired, fitted to
//! the gripper, given mass from its real volume, and cut into convex collision pieces.
//!
//! # The steps
//!
//! 1. **Read** the OBJ or STL ([`crate::mesh_io`]) and apply the file's scale (the
//!    sidecar's `scale`, default 1: files are in metres).
//! 2. **Repair** ([`crate::mesh_repair`]): the whole mesh, or each convex part of a file
//!    that is already decomposed. A mesh that cannot be repaired is refused with its cause.
//! 3. **Fit to the gripper**: one uniform factor (the aspect ratio is kept), never above 1,
//!    so that the object's middle extent along its principal axes is at most
//!    [`FitRule::max_middle_extent_m`] (the 2F-85 opens 85 mm; an object resting on its
//!    largest face is grasped across its middle extent) and its largest at most
//!    [`FitRule::max_largest_extent_m`] (it fits the workspace and the bin). The factor is
//!    kept in [`MeshObject::fit_scale`] and reported.
//! 4. **Mass** from the enclosed volume (exact, [`crate::mesh::TriMesh::mass_properties`])
//!    times the density (default [`DEFAULT_DENSITY_KG_M3`]), at least [`MIN_MASS_KG`], or
//!    the sidecar's `mass_kg`; the inertia scales with it. The body's inertia is given
//!    explicitly (`<inertial>`), so overlapping collision pieces are not counted twice.
//! 5. **Pieces** ([`crate::convex`], cached), in the object frame: origin at the centre of
//!    mass, axes those of the file.
//!
//! # The sidecar
//!
//! `NAME.toml` beside `NAME.obj` (or `.stl`), every key optional:
//!
//! ```toml
//! name = "mug"            # default: the file stem
//! scale = 0.001           # file units to metres (a file in millimetres)
//! density_kg_m3 = 800.0   # or
//! mass_kg = 0.12          # overrides the density
//! friction = 0.8          # sliding friction (default 1.0, as the blocks)
//! rgba = [0.8, 0.1, 0.1, 1.0]   # default: the OBJ material's colour, else a palette slot
//! ```

use std::path::{Path, PathBuf};

use nalgebra::{Rotation3, UnitQuaternion};
use serde::Deserialize;

use crate::convex::{ConvexPiece, DecompositionCache, DecompositionMethod, DecompositionParams};
use crate::error::{MeshError, SimError};
use crate::mesh::TriMesh;
use crate::mesh_io::read_mesh_file;
use crate::mesh_repair::{RepairReport, repair};

/// Density of an object without a sidecar density (kg/m^3): the blocks' wood.
pub const DEFAULT_DENSITY_KG_M3: f64 = crate::objects::BLOCK_DENSITY;
/// The lightest object (kg): below this MuJoCo's contacts push it around like a feather.
pub const MIN_MASS_KG: f64 = 0.01;

/// How objects are fitted to the gripper (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitRule {
    /// Largest middle principal extent (m): 10 mm under the 2F-85's 85 mm stroke.
    pub max_middle_extent_m: f64,
    /// Largest principal extent (m).
    pub max_largest_extent_m: f64,
}

impl Default for FitRule {
    fn default() -> Self {
        Self { max_middle_extent_m: 0.075, max_largest_extent_m: 0.20 }
    }
}

/// The optional `NAME.toml` beside a mesh (see the module docs).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSidecar {
    pub name: Option<String>,
    pub scale: Option<f64>,
    pub density_kg_m3: Option<f64>,
    pub mass_kg: Option<f64>,
    pub friction: Option<f64>,
    pub rgba: Option<[f32; 4]>,
}

impl ObjectSidecar {
    /// The sidecar of the mesh at `mesh_path`, or the defaults where there is none.
    pub fn for_mesh(mesh_path: &Path) -> Result<Self, SimError> {
        let path = mesh_path.with_extension("toml");
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Self::default()),
            Err(e) => return Err(SimError::Io { path, source: e }),
        };
        let s: Self = toml::from_str(&text)
            .map_err(|e| SimError::Mesh { path: path.clone(), reason: MeshError::Sidecar(e.message().to_owned()) })?;
        let positive = |v: Option<f64>, what: &str| match v {
            Some(x) if !(x.is_finite() && x > 0.0) => Err(SimError::Mesh {
                path: path.clone(),
                reason: MeshError::Sidecar(format!("{what} must be > 0, got {x}")),
            }),
            _ => Ok(()),
        };
        positive(s.scale, "scale")?;
        positive(s.density_kg_m3, "density_kg_m3")?;
        positive(s.mass_kg, "mass_kg")?;
        positive(s.friction, "friction")?;
        Ok(s)
    }
}

/// A mesh made into an object (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct MeshObject {
    pub name: String,
    /// The mesh file.
    pub source: PathBuf,
    /// The gripper fit's factor (<= 1) on top of the file's scale.
    pub fit_scale: f64,
    /// Convex collision pieces, object frame (origin at the centre of mass).
    pub pieces: Vec<ConvexPiece>,
    pub method: DecompositionMethod,
    /// Seconds the decomposition took when computed, and whether it came from the cache.
    pub decompose_s: f64,
    pub cached: bool,
    /// What repair changed (summed over parts).
    pub repair: RepairReport,
    /// Enclosed volume after fitting (m^3).
    pub volume_m3: f64,
    pub mass_kg: f64,
    /// Principal moments of inertia (kg m^2) and the principal frame in the object frame
    /// (w, x, y, z).
    pub principal_inertia_kg_m2: [f64; 3],
    pub principal_quat: [f64; 4],
    /// Extents along the principal axes, ascending (m).
    pub principal_extents_m: [f64; 3],
    /// Half-sizes of the axis-aligned box around the pieces in the object frame (m).
    pub half_extents_m: [f64; 3],
    /// Sliding friction.
    pub friction: f64,
    /// Colour from the sidecar or the file's material, if either has one.
    pub rgba: Option<[f32; 4]>,
}

impl MeshObject {
    /// Radius of a sphere around the centre of mass that holds the object (m).
    pub fn bounding_radius(&self) -> f64 {
        self.pieces
            .iter()
            .flat_map(|p| &p.vertices_m)
            .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
            .fold(0.0, f64::max)
    }
}

/// Loads the mesh at `path` (see the module docs for the steps).
pub fn load_mesh_object(
    path: &Path,
    cache: &DecompositionCache,
    params: &DecompositionParams,
    fit: &FitRule,
) -> Result<MeshObject, SimError> {
    let fail = |reason: MeshError| SimError::Mesh { path: path.to_path_buf(), reason };
    let sidecar = ObjectSidecar::for_mesh(path)?;
    let file = read_mesh_file(path).map_err(fail)?;
    if file.parts.is_empty() {
        return Err(fail(MeshError::Empty));
    }
    let file_scale = sidecar.scale.unwrap_or(1.0);
    let mut report = RepairReport::default();
    let mut add = |r: RepairReport| {
        report.welded += r.welded;
        report.dropped_triangles += r.dropped_triangles;
        report.dropped_slivers += r.dropped_slivers;
        report.flipped += r.flipped;
    };
    // The whole surface (one part) or each convex part of a decomposed file, in metres. A
    // part of a decomposed file that encloses almost nothing (pybullet's procedural objects
    // have a few such flakes) is dropped and counted; any other defect refuses the object.
    let mut parts = Vec::with_capacity(file.parts.len());
    let mut last_thin = None;
    for part in &file.parts {
        match repair(&part.map_vertices(|v| v.map(|c| c * file_scale))) {
            Ok((fixed, r)) => {
                add(r);
                parts.push(fixed);
            }
            Err(e @ MeshError::TooThin { .. }) if file.parts.len() > 1 => {
                report.dropped_parts += 1;
                last_thin = Some(e);
            }
            Err(e) => return Err(fail(e)),
        }
    }
    if parts.is_empty() {
        return Err(fail(last_thin.unwrap_or(MeshError::Empty)));
    }
    let whole = TriMesh::concat(&parts);
    let props = whole.mass_properties();
    let (moments, axes) = props.principal();
    let com = nalgebra::Vector3::from(props.com_m);
    let extents = principal_extents(&whole, &com, &axes);
    let fit_scale = (fit.max_middle_extent_m / extents[1]).min(fit.max_largest_extent_m / extents[2]).min(1.0);
    let to_object = |v: [f64; 3]| ((nalgebra::Vector3::from(v) - com) * fit_scale).into();
    let parts: Vec<TriMesh> = parts.iter().map(|p| p.map_vertices(to_object)).collect();
    let whole = whole.map_vertices(to_object);
    let decomposition = cache.decompose(&whole, if parts.len() > 1 { &parts } else { &[] }, params).map_err(fail)?;

    let volume_m3 = props.volume_m3 * fit_scale.powi(3);
    let density = sidecar.density_kg_m3.unwrap_or(DEFAULT_DENSITY_KG_M3);
    let mass_kg = sidecar.mass_kg.unwrap_or((density * volume_m3).max(MIN_MASS_KG));
    // Inertia per unit density scales with the fifth power of length; then to this mass.
    let per_kg = |m: f64| m * fit_scale.powi(5) / (volume_m3.max(f64::MIN_POSITIVE));
    let principal_inertia_kg_m2 = moments.map(|m| per_kg(m) * mass_kg);
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(axes));
    let points = decomposition.pieces.iter().flat_map(|p| p.vertices_m.iter());
    let mut half = [0.0f64; 3];
    for v in points {
        for k in 0..3 {
            half[k] = half[k].max(v[k].abs());
        }
    }
    let name = sidecar
        .name
        .clone()
        .unwrap_or_else(|| path.file_stem().map_or_else(String::new, |s| s.to_string_lossy().into_owned()));
    Ok(MeshObject {
        name,
        source: path.to_path_buf(),
        fit_scale,
        pieces: decomposition.pieces,
        method: decomposition.method,
        decompose_s: decomposition.compute_s,
        cached: decomposition.cached,
        repair: report,
        volume_m3,
        mass_kg,
        principal_inertia_kg_m2,
        principal_quat: [q.w, q.i, q.j, q.k],
        principal_extents_m: extents.map(|e| e * fit_scale),
        half_extents_m: half,
        friction: sidecar.friction.unwrap_or(1.0),
        rgba: sidecar.rgba.or(file.rgb.map(|[r, g, b]| [r, g, b, 1.0])),
    })
}

/// Extents of `mesh` along the columns of `axes` through `com`, ascending.
fn principal_extents(mesh: &TriMesh, com: &nalgebra::Vector3<f64>, axes: &nalgebra::Matrix3<f64>) -> [f64; 3] {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for v in &mesh.vertices_m {
        let local = axes.transpose() * (nalgebra::Vector3::from(*v) - com);
        for k in 0..3 {
            lo[k] = lo[k].min(local[k]);
            hi[k] = hi[k].max(local[k]);
        }
    }
    let mut e = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    e.sort_by(f64::total_cmp);
    e
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::tests::box_mesh;
    use crate::mesh_io::write_obj;

    fn write(dir: &Path, name: &str, parts: &[TriMesh], sidecar: Option<&str>) -> PathBuf {
        let p = dir.join(format!("{name}.obj"));
        write_obj(parts, &mut std::fs::File::create(&p).unwrap()).unwrap();
        if let Some(s) = sidecar {
            std::fs::write(dir.join(format!("{name}.toml")), s).unwrap();
        }
        p
    }

    #[test]
    fn a_big_box_in_millimetres_is_scaled_fitted_and_weighed() {
        let dir = tempfile::tempdir().unwrap();
        // 300 x 100 x 50 mm, in millimetres, 800 kg/m^3.
        let p =
            write(dir.path(), "crate", &[box_mesh(300.0, 100.0, 50.0)], Some("scale = 0.001\ndensity_kg_m3 = 800.0\n"));
        let cache = DecompositionCache::new(dir.path().join("cache"));
        let o = load_mesh_object(&p, &cache, &DecompositionParams::default(), &FitRule::default()).unwrap();
        // The middle extent (100 mm) would fit 75 mm at 0.75, the largest (300 mm) 200 mm at
        // 0.667: the smaller factor wins.
        assert!((o.fit_scale - 0.2 / 0.3).abs() < 1e-9, "{}", o.fit_scale);
        for (got, want) in o.principal_extents_m.iter().zip([0.05, 0.1, 0.3].map(|e| e * o.fit_scale)) {
            assert!((got - want).abs() < 1e-9, "{:?}", o.principal_extents_m);
        }
        let volume = 0.3 * 0.1 * 0.05 * o.fit_scale.powi(3);
        assert!((o.mass_kg - 800.0 * volume).abs() < 1e-9, "{}", o.mass_kg);
        // Box inertia about its longest axis: m (b^2 + c^2) / 12.
        let (b, c) = (0.1 * o.fit_scale, 0.05 * o.fit_scale);
        assert!((o.principal_inertia_kg_m2[0] - o.mass_kg * (b * b + c * c) / 12.0).abs() < 1e-12);
        assert_eq!((o.method, o.pieces.len(), o.name.as_str()), (DecompositionMethod::Hull, 1, "crate"));
        // Centred at the centre of mass.
        assert!((o.half_extents_m[0] - 0.15 * o.fit_scale).abs() < 1e-6, "{:?}", o.half_extents_m);
    }

    #[test]
    fn small_light_objects_keep_their_size_and_get_the_minimum_mass() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), "die", &[box_mesh(0.017, 0.017, 0.017)], None);
        let cache = DecompositionCache::new(dir.path().join("cache"));
        let o = load_mesh_object(&p, &cache, &DecompositionParams::default(), &FitRule::default()).unwrap();
        assert_eq!(o.fit_scale, 1.0);
        assert_eq!(o.mass_kg, MIN_MASS_KG.max(600.0 * 0.017f64.powi(3)));
        assert!(o.repair.is_clean());
    }

    #[test]
    fn bad_sidecars_and_meshes_are_refused_with_the_file_named() {
        let dir = tempfile::tempdir().unwrap();
        let cache = DecompositionCache::new(dir.path().join("cache"));
        let load = |p: &Path| load_mesh_object(p, &cache, &DecompositionParams::default(), &FitRule::default());
        let p = write(dir.path(), "a", &[box_mesh(0.02, 0.02, 0.02)], Some("scale = -1\n"));
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("a.toml") && e.contains("scale must be > 0"), "{e}");
        let p = write(dir.path(), "b", &[box_mesh(0.02, 0.02, 0.02)], Some("colour = 3\n"));
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("b.toml") && e.contains("colour"), "{e}");
        let mut open = box_mesh(0.02, 0.02, 0.02);
        open.triangles.truncate(11);
        let p = write(dir.path(), "c", &[open], None);
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("c.obj") && e.contains("not a closed surface"), "{e}");
    }

    #[test]
    fn a_decomposed_file_drops_its_flakes_and_is_refused_when_only_flakes_remain() {
        let dir = tempfile::tempdir().unwrap();
        let cache = DecompositionCache::new(dir.path().join("cache"));
        let load = |p: &Path| load_mesh_object(p, &cache, &DecompositionParams::default(), &FitRule::default());
        let flake = |dx: f64| box_mesh(1e-4, 1e-4, 1e-4).map_vertices(|v| [v[0] + dx, v[1], v[2]]);
        let p = write(dir.path(), "blob", &[box_mesh(0.03, 0.03, 0.03), flake(0.1)], None);
        let o = load(&p).unwrap();
        assert_eq!((o.repair.dropped_parts, o.pieces.len()), (1, 1));
        assert!((o.volume_m3 / 0.03f64.powi(3) - 1.0).abs() < 1e-5, "{}", o.volume_m3);
        let p = write(dir.path(), "flakes", &[flake(0.0), flake(0.1)], None);
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("flakes.obj") && e.contains("less than"), "{e}");
        // A single-part mesh is not "decomposed": its thinness refuses it as before.
        let p = write(dir.path(), "one", &[flake(0.0)], None);
        assert!(load(&p).unwrap_err().to_string().contains("less than"));
    }
}
