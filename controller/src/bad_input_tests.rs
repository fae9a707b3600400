//! Bad input, table-driven (issue 18): every kind of malformed frame goes through the
//! cell's own perception stages ([`Perception::process_frame`], what runs on frames from
//! the camera service), and each must
//!
//! * produce no plan (so the motion thread is handed nothing: no motion follows),
//! * count exactly once, under its own counter (a frame-rejection kind, or projection
//!   rejects for a frame that does not match the calibration),
//! * and be refused with a message that states its cause once.
//!
//! A good frame between the bad ones must still plan: a refusal loses nothing.

use crate::config::StageBudgets;
use crate::perception::{Perception, PerceptionRequest};
use hpsg_calib::config::Calibration;
use hpsg_calib::synthetic::{Scene, SceneBox, render};
use hpsg_hal::frame::{FRAME_MAGIC, FrameErrorKind, FrameLimits, FrameValidator, RgbdFrame, monotonic_now_ns};
use hpsg_models::Pipeline;
use hpsg_models::contract::ModelKind;
use hpsg_models::runtime::RuntimeConfig;
use std::path::Path;
use std::time::Duration;

fn repo(path: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

/// How a case is counted.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Counted {
    Frame(FrameErrorKind),
    Projection,
}

struct Case {
    name: &'static str,
    /// Breaks a good frame whose sequence is `seq` (and capture time now).
    spoil: fn(&mut RgbdFrame),
    counted: Counted,
    /// The refusal message contains this, exactly once.
    message: &'static str,
}

fn cases() -> Vec<Case> {
    vec![
        Case {
            name: "wrong magic",
            spoil: |f| f.header.magic = FRAME_MAGIC ^ 1,
            counted: Counted::Frame(FrameErrorKind::WrongVersion),
            message: "magic",
        },
        Case {
            name: "zero size",
            spoil: |f| f.header.width = 0,
            counted: Counted::Frame(FrameErrorKind::BadSize),
            message: "is invalid",
        },
        Case {
            name: "payload larger than the shared-memory slot (truncated)",
            spoil: |f| f.header.height = 100_000,
            counted: Counted::Frame(FrameErrorKind::BadSize),
            message: "is invalid",
        },
        Case {
            name: "unknown depth format",
            spoil: |f| f.header.depth_format = 77,
            counted: Counted::Frame(FrameErrorKind::BadFormat),
            message: "unsupported pixel formats",
        },
        Case {
            name: "NaN depth scale (NaN depth)",
            spoil: |f| f.header.depth_scale_m = f32::NAN,
            counted: Counted::Frame(FrameErrorKind::BadDepthScale),
            message: "not a positive finite number",
        },
        Case {
            name: "infinite depth scale (Inf depth)",
            spoil: |f| f.header.depth_scale_m = f32::INFINITY,
            counted: Counted::Frame(FrameErrorKind::BadDepthScale),
            message: "not a positive finite number",
        },
        Case {
            name: "sequence 0",
            spoil: |f| f.header.sequence = 0,
            counted: Counted::Frame(FrameErrorKind::ZeroSequence),
            message: "sequence is 0",
        },
        Case {
            name: "sequence wrap (back to 1 after a high number)",
            spoil: |f| f.header.sequence = 1,
            counted: Counted::Frame(FrameErrorKind::OutOfOrder),
            message: "is not after the last accepted",
        },
        Case {
            name: "clock jump backwards (captured 10 s ago)",
            spoil: |f| f.header.capture_time_ns = f.header.capture_time_ns.saturating_sub(10_000_000_000),
            counted: Counted::Frame(FrameErrorKind::Stale),
            message: "frame is stale",
        },
        Case {
            name: "clock jump forwards (captured 10 s from now)",
            spoil: |f| f.header.capture_time_ns += 10_000_000_000,
            counted: Counted::Frame(FrameErrorKind::FromTheFuture),
            message: "in the future",
        },
        Case {
            name: "no valid depth",
            spoil: |f| f.depth_used_mut().fill(0),
            counted: Counted::Frame(FrameErrorKind::NoValidDepth),
            message: "valid pixels",
        },
        Case {
            name: "corrupt payload under a checksum",
            spoil: |f| {
                f.seal_checksum();
                f.color_used_mut()[1000] ^= 0xff;
            },
            counted: Counted::Frame(FrameErrorKind::Corrupt),
            message: "checksum mismatch",
        },
        Case {
            name: "another camera",
            spoil: |f| f.header.camera_id = 9,
            counted: Counted::Frame(FrameErrorKind::WrongCamera),
            message: "from camera 9",
        },
        Case {
            name: "colour/depth of another image size than the calibration",
            spoil: |f| {
                f.header.width = 320;
                f.header.height = 240;
            },
            counted: Counted::Projection,
            message: "",
        },
    ]
}

fn good_frame(cal: &Calibration) -> Box<RgbdFrame> {
    let block = |x: f64, y: f64| SceneBox {
        min: [x - 0.02, y - 0.02, 0.0],
        max: [x + 0.02, y + 0.02, 0.04],
        color: [200, 40, 40],
    };
    let scene = Scene { table_z: 0.0, table_color: [60, 60, 60], boxes: vec![block(0.45, 0.0), block(0.55, 0.1)] };
    let synthetic = render(cal.camera(), &scene, 0.0001);
    let mut frame = RgbdFrame::new_boxed();
    frame.header = synthetic.header;
    frame.color_used_mut().copy_from_slice(&synthetic.color);
    frame.depth_used_mut().copy_from_slice(&synthetic.depth);
    frame
}

#[test]
fn every_malformed_frame_is_refused_counted_once_and_never_planned() {
    let calibration = Calibration::from_file(repo("calib/cells/sim.toml")).unwrap();
    let good = good_frame(&calibration);
    let cell = crate::config::CellConfig::load(&repo("cells/sim.toml")).unwrap();
    let pipeline =
        Pipeline::load(&repo("models/shipped/reference-fcn.onnx"), ModelKind::Policy, &RuntimeConfig::default())
            .unwrap();
    let b = 60_000.0;
    let budgets =
        StageBudgets { validate: b, heightmap: b, preprocess: b, infer: b, postprocess: b, select: b, pose: b };
    // As the cell sets them (Perception::for_cell): this camera only, checksums verified.
    let limits =
        FrameLimits { max_age_ms: 5_000.0, camera_id: Some(0), verify_checksum: true, ..FrameLimits::default() };
    let service = format!("hpsg/test/bad-input/{}", std::process::id());
    let mut p = Perception::new(
        &service,
        limits.clone(),
        calibration,
        cell.file.motion,
        pipeline,
        budgets,
        Duration::from_secs(5),
        3,
    )
    .unwrap();
    let req = PerceptionRequest { not_before_ns: 0, joints: cell.file.motion.home, epsilon: 0.0 };
    let mut seq = 1000;
    let mut fresh = |f: &RgbdFrame| {
        let mut g = RgbdFrame::new_boxed();
        g.header = f.header;
        g.color_used_mut().copy_from_slice(f.color_used());
        g.depth_used_mut().copy_from_slice(f.depth_used());
        seq += 1;
        g.header.sequence = seq;
        g.header.capture_time_ns = monotonic_now_ns();
        g
    };
    assert!(p.process_frame(&fresh(&good), &req).unwrap().is_some(), "the good frame plans");
    for case in cases() {
        let before = (p.frame_stats().clone(), p.counters.projection_rejects);
        let mut frame = fresh(&good);
        (case.spoil)(&mut frame);
        // The cause, stated by the validator the cell uses (a fresh one: same limits).
        if let Counted::Frame(_) = case.counted {
            let mut v = FrameValidator::new(limits.clone());
            if case.name.starts_with("sequence wrap") {
                v.validate(&fresh(&good), monotonic_now_ns()).unwrap();
            }
            let err = v.validate(&frame, monotonic_now_ns()).expect_err(case.name).to_string();
            assert_eq!(err.matches(case.message).count(), 1, "{}: {err}", case.name);
        }
        let result = p.process_frame(&frame, &req);
        assert!(matches!(result, Ok(None)), "{}: a plan (or a fault) came of it: {result:?}", case.name);
        let after = (p.frame_stats().clone(), p.counters.projection_rejects);
        match case.counted {
            Counted::Frame(kind) => {
                assert_eq!(after.0.rejected_of(kind), before.0.rejected_of(kind) + 1, "{}: its counter", case.name);
                assert_eq!(after.0.rejected_total(), before.0.rejected_total() + 1, "{}: counted once", case.name);
                assert_eq!(after.1, before.1, "{}", case.name);
            }
            Counted::Projection => {
                assert_eq!(after.1, before.1 + 1, "{}: projection rejects", case.name);
                assert_eq!(after.0.rejected_total(), before.0.rejected_total(), "{}: counted once", case.name);
            }
        }
        // Nothing lost: the next good frame still plans.
        assert!(p.process_frame(&fresh(&good), &req).unwrap().is_some(), "after {}", case.name);
    }
}

/// Malformed cell files: refused at load with a message naming the file and the cause
/// (once), before any device is opened.
#[test]
fn every_malformed_cell_file_is_refused_with_its_cause() {
    let good = std::fs::read_to_string(repo("cells/sim.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    // The cell file's relative paths resolve against its folder: use absolute ones.
    let good = good.replace("\"../calib/cells/sim.toml\"", &format!("{:?}", repo("calib/cells/sim.toml"))).replace(
        "\"../models/shipped/hpsg-binary-blocks10.onnx\"",
        &format!("{:?}", repo("models/shipped/hpsg-binary-blocks10.onnx")),
    );
    let path = dir.path().join("cell.toml");
    std::fs::write(&path, &good).unwrap();
    crate::config::CellConfig::load(&path).expect("the edited sim cell file loads");
    let big = format!("{good}\n{}", "# padding\n".repeat(120_000));
    let cases: Vec<(&str, String, &str)> = vec![
        ("empty", String::new(), "missing field `version`"),
        ("oversized", big, "more than 1048576 bytes"),
        ("not TOML", "version = = 1".into(), "parsing cell file"),
        ("unknown key", good.replace("[policy]", "[policy]\nthreads = 2"), "unknown field `threads`"),
        ("future version", good.replace("version = 1", "version = 2"), "version 2 is not supported"),
        ("negative budget", good.replace("infer = 1000.0", "infer = -1.0"), "budgets_ms.infer"),
        ("epsilon out of range", good.replace("epsilon = 0.0", "epsilon = 1.5"), "policy.epsilon"),
        ("missing model", good.replace("hpsg-binary-blocks10.onnx", "gone.onnx"), "does not exist"),
        ("realtime priority", good.replace("[device]", "[realtime]\nperception_priority = 0\n\n[device]"), "1..=99"),
    ];
    for (name, text, want) in cases {
        std::fs::write(&path, &text).unwrap();
        let err = format!("{:#}", crate::config::CellConfig::load(&path).expect_err(name));
        assert_eq!(err.matches(want).count(), 1, "{name}: {err}");
        assert!(err.contains("cell.toml"), "{name}: the file is named: {err}");
    }
}

/// Malformed calibration files: refused by [`Calibration::from_file`] (what the cell
/// loads before anything moves; the cell's error names the file) with the cause, once.
#[test]
fn every_malformed_calibration_is_refused_with_its_cause() {
    let good = std::fs::read_to_string(repo("calib/cells/sim.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("calib.toml");
    std::fs::write(&path, &good).unwrap();
    Calibration::from_file(&path).expect("the shipped sim calibration loads");
    let big = format!("{good}\n{}", "# padding\n".repeat(120_000));
    let rot = "    [0.0, -1.0, 0.0],\n    [0.0, 0.0, -1.0],";
    let cases: Vec<(&str, String, &str)> = vec![
        ("empty", String::new(), "missing field `version`"),
        ("oversized", big, "1048576 bytes"),
        ("not TOML", "version = = 1".into(), "calib.toml"),
        ("unknown key", good.replace("[grasp]", "[grasp]\nspeed = 1.0"), "unknown field `speed`"),
        ("future version", good.replace("version = 1", "version = 2"), "version 2"),
        (
            "rotation not orthonormal",
            good.replace(rot, "    [0.0, -1.0, 0.1],\n    [0.0, 0.0, -1.0],"),
            "not orthonormal",
        ),
        ("rotation a reflection", good.replace(rot, "    [0.0, 1.0, 0.0],\n    [0.0, 0.0, -1.0],"), "reflection"),
        (
            "infinite translation",
            good.replace("translation_m = [0.5, 0.0, 1.0]", "translation_m = [0.5, 0.0, inf]"),
            "finite",
        ),
        ("NaN intrinsics", good.replace("fx = 600.0", "fx = nan"), "finite"),
        ("workspace outside the envelope", good.replace("x_m = [0.15, 0.85]", "x_m = [0.40, 0.85]"), "envelope"),
        (
            "camera below the workspace",
            good.replace("translation_m = [0.5, 0.0, 1.0]", "translation_m = [0.5, 0.0, -1.0]"),
            "is not above the workspace top",
        ),
        ("no-op depth scale", good.replace("depth_scale = 1.0", "depth_scale = 0.0"), "depth_scale"),
    ];
    for (name, text, want) in cases {
        assert_ne!(text, good, "{name}: the case changed nothing");
        std::fs::write(&path, &text).unwrap();
        let err = format!("{:#}", Calibration::from_file(&path).expect_err(name));
        assert_eq!(err.matches(want).count(), 1, "{name}: want {want:?} once in: {err}");
    }
}
