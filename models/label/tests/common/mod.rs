//! Shared by the tests: a preference database with a few synthetic states, their pictures
//! written as small real PNG files, made through `PrefStore` as the collector would.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use hpsg_calib::grasp::GraspAction;
use hpsg_hal::grasp::GraspCommand;
use hpsg_prefs::pictures::Picture;
use hpsg_prefs::store::CollectionSpec;
use hpsg_prefs::{Candidate, CandidateKind, GraspGeometry, LabelRecord, NewState, Outcome, PrefStore, StateId};

/// A database in a temporary folder.
pub struct Fixture {
    pub dir: tempfile::TempDir,
    pub db: PathBuf,
    pub states: Vec<StateId>,
}

impl Fixture {
    pub fn open(&self) -> PrefStore {
        PrefStore::open(&self.db).expect("open the fixture database")
    }

    pub fn labels(&self) -> Vec<LabelRecord> {
        self.open().labels().expect("read labels")
    }
}

/// Writes an RGB PNG.
pub fn write_png(path: &Path, w: u32, h: u32, rgb: &[u8]) {
    let file = std::fs::File::create(path).expect("create png");
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().expect("png header");
    writer.write_image_data(rgb).expect("png data");
}

/// A simple picture: a grey table with coloured blocks, and optionally a grasp bar.
fn scene(w: u32, h: u32, seed: u32, blocks: &[(u32, u32, [u8; 3])], grasp: Option<(u32, u32, bool)>) -> Vec<u8> {
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    for y in 0..h {
        for x in 0..w {
            let i = ((y * w + x) * 3) as usize;
            let g = 150 + ((x / 8 + y / 8 + seed) % 2) as u8 * 8;
            rgb[i..i + 3].copy_from_slice(&[g, g, g + 6]);
            for &(bx, by, colour) in blocks {
                if x.abs_diff(bx) < w / 12 && y.abs_diff(by) < h / 12 {
                    rgb[i..i + 3].copy_from_slice(&colour);
                }
            }
            if let Some((gx, gy, horizontal)) = grasp {
                let (along, across) =
                    if horizontal { (x.abs_diff(gx), y.abs_diff(gy)) } else { (y.abs_diff(gy), x.abs_diff(gx)) };
                if along < w / 7 && across < 3 {
                    rgb[i..i + 3].copy_from_slice(&[220, 30, 30]);
                }
                if along.abs_diff(w / 7) < 3 && across < 9 {
                    rgb[i..i + 3].copy_from_slice(&[20, 20, 20]);
                }
            }
        }
    }
    rgb
}

fn candidate(i: usize, q: f32) -> Candidate {
    Candidate {
        kind: if i == 0 { CandidateKind::Argmax } else { CandidateKind::Explore },
        action: GraspAction { rotation: i, row: 50 + 30 * i, col: 60 + 25 * i },
        pose: GraspCommand { x: 0.4, y: 0.05 * i as f64, z: 0.02, yaw: 0.3 * i as f64 },
        q_value: q,
        outcome: Outcome {
            success: i.is_multiple_of(2),
            descent_collision: i == 3,
            scene_changed: true,
            touched: Some(format!("block_{i}")),
            displacements: vec![],
        },
        geometry: GraspGeometry {
            target_object: Some(format!("block_{i}")),
            surface_slope_rad: 0.05 * i as f64,
            axis_angle_rad: Some(1.2),
            com_distance_m: Some(0.004 * i as f64),
        },
    }
}

/// A database with `n` states, each with all 13 pictures.
pub fn fixture(n: usize) -> Fixture {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("prefs.sqlite");
    let mut store = PrefStore::create(&db).expect("create db");
    let spec =
        CollectionSpec { model: "test.onnx".into(), model_sha256: "00".into(), scenario: "test".into(), seed: 1 };
    let collection = store.collection(&spec).expect("collection");
    let blocks: [(u32, u32, [u8; 3]); 4] =
        [(60, 70, [230, 160, 30]), (150, 60, [40, 120, 220]), (90, 160, [60, 180, 90]), (170, 170, [200, 60, 160])];
    let mut states = Vec::new();
    for k in 0..n {
        let (episode, step) = (0, k as u32);
        let sdir = store.state_dir(collection, episode, step);
        std::fs::create_dir_all(&sdir).expect("state dir");
        let candidates: [Candidate; 4] = std::array::from_fn(|i| candidate(i, 0.9 - 0.1 * i as f32));
        let seed = k as u32;
        let write =
            |p: Picture, w: u32, h: u32, rgb: Vec<u8>| write_png(&sdir.join(p.file_name().expect("name")), w, h, &rgb);
        write(Picture::HeightmapColor, 224, 224, scene(224, 224, seed, &blocks, None));
        write(Picture::HeightmapDepth, 224, 224, scene(224, 224, seed, &[], None));
        for (i, (bx, by, _)) in blocks.iter().enumerate() {
            write(Picture::Before(i), 224, 224, scene(224, 224, seed, &blocks, Some((*bx, *by, i.is_multiple_of(2)))));
            let rest: Vec<_> = blocks.iter().enumerate().filter(|(j, _)| *j != i).map(|(_, b)| *b).collect();
            write(Picture::After(i), 224, 224, scene(224, 224, seed, &rest, None));
            let frames = 4u32;
            let mut strip = Vec::new();
            let frame_rows: Vec<Vec<u8>> =
                (0..frames).map(|f| scene(120, 90, seed + f, &[(60, 45 + 6 * f, blocks[i].2)], None)).collect();
            for y in 0..90usize {
                for f in &frame_rows {
                    strip.extend_from_slice(&f[y * 120 * 3..(y + 1) * 120 * 3]);
                }
            }
            write(Picture::Front(i), 120 * frames, 90, strip);
        }
        let state = NewState { collection, episode, step, episode_seed: 7, objects_in_scene: 4, candidates };
        states.push(store.insert_state(&state).expect("insert state"));
    }
    Fixture { dir, db, states }
}
