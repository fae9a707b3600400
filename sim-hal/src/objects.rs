//! Scenarios and the objects they drop into the workspace.
//!
//! `blocks10` / `blocks30` are the paper's training scenes (after VPG): toy blocks of a few
//! convex shapes, each slot coloured from VPG's ten-colour palette (slot `i` gets colour
//! `i % 10`), shapes drawn with replacement, sizes drawn per block, dropped one by one at
//! random positions and orientations above the workspace. All shapes are convex (MuJoCo
//! collides meshes by their convex hull, so a non-convex arch would behave like a box).
//!
//! `dexnet` and `daily` are reserved in the API ([`Scenario`]) for the cross-domain object
//! sets (pybullet's procedural random URDFs, YCB meshes); they return
//! [`SimError::UnsupportedScenario`] until their asset loaders exist.

use crate::error::SimError;
use crate::xml::Element;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::fmt;
use std::str::FromStr;

/// Which object set an episode starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scenario {
    /// 10 toy blocks (the paper's training and Table I scene).
    Blocks10,
    /// 30 toy blocks (dense clutter).
    Blocks30,
    /// `n` toy blocks (tests, curricula); 1..=64.
    Blocks(u32),
    /// Reserved: DexNet-like procedural objects.
    DexNet,
    /// Reserved: daily objects (YCB).
    Daily,
}

impl Scenario {
    /// Number of objects, or an error for reserved scenarios.
    pub fn object_count(self) -> Result<usize, SimError> {
        match self {
            Scenario::Blocks10 => Ok(10),
            Scenario::Blocks30 => Ok(30),
            Scenario::Blocks(n) if (1..=64).contains(&n) => Ok(n as usize),
            Scenario::Blocks(n) => {
                Err(SimError::InvalidConfig(format!("blocks scenario needs 1..=64 blocks, got {n}")))
            }
            Scenario::DexNet | Scenario::Daily => Err(SimError::UnsupportedScenario(self.to_string())),
        }
    }
}

impl fmt::Display for Scenario {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Scenario::Blocks10 => f.write_str("blocks10"),
            Scenario::Blocks30 => f.write_str("blocks30"),
            Scenario::Blocks(n) => write!(f, "blocks{n}"),
            Scenario::DexNet => f.write_str("dexnet"),
            Scenario::Daily => f.write_str("daily"),
        }
    }
}

impl FromStr for Scenario {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        let s = s.trim().to_ascii_lowercase();
        match s.as_str() {
            "blocks10" => Ok(Scenario::Blocks10),
            "blocks30" => Ok(Scenario::Blocks30),
            "dexnet" => Ok(Scenario::DexNet),
            "daily" => Ok(Scenario::Daily),
            _ => match s.strip_prefix("blocks").and_then(|n| n.parse::<u32>().ok()) {
                Some(n) => {
                    let sc = Scenario::Blocks(n);
                    sc.object_count()?;
                    Ok(sc)
                }
                None => Err(SimError::InvalidConfig(format!(
                    "unknown scenario '{s}' (expected blocks10, blocks30, blocksN, dexnet, daily)"
                ))),
            },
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

/// One object of a scene: geometry, colour, mass.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectSpec {
    /// Body name in the model (`obj0`, `obj1`, ...).
    pub name: String,
    pub shape: BlockShape,
    /// Shape dimensions in metres: Cube `[side, side, side]`; Brick `[x, y, z]`; Cylinder,
    /// HalfCylinder, HexagonalPrism `[radius, radius, height]`; TriangularPrism
    /// `[side, side, height]`.
    pub dims: [f64; 3],
    /// Colour, 0..1.
    pub rgba: [f32; 4],
    /// kg/m^3.
    pub density: f64,
}

impl ObjectSpec {
    /// A block of `shape` with `dims` in palette slot `slot`.
    pub fn block(slot: usize, shape: BlockShape, dims: [f64; 3]) -> Self {
        let [r, g, b] = PALETTE[slot % PALETTE.len()];
        Self {
            name: format!("obj{slot}"),
            shape,
            dims,
            rgba: [r as f32 / 255.0, g as f32 / 255.0, b as f32 / 255.0, 1.0],
            density: BLOCK_DENSITY,
        }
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
        let [a, b, c] = self.dims;
        match self.shape {
            BlockShape::Cube | BlockShape::Brick => 0.5 * (a * a + b * b + c * c).sqrt(),
            BlockShape::TriangularPrism => (a * a / 3.0 + c * c / 4.0).sqrt(),
            _ => (a * a + c * c / 4.0).sqrt(),
        }
    }

    /// MJCF: an optional `<mesh>` asset and the `<body>` (free joint) at `pos`.
    pub(crate) fn to_mjcf(&self, pos: [f64; 3]) -> (Option<Element>, Element) {
        let [a, b, c] = self.dims;
        let rgba = format!("{} {} {} {}", self.rgba[0], self.rgba[1], self.rgba[2], self.rgba[3]);
        let geom_name = format!("{}_geom", self.name);
        let mut geom = Element::new("geom", &[("name", &geom_name)]);
        let mut mesh = None;
        match self.shape {
            BlockShape::Cube | BlockShape::Brick => {
                geom.set("type", "box").set("size", format!("{} {} {}", a / 2.0, b / 2.0, c / 2.0));
            }
            BlockShape::Cylinder => {
                geom.set("type", "cylinder").set("size", format!("{a} {}", c / 2.0));
            }
            BlockShape::TriangularPrism | BlockShape::HalfCylinder | BlockShape::HexagonalPrism => {
                let outline: Vec<[f64; 2]> = match self.shape {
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
                let mesh_name = format!("{}_mesh", self.name);
                mesh = Some(Element::new("mesh", &[("name", &mesh_name), ("vertex", verts.trim_end())]));
                geom.set("type", "mesh").set("mesh", mesh_name);
            }
        }
        geom.set("rgba", rgba)
            .set("density", format!("{}", self.density))
            .set("friction", "1 0.005 0.0001")
            .set("condim", "4")
            .set("solref", "0.01 1");
        let mut body =
            Element::new("body", &[("name", &self.name)]).with("pos", format!("{} {} {}", pos[0], pos[1], pos[2]));
        body.push(Element::new("freejoint", &[("name", &format!("{}_free", self.name))]));
        body.push(geom);
        (mesh, body)
    }
}

fn polar(r: f64, angle: f64) -> [f64; 2] {
    [r * angle.cos(), r * angle.sin()]
}

/// The objects of `scenario`, drawn from `rng`.
pub fn sample_objects(scenario: Scenario, rng: &mut impl Rng) -> Result<Vec<ObjectSpec>, SimError> {
    let n = scenario.object_count()?;
    Ok((0..n).map(|i| ObjectSpec::random_block(i, rng)).collect())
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
        assert!(matches!(Scenario::Daily.object_count(), Err(SimError::UnsupportedScenario(_))));
    }

    #[test]
    fn same_seed_same_objects_and_colours_by_slot() {
        let a = sample_objects(Scenario::Blocks10, &mut rand_chacha::ChaCha8Rng::seed_from_u64(7)).unwrap();
        let b = sample_objects(Scenario::Blocks10, &mut rand_chacha::ChaCha8Rng::seed_from_u64(7)).unwrap();
        assert_eq!(a, b);
        assert_eq!(a[3].rgba, ObjectSpec::block(13, BlockShape::Cube, [0.04; 3]).rgba);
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
