//! `objects:DIR` end to end in the twin: meshes this test writes itself (a box, a
//! non-convex L-shaped prism in STL, a cylinder in millimetres with its sidecar, and a
//! broken one) become a scene that settles inside the workspace and that the top camera
//! sees; the broken mesh is refused with its file and cause named, and a folder of only
//! broken meshes is refused as a whole.

use std::f64::consts::PI;
use std::path::Path;

use hpsg_hal::frame::{FrameLimits, FrameValidator, RgbdFrame, monotonic_now_ns};
use hpsg_sim::convex::{DecompositionCache, DecompositionMethod, DecompositionParams};
use hpsg_sim::domains::{Domain, Split};
use hpsg_sim::mesh::TriMesh;
use hpsg_sim::mesh_io::write_obj;
use hpsg_sim::mesh_object::FitRule;
use hpsg_sim::object_set::ObjectSet;
use hpsg_sim::prelude::*;
use hpsg_sim::{ObjectShape, TopCamera};
use nalgebra::Point3;

/// A prism: the counter-clockwise `outline` (x, y) extruded from z = 0 to `h`; the caps are
/// fans from vertex 0, so the outline must be star-shaped from it.
fn prism(outline: &[[f64; 2]], h: f64) -> TriMesh {
    let n = outline.len() as u32;
    let mut m = TriMesh::default();
    for z in [0.0, h] {
        m.vertices_m.extend(outline.iter().map(|[x, y]| [*x, *y, z]));
    }
    for k in 1..n - 1 {
        m.triangles.push([0, k + 1, k]); // bottom, facing down
        m.triangles.push([n, n + k, n + k + 1]); // top, facing up
    }
    for k in 0..n {
        let j = (k + 1) % n;
        m.triangles.push([k, j, n + j]);
        m.triangles.push([k, n + j, n + k]);
    }
    m
}

fn write_stl(mesh: &TriMesh, path: &Path) {
    let tris: Vec<stl_io::Triangle> = mesh
        .triangles
        .iter()
        .map(|t| stl_io::Triangle {
            normal: stl_io::Normal::new([0.0; 3]),
            vertices: t.map(|i| {
                let v = mesh.vertices_m[i as usize];
                stl_io::Vertex::new([v[0] as f32, v[1] as f32, v[2] as f32])
            }),
        })
        .collect();
    stl_io::write_stl(&mut std::fs::File::create(path).unwrap(), tris.iter()).unwrap();
}

/// Writes the test's meshes into `dir`.
fn write_meshes(dir: &Path) {
    let rect = |a: f64, b: f64| vec![[0.0, 0.0], [a, 0.0], [a, b], [0.0, b]];
    write_obj(&[prism(&rect(0.04, 0.03), 0.025)], &mut std::fs::File::create(dir.join("box.obj")).unwrap()).unwrap();
    // An L: 60 x 60 mm with 30 mm arms, 30 mm thick (star-shaped from the corner at 0, 0).
    let ell = [[0.0, 0.0], [0.06, 0.0], [0.06, 0.03], [0.03, 0.03], [0.03, 0.06], [0.0, 0.06]];
    write_stl(&prism(&ell, 0.03), &dir.join("ell.stl"));
    // A cylinder of radius 20 mm and height 50 mm, written in millimetres.
    let circle: Vec<[f64; 2]> = (0..24)
        .map(|k| {
            let a = 2.0 * PI * k as f64 / 24.0;
            [20.0 * a.cos(), 20.0 * a.sin()]
        })
        .collect();
    write_obj(&[prism(&circle, 50.0)], &mut std::fs::File::create(dir.join("can.obj")).unwrap()).unwrap();
    std::fs::write(dir.join("can.toml"), "scale = 0.001\nrgba = [0.9, 0.1, 0.1, 1.0]\nmass_kg = 0.05\n").unwrap();
    // Broken: the box without its top.
    let mut open = prism(&rect(0.04, 0.04), 0.04);
    open.triangles.remove(1);
    write_obj(&[open], &mut std::fs::File::create(dir.join("broken.obj")).unwrap()).unwrap();
}

/// Pixel (u, v) of a base-frame point.
fn project(cam: &TopCamera, p: [f64; 3]) -> (usize, usize) {
    let (fx, fy, cx, cy) = cam.intrinsics();
    let pc = cam.base_from_camera().inverse() * Point3::new(p[0], p[1], p[2]);
    ((fx * pc.x / pc.z + cx).round() as usize, (fy * pc.y / pc.z + cy).round() as usize)
}

/// Every object of the scene landed in the workspace (at most `max_z_m` high), is at rest
/// (another half second moves nothing by more than `rest_m`), and is in the top camera's
/// view (the nearest depth around its centre of mass is above the table).
fn assert_settled_in_view(env: &mut SimEnv, max_z_m: f64, rest_m: f64) {
    let ws = env.config().cell.scene.workspace;
    let before = env.cell().objects();
    assert_eq!(env.objects_remaining(), before.len(), "every object landed in the workspace: {before:?}");
    for o in &before {
        assert!(
            ws.contains(o.position[0], o.position[1], 0.0) && o.position[2] > 0.0 && o.position[2] < max_z_m,
            "{o:?}"
        );
    }
    env.cell().step(250);
    for (a, b) in before.iter().zip(env.cell().objects()) {
        let d = (0..3).map(|k| (a.position[k] - b.position[k]).powi(2)).sum::<f64>().sqrt();
        assert!(d < rest_m, "{} still moving: {d} m", a.name);
    }
    let cam = env.config().cell.scene.top_camera;
    let mut frame = RgbdFrame::new_boxed();
    frame.header.sequence = 1;
    env.observe(&mut frame).unwrap();
    let mut validator = FrameValidator::new(FrameLimits::default());
    let view = validator.validate(&frame, monotonic_now_ns()).expect("frame satisfies the contract");
    let table_depth_m = cam.position_m[2];
    for o in env.cell().objects() {
        let (u, v) = project(&cam, o.position);
        let nearest = (v.saturating_sub(8)..v + 8)
            .flat_map(|y| (u.saturating_sub(8)..u + 8).map(move |x| (y, x)))
            .filter_map(|(y, x)| view.depth_m(y, x))
            .fold(f64::INFINITY, |m, d| m.min(f64::from(d)));
        assert!(nearest < table_depth_m - 0.005, "{} not seen above the table: nearest depth {nearest} m", o.name);
    }
}

#[test]
fn a_folder_of_meshes_settles_in_the_workspace_and_the_camera_sees_it() {
    let dir = tempfile::tempdir().unwrap();
    write_meshes(dir.path());
    // The set on its own: three objects, the broken one refused with its cause. (The
    // default cache, as the environment uses: `.deps/cache/convex`, keyed by content.)
    let cache = DecompositionCache::new(DecompositionCache::default_dir());
    let set = ObjectSet::load(dir.path(), &cache, &DecompositionParams::default(), &FitRule::default()).unwrap();
    let names: Vec<&str> = set.objects.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names, ["box", "can", "ell"]);
    assert_eq!(set.skipped.len(), 1);
    let why = &set.skipped[0].1;
    assert!(why.contains("broken.obj") && why.contains("not a closed surface") && why.contains("3 open"), "{why}");
    let [bx, can, ell] = [0, 1, 2].map(|k| &set.objects[k]);
    assert_eq!(bx.method, DecompositionMethod::Hull);
    assert_eq!(ell.method, DecompositionMethod::Vhacd);
    assert!(ell.pieces.len() >= 2, "the L is cut into convex pieces: {}", ell.pieces.len());
    assert_eq!((can.fit_scale, can.mass_kg, can.rgba), (1.0, 0.05, Some([0.9, 0.1, 0.1, 1.0])));
    let r = can.principal_extents_m;
    assert!((r[2] - 0.05).abs() < 1e-6 && (r[0] - 0.04).abs() < 2e-3, "{r:?}");
    // The decomposition is cached: a second load reads every object from the cache.
    let again = ObjectSet::load(dir.path(), &cache, &DecompositionParams::default(), &FitRule::default()).unwrap();
    assert!(again.objects.iter().all(|o| o.cached));

    // The scene.
    let scenario = Scenario::Objects { dir: dir.path().to_path_buf(), count: 4 };
    let mut env = SimEnv::new(EnvConfig { scenario, ..EnvConfig::default() }).unwrap();
    env.reset(5).unwrap();
    assert_eq!(env.cell().objects().len(), 4);
    assert_settled_in_view(&mut env, 0.06, 0.002);
    // The specs are the set's objects.
    for spec in env.cell().object_specs() {
        assert!(matches!(spec.shape, ObjectShape::Mesh(_)), "{spec:?}");
    }
}

#[test]
fn a_folder_of_broken_meshes_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("a.stl"), b"solid a\nendsolid a\n").unwrap();
    std::fs::write(dir.path().join("b.obj"), b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let scenario = Scenario::Objects { dir: dir.path().to_path_buf(), count: 2 };
    let e = SimEnv::new(EnvConfig { scenario, ..EnvConfig::default() }).unwrap_err().to_string();
    assert!(e.contains("no usable mesh") && e.contains("all 2 were refused"), "{e}");
}

/// The paper's cross-domain scenes (Table II): 30 blocks, 10 held-out procedural objects,
/// 10 held-out YCB objects, each settling in view; the domain scenes are drawn from the
/// held-out side of the split only, with the objects' own colours where they have them.
#[test]
fn the_cross_domain_scenes_settle_in_view_and_draw_held_out_objects() {
    // (A pile, or a part resting on an edge, still creeps a little: at rest is below 1 cm/s.)
    for (scenario, max_z_m) in [("blocks30", 0.15), ("dexnet", 0.12), ("daily", 0.15)] {
        let scenario: Scenario = scenario.parse().unwrap();
        let mut env = SimEnv::new(EnvConfig { scenario: scenario.clone(), ..EnvConfig::default() })
            .unwrap_or_else(|e| panic!("{scenario}: {e} (scripts/setup.sh fetches the object sets)"));
        env.reset(11).unwrap();
        let want = scenario.object_count().unwrap();
        assert_eq!(env.cell().objects().len(), want, "{scenario}");
        eprintln!("{scenario}");
        assert_settled_in_view(&mut env, max_z_m, 0.005);
        if let Scenario::Domain { domain, .. } = &scenario {
            let rule = domain.split_rule();
            for spec in env.cell().object_specs() {
                let ObjectShape::Mesh(m) = &spec.shape else { panic!("{spec:?}") };
                let stem = m.source.file_stem().unwrap().to_str().unwrap();
                assert_eq!(rule.split_of(stem), Split::HeldOut, "{scenario}: {stem}");
                assert!(m.principal_extents_m[1] <= 0.075 + 1e-9, "{stem} fits the gripper");
            }
        }
        if let Scenario::Domain { domain: Domain::DexNet, .. } = scenario {
            // pybullet's URDF colours, from the set-up's sidecars, not the palette.
            let specs = env.cell().object_specs();
            assert!(specs.iter().all(|s| matches!(&s.shape, ObjectShape::Mesh(m) if m.rgba == Some(s.rgba))));
        }
    }
}
