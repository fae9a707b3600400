//! Scenarios and the objects they drop into the workspace.
//!
//! `blocks10` / `blocks30` are the paper's training scenes (after VPG): toy blocks of a few
//! convex shapes, each slot coloured from VPG's ten-colour palette (slot `i` gets colour
//! `i % 10`), shapes drawn with replacement, sizes drawn per block, dropped one by one at
//! random positions and orientations above the workspace. All shapes are convex (MuJoCo
//! collides meshes by their convex hull, so a non-convex arch would behave like a box).
//!
//! `objects:DIR` draws its objects from a folder of OBJ or STL meshes
//! ([`crate::object_set`]), each made into a body of convex pieces
//! ([`crate::mesh_object`]). `dexnet` and `daily` are the paper's cross-domain sets
//! (pybullet's procedural multi-part objects, YCB meshes; [`crate::domains`]), folders of
//! the same kind that set-up unpacks, 10 held-out objects per scene (`dexnet:train` and
//! `daily:train` draw from the training side of the split).

use crate::convex::{DecompositionCache, DecompositionParams};
use crate::domains::{Domain, Split};
use crate::error::SimError;
use crate::mesh_object::{FitRule, MeshObject};
use crate::object_set::ObjectSet;
use crate::xml::Element;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::Arc;

/// Which object set an episode starts from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scenario {
    /// 10 toy blocks (the paper's training and Table I scene).
    Blocks10,
    /// 30 toy blocks (dense clutter).
    Blocks30,
    /// `n` toy blocks (tests, curricula); 1..=64.
    Blocks(u32),
    /// One of the paper's cross-domain object sets, drawn from one side of its split
    /// (`dexnet`, `daily`: held out; `dexnet:train`, `daily:train`).
    Domain { domain: Domain, split: Split },
    /// `count` objects drawn from the meshes in `dir` (`objects:DIR`, see
    /// [`crate::object_set`]).
    Objects { dir: PathBuf, count: u32 },
}

/// Objects per episode of an `objects:DIR` scenario unless `--objects` says otherwise.
pub const DEFAULT_MESH_OBJECTS: u32 = 10;

impl Scenario {
    /// Number of objects, or an error for reserved scenarios.
    pub fn object_count(&self) -> Result<usize, SimError> {
        match self {
            Scenario::Blocks10 => Ok(10),
            Scenario::Blocks30 => Ok(30),
            Scenario::Blocks(n) | Scenario::Objects { count: n, .. } if (1..=64).contains(n) => Ok(*n as usize),
            Scenario::Blocks(n) => {
                Err(SimError::InvalidConfig(format!("blocks scenario needs 1..=64 blocks, got {n}")))
            }
            Scenario::Objects { count, .. } => {
                Err(SimError::InvalidConfig(format!("an objects scenario needs 1..=64 objects, got {count}")))
            }
            Scenario::Domain { domain, .. } => Ok(domain.objects_per_scene() as usize),
        }
    }

    /// This scenario with `count` objects per episode (`--objects N`; only mesh folders
    /// take a count: the block scenarios name theirs).
    pub fn with_object_count(self, count: u32) -> Result<Self, SimError> {
        match self {
            Scenario::Objects { dir, .. } => {
                let s = Scenario::Objects { dir, count };
                s.object_count()?;
                Ok(s)
            }
            other => Err(SimError::InvalidConfig(format!(
                "--objects applies to objects:DIR scenarios; '{other}' fixes its own count"
            ))),
        }
    }
}

impl fmt::Display for Scenario {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Scenario::Blocks10 => f.write_str("blocks10"),
            Scenario::Blocks30 => f.write_str("blocks30"),
            Scenario::Blocks(n) => write!(f, "blocks{n}"),
            Scenario::Domain { domain, split: Split::HeldOut } => write!(f, "{domain}"),
            Scenario::Domain { domain, split: Split::Train } => write!(f, "{domain}:train"),
            Scenario::Objects { dir, .. } => write!(f, "objects:{}", dir.display()),
        }
    }
}

impl FromStr for Scenario {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        let s = s.trim();
        if let Some(dir) = s.strip_prefix("objects:") {
            if dir.is_empty() {
                return Err(SimError::InvalidConfig("objects: needs a folder of meshes, e.g. objects:parts/".into()));
            }
            return Ok(Scenario::Objects { dir: PathBuf::from(dir), count: DEFAULT_MESH_OBJECTS });
        }
        let s = s.to_ascii_lowercase();
        // A domain by its own name (`Domain::name`), held out unless `:train` follows.
        let (name, split) = s.strip_suffix(":train").map_or((s.as_str(), Split::HeldOut), |n| (n, Split::Train));
        if let Some(&domain) = Domain::ALL.iter().find(|d| d.name() == name) {
            return Ok(Scenario::Domain { domain, split });
        }
        match s.as_str() {
            "blocks10" => Ok(Scenario::Blocks10),
            "blocks30" => Ok(Scenario::Blocks30),
            _ => match s.strip_prefix("blocks").and_then(|n| n.parse::<u32>().ok()) {
                Some(n) => {
                    let sc = Scenario::Blocks(n);
                    sc.object_count()?;
                    Ok(sc)
                }
                None => Err(SimError::InvalidConfig(format!(
                    "unknown scenario '{s}' (expected blocks10, blocks30, blocksN, dexnet, daily, dexnet:train, daily:train, objects:DIR)"
                ))),
            },
        }
    }
}

/// What a scenario's episodes draw their objects from, loaded once per environment.
#[derive(Debug, Clone)]
pub enum ObjectSource {
    /// `n` random blocks.
    Blocks(usize),
    /// `count` objects of a mesh folder.
    Meshes { set: Arc<ObjectSet>, count: usize },
}

impl ObjectSource {
    /// Loads what `scenario` needs (a mesh folder is read, repaired and decomposed here,
    /// from the decomposition cache where it can).
    pub fn for_scenario(scenario: &Scenario) -> Result<Self, SimError> {
        let count = scenario.object_count()?;
        let cache = || DecompositionCache::new(DecompositionCache::default_dir());
        let loaded = |set: ObjectSet| {
            tracing::info!(
                scenario = %scenario,
                objects = set.objects.len(),
                skipped = set.skipped.len(),
                load_s = set.load_s,
                "mesh objects loaded"
            );
            Ok(ObjectSource::Meshes { set: Arc::new(set), count })
        };
        match scenario {
            Scenario::Objects { dir, .. } => {
                loaded(ObjectSet::load(dir, &cache(), &DecompositionParams::default(), &FitRule::default())?)
            }
            Scenario::Domain { domain, split } => {
                let rule = domain.split_rule();
                let set = ObjectSet::load_selected(
                    &domain.dir()?,
                    &|stem| rule.split_of(stem) == *split,
                    &cache(),
                    &DecompositionParams::default(),
                    &FitRule::default(),
                )?;
                loaded(set)
            }
            _ => Ok(ObjectSource::Blocks(count)),
        }
    }

    /// The objects of one episode.
    pub fn sample(&self, rng: &mut impl Rng) -> Vec<ObjectSpec> {
        match self {
            ObjectSource::Blocks(n) => (0..*n).map(|i| ObjectSpec::random_block(i, rng)).collect(),
            ObjectSource::Meshes { set, count } => set.sample(*count, rng),
        }
    }
}

/// Shapes of the toy blocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BlockShape {
    Cube,
    Brick,
    Cylinder,
    TriangularPrism,
    HalfCylinder,
    HexagonalPrism,
}

impl BlockShape {
    /// Every shape, in sampling order.
    pub const ALL: [BlockShape; 6] = [
        BlockShape::Cube,
        BlockShape::Brick,
        BlockShape::Cylinder,
        BlockShape::TriangularPrism,
        BlockShape::HalfCylinder,
        BlockShape::HexagonalPrism,
    ];
}

/// VPG's block colours (RGB 0..255), slot `i` gets `PALETTE[i % 10]`.
pub const PALETTE: [[u8; 3]; 10] = [
    [78, 121, 167],  // blue
    [89, 161, 79],   // green
    [156, 117, 95],  // brown
    [242, 142, 43],  // orange
    [237, 201, 72],  // yellow
    [186, 176, 172], // gray
    [255, 87, 89],   // red
    [176, 122, 161], // purple
    [118, 183, 178], // cyan
    [255, 157, 167], // pink
];

/// Wood-like density of the blocks (kg/m^3): a 4 cm cube weighs 38 g.
pub const BLOCK_DENSITY: f64 = 600.0;

/// What an object is made of.
#[derive(Debug, Clone, PartialEq)]
pub enum ObjectShape {
    /// A toy block: `dims` in metres (Cube `[side, side, side]`; Brick `[x, y, z]`;
    /// Cylinder, HalfCylinder, HexagonalPrism `[radius, radius, height]`; TriangularPrism
    /// `[side, side, height]`) of `density` kg/m^3.
    Block { shape: BlockShape, dims: [f64; 3], density: f64 },
    /// A mesh made into an object (`crate::mesh_object`), shared by every episode that
    /// draws it.
    Mesh(Arc<MeshObject>),
}

/// One object of a scene: geometry, colour, mass.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectSpec {
    /// Body name in the model (`obj0`, `obj1`, ...).
    pub name: String,
    pub shape: ObjectShape,
    /// Colour, 0..1.
    pub rgba: [f32; 4],
}

/// The palette colour of slot `slot`, 0..1.
pub fn palette_rgba(slot: usize) -> [f32; 4] {
    let [r, g, b] = PALETTE[slot % PALETTE.len()];
    [r as f32 / 255.0, g as f32 / 255.0, b as f32 / 255.0, 1.0]
}

impl ObjectSpec {
    /// A block of `shape` with `dims` in palette slot `slot`.
    pub fn block(slot: usize, shape: BlockShape, dims: [f64; 3]) -> Self {
        Self {
            name: format!("obj{slot}"),
            shape: ObjectShape::Block { shape, dims, density: BLOCK_DENSITY },
            rgba: palette_rgba(slot),
        }
    }

    /// The mesh object `mesh` in slot `slot`: its own colour, else the slot's palette one.
    pub fn mesh(slot: usize, mesh: Arc<MeshObject>) -> Self {
        let rgba = mesh.rgba.unwrap_or_else(|| palette_rgba(slot));
        Self { name: format!("obj{slot}"), shape: ObjectShape::Mesh(mesh), rgba }
    }

    /// Random block for slot `slot` (VPG-like sizes that a 2F-85 can take across at least
    /// one direction).
    pub fn random_block(slot: usize, rng: &mut impl Rng) -> Self {
        let shape = BlockShape::ALL[rng.gen_range(0..BlockShape::ALL.len())];
        let mut u = |lo: f64, hi: f64| rng.gen_range(lo..hi);
        let dims = match shape {
            BlockShape::Cube => {
                let s = u(0.03, 0.05);
                [s, s, s]
            }
            BlockShape::Brick => [u(0.06, 0.08), u(0.025, 0.04), u(0.025, 0.04)],
            BlockShape::Cylinder => {
                let r = u(0.015, 0.025);
                [r, r, u(0.03, 0.06)]
            }
            BlockShape::TriangularPrism => {
                let s = u(0.04, 0.055);
                [s, s, u(0.03, 0.045)]
            }
            BlockShape::HalfCylinder => {
                let r = u(0.02, 0.03);
                [r, r, u(0.03, 0.05)]
            }
            BlockShape::HexagonalPrism => {
                let r = u(0.018, 0.025);
                [r, r, u(0.03, 0.05)]
            }
        };
        Self::block(slot, shape, dims)
    }

    /// Radius of a sphere around the body origin that contains the object (m).
    pub fn bounding_radius(&self) -> f64 {
        match &self.shape {
            ObjectShape::Block { shape, dims: [a, b, c], .. } => match shape {
                BlockShape::Cube | BlockShape::Brick => 0.5 * (a * a + b * b + c * c).sqrt(),
                BlockShape::TriangularPrism => (a * a / 3.0 + c * c / 4.0).sqrt(),
                _ => (a * a + c * c / 4.0).sqrt(),
            },
            ObjectShape::Mesh(m) => m.bounding_radius(),
        }
    }

    /// Full extents along the body's x, y, z axes (m), and whether the body's z ends are
    /// flat parallel caps (prisms and cylinders), which a gripper closes across first.
    pub fn body_extents_m(&self) -> ([f64; 3], bool) {
        match &self.shape {
            ObjectShape::Block { shape: BlockShape::Cube | BlockShape::Brick, dims, .. } => (*dims, false),
            ObjectShape::Block { dims: [r, _, h], .. } => ([2.0 * r, 2.0 * r, *h], true),
            ObjectShape::Mesh(m) => (m.half_extents_m.map(|h| 2.0 * h), false),
        }
    }

    /// MJCF: the `<mesh>` assets and the `<body>` (free joint) at `pos`.
    pub(crate) fn to_mjcf(&self, pos: [f64; 3]) -> (Vec<Element>, Element) {
        let rgba = format!("{} {} {} {}", self.rgba[0], self.rgba[1], self.rgba[2], self.rgba[3]);
        let mut body =
            Element::new("body", &[("name", &self.name)]).with("pos", format!("{} {} {}", pos[0], pos[1], pos[2]));
        body.push(Element::new("freejoint", &[("name", &format!("{}_free", self.name))]));
        let contact = |geom: &mut Element, friction: f64| {
            geom.set("rgba", rgba.clone())
                .set("friction", format!("{friction} 0.005 0.0001"))
                .set("condim", "4")
                .set("solref", "0.01 1");
        };
        let mut assets = Vec::new();
        match &self.shape {
            ObjectShape::Block { shape, dims, density } => {
                let (mesh, mut geom) = block_geom(&self.name, *shape, *dims);
                assets.extend(mesh);
                contact(&mut geom, 1.0);
                geom.set("density", format!("{density}"));
                body.push(geom);
            }
            ObjectShape::Mesh(m) => {
                let [ix, iy, iz] = m.principal_inertia_kg_m2;
                let [qw, qx, qy, qz] = m.principal_quat;
                body.push(Element::new(
                    "inertial",
                    &[
                        ("pos", "0 0 0"),
                        ("mass", &format!("{}", m.mass_kg)),
                        ("diaginertia", &format!("{ix:e} {iy:e} {iz:e}")),
                        ("quat", &format!("{qw} {qx} {qy} {qz}")),
                    ],
                ));
                for (k, piece) in m.pieces.iter().enumerate() {
                    let mesh_name = format!("{}_mesh{k}", self.name);
                    let verts: Vec<String> =
                        piece.vertices_m.iter().map(|v| format!("{:.7} {:.7} {:.7}", v[0], v[1], v[2])).collect();
                    assets.push(Element::new("mesh", &[("name", &mesh_name), ("vertex", &verts.join(" "))]));
                    let mut geom = Element::new("geom", &[("name", &format!("{}_geom{k}", self.name))]);
                    geom.set("type", "mesh").set("mesh", mesh_name);
                    contact(&mut geom, m.friction);
                    body.push(geom);
                }
            }
        }
        (assets, body)
    }
}

/// The geom (and its mesh asset, for the prisms) of a block.
fn block_geom(name: &str, shape: BlockShape, [a, b, c]: [f64; 3]) -> (Option<Element>, Element) {
    let mut geom = Element::new("geom", &[("name", &format!("{name}_geom"))]);
    let mut mesh = None;
    match shape {
        BlockShape::Cube | BlockShape::Brick => {
            geom.set("type", "box").set("size", format!("{} {} {}", a / 2.0, b / 2.0, c / 2.0));
        }
        BlockShape::Cylinder => {
            geom.set("type", "cylinder").set("size", format!("{a} {}", c / 2.0));
        }
        BlockShape::TriangularPrism | BlockShape::HalfCylinder | BlockShape::HexagonalPrism => {
            let outline: Vec<[f64; 2]> = match shape {
                BlockShape::TriangularPrism => {
                    let r = a / 3f64.sqrt(); // circumradius of the equilateral triangle
                    (0..3).map(|k| polar(r, PI / 2.0 + k as f64 * 2.0 * PI / 3.0)).collect()
                }
                BlockShape::HexagonalPrism => (0..6).map(|k| polar(a, k as f64 * PI / 3.0)).collect(),
                _ => {
                    // Half disc, flat side down along x once extruded: centred on its
                    // bounding box so the body origin is inside the object.
                    (0..=12).map(|k| polar(a, k as f64 * PI / 12.0)).map(|[x, y]| [x, y - a / 2.0]).collect()
                }
            };
            let mut verts = String::new();
            for [x, y] in &outline {
                for z in [-c / 2.0, c / 2.0] {
                    verts.push_str(&format!("{x:.6} {y:.6} {z:.6} "));
                }
            }
            let mesh_name = format!("{name}_mesh");
            mesh = Some(Element::new("mesh", &[("name", &mesh_name), ("vertex", verts.trim_end())]));
            geom.set("type", "mesh").set("mesh", mesh_name);
        }
    }
    (mesh, geom)
}

fn polar(r: f64, angle: f64) -> [f64; 2] {
    [r * angle.cos(), r * angle.sin()]
}

/// A uniformly random orientation (w, x, y, z) (Shoemake's method).
pub fn random_quat(rng: &mut impl Rng) -> [f64; 4] {
    let (u1, u2, u3): (f64, f64, f64) = (rng.r#gen(), rng.r#gen(), rng.r#gen());
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let (t2, t3) = (2.0 * PI * u2, 2.0 * PI * u3);
    [b * t3.cos(), a * t2.sin(), a * t2.cos(), b * t3.sin()]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn scenarios_parse_and_count() {
        assert_eq!("blocks10".parse::<Scenario>().unwrap(), Scenario::Blocks10);
        assert_eq!("Blocks30".parse::<Scenario>().unwrap().object_count().unwrap(), 30);
        assert_eq!("blocks3".parse::<Scenario>().unwrap(), Scenario::Blocks(3));
        assert!("blocks0".parse::<Scenario>().is_err());
        assert!("pebbles".parse::<Scenario>().is_err());
        let daily: Scenario = "daily".parse().unwrap();
        assert_eq!(daily, Scenario::Domain { domain: Domain::Daily, split: Split::HeldOut });
        assert_eq!(daily.object_count().unwrap(), 10);
        let train: Scenario = "DexNet:train".parse().unwrap();
        assert_eq!(train, Scenario::Domain { domain: Domain::DexNet, split: Split::Train });
        for name in ["daily", "dexnet", "dexnet:train", "daily:train"] {
            assert_eq!(name.parse::<Scenario>().unwrap().to_string(), name);
        }
        assert!("daily:test".parse::<Scenario>().is_err());
        let parts: Scenario = "objects:my parts/".parse().unwrap();
        assert_eq!(parts, Scenario::Objects { dir: "my parts/".into(), count: DEFAULT_MESH_OBJECTS });
        assert_eq!(parts.to_string(), "objects:my parts/");
        assert_eq!(parts.clone().with_object_count(3).unwrap().object_count().unwrap(), 3);
        assert!(parts.with_object_count(0).is_err());
        assert!(Scenario::Blocks10.with_object_count(3).is_err());
        assert!("objects:".parse::<Scenario>().is_err());
    }

    #[test]
    fn same_seed_same_objects_and_colours_by_slot() {
        let source = ObjectSource::for_scenario(&Scenario::Blocks10).unwrap();
        let a = source.sample(&mut rand_chacha::ChaCha8Rng::seed_from_u64(7));
        let b = source.sample(&mut rand_chacha::ChaCha8Rng::seed_from_u64(7));
        assert_eq!(a, b);
        assert_eq!(a[3].rgba, ObjectSpec::block(13, BlockShape::Cube, [0.04; 3]).rgba);
        assert_eq!(a[3].rgba, palette_rgba(3));
        for o in &a {
            assert!(o.bounding_radius() > 0.01 && o.bounding_radius() < 0.06, "{o:?}");
        }
    }

    #[test]
    fn random_quats_are_unit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..100 {
            let q = random_quat(&mut rng);
            let n: f64 = q.iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-12);
        }
    }
}
