//! Camera-pose calibration: `base_from_camera` and the depth scale from paired 3D points.
//!
//! # Procedure on a cell
//!
//! The gripper holds a target (e.g. a checkerboard corner or a sphere). The robot moves it to
//! N known TCP positions spread over the workspace at several heights (`point_in_base`, from
//! the arm's forward kinematics); at each, the camera measures the target
//! (`point_in_camera`, from the pixel and the **raw** metric depth: frame units x
//! `depth_scale_m`, without the calibration's depth-scale correction). Then
//!
//! `point_in_base = base_from_camera * (depth_scale * point_in_camera)`
//!
//! because a depth-scale error scales the whole back-projected point along its ray. That is
//! a similarity transform, solved in closed form by Umeyama's method (Kabsch with scale;
//! S. Umeyama, IEEE PAMI 13(4), 1991). With `estimate_depth_scale = false` the scale is
//! fixed at 1 (pure Kabsch).
//!
//! # Outliers
//!
//! Target detections fail (specular highlights, a finger occluding the target, a depth
//! hole), so the solve is robust: RANSAC over minimal 3-point samples scored by the median
//! residual (LMedS; needs no threshold and tolerates up to 50 % outliers), then inliers are
//! points within `threshold = clamp(4 sigma, 0.3 mm, 10 mm)` (sigma from the median, for 3D
//! Gaussian noise) or a given threshold, and the fit is refined on the inliers until the set is
//! stable. Residuals are reported in millimetres. Deterministic: the RNG is seeded.
//!
//! # Input files (`hpsg calib solve`)
//!
//! * CSV with a header: `base_x,base_y,base_z,cam_x,cam_y,cam_z` (metres), or
//!   `base_x,base_y,base_z,u,v,depth_m` (pixel + raw metric depth; needs the camera
//!   intrinsics from a calibration file). `#` starts a comment line; columns may come in
//!   any order, names are case-insensitive (read with the `csv` crate).
//! * JSON: an array of `{"base": [x, y, z], "camera": [x, y, z]}` or
//!   `{"base": [x, y, z], "pixel": [u, v], "depth_m": d}`.

use crate::camera::CameraModel;
use crate::config::PoseSection;
use hpsg_hal::geometry::UrPose;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One robot-measured / camera-measured point pair (metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PointPair {
    pub point_in_base: [f64; 3],
    pub point_in_camera: [f64; 3],
}

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveOptions {
    /// Estimate the depth scale (else fix it at 1).
    pub estimate_depth_scale: bool,
    /// Inlier threshold in metres; automatic (from the median residual) if `None`.
    pub inlier_threshold_m: Option<f64>,
    /// RANSAC samples.
    pub ransac_iterations: usize,
    /// RNG seed (results are reproducible).
    pub seed: u64,
}

impl Default for SolveOptions {
    fn default() -> Self {
        Self { estimate_depth_scale: true, inlier_threshold_m: None, ransac_iterations: 500, seed: 0x4850_5347 }
    }
}

/// Why a solve failed.
#[derive(Debug, thiserror::Error)]
pub enum SolveError {
    #[error("cannot read {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}{}: {message}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Parse { path: PathBuf, line: Option<usize>, message: String },
    #[error("observation {index} gives a pixel and depth; pass the calibration file so they can be back-projected")]
    NeedCamera { index: usize },
    #[error("observation {index}: pixel ({u}, {v}) with depth {depth_m} m cannot be back-projected")]
    BadObservation { index: usize, u: f64, v: f64, depth_m: f64 },
    #[error("{got} point pairs; at least {min} are needed (use 10 or more, spread over the workspace)")]
    TooFewPoints { got: usize, min: usize },
    #[error("point pair {index} is not finite")]
    NotFinite { index: usize },
    #[error("points are degenerate: {0}")]
    Degenerate(String),
    #[error(
        "only {inliers} of {total} points agree within {threshold_mm:.2} mm; more than half are outliers, check the \
         target detection"
    )]
    TooManyOutliers { inliers: usize, total: usize, threshold_mm: f64 },
}

/// Upper bound of the automatic inlier threshold: a point 10 mm off is wrong for a grasping
/// cell, whatever the noise.
pub const MAX_AUTO_THRESHOLD_M: f64 = 0.01;

/// Minimum number of pairs accepted (3 for the transform, plus redundancy to check it).
pub const MIN_PAIRS: usize = 6;

/// A similarity transform `b = s R a + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    pub scale: f64,
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
}

impl Similarity {
    /// Applies the transform to a point.
    pub fn apply(&self, a: &Vector3<f64>) -> Vector3<f64> {
        self.scale * (self.rotation * a) + self.translation
    }
    /// The rigid part as `base_from_camera`.
    pub fn isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.translation),
            UnitQuaternion::from_rotation_matrix(&self.rotation),
        )
    }
}

/// Umeyama's closed-form least-squares similarity mapping `from[i]` onto `to[i]`; with
/// `with_scale = false`, Kabsch (scale 1). Needs 3 non-collinear points.
pub fn umeyama(from: &[Vector3<f64>], to: &[Vector3<f64>], with_scale: bool) -> Result<Similarity, SolveError> {
    let n = from.len();
    if n < 3 || to.len() != n {
        return Err(SolveError::TooFewPoints { got: n.min(to.len()), min: 3 });
    }
    let inv_n = 1.0 / n as f64;
    let mu_a = from.iter().sum::<Vector3<f64>>() * inv_n;
    let mu_b = to.iter().sum::<Vector3<f64>>() * inv_n;
    let mut cov = Matrix3::zeros();
    let mut cov_a = Matrix3::zeros();
    let mut var_a = 0.0;
    for (a, b) in from.iter().zip(to) {
        let (da, db) = (a - mu_a, b - mu_b);
        cov += db * da.transpose();
        cov_a += da * da.transpose();
        var_a += da.norm_squared();
    }
    cov *= inv_n;
    cov_a *= inv_n;
    var_a *= inv_n;
    // Collinear points leave the rotation about their line undetermined.
    let spread = cov_a.symmetric_eigenvalues();
    let mut ev: [f64; 3] = [spread[0], spread[1], spread[2]];
    ev.sort_by(|a, b| b.total_cmp(a));
    if ev[1] < 1e-10 || ev[1] < 1e-8 * ev[0] {
        return Err(SolveError::Degenerate(format!(
            "the points are (nearly) collinear (spread {:.2} mm x {:.3} mm)",
            ev[0].sqrt() * 1e3,
            ev[1].max(0.0).sqrt() * 1e3
        )));
    }
    let svd = cov.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(SolveError::Degenerate("SVD failed".into()));
    };
    // Reflection guard: force det(R) = +1.
    let mut s = Matrix3::identity();
    if (u.determinant() * v_t.determinant()) < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let r = u * s * v_t;
    let scale = if with_scale {
        let d = svd.singular_values;
        (d[0] * s[(0, 0)] + d[1] * s[(1, 1)] + d[2] * s[(2, 2)]) / var_a
    } else {
        1.0
    };
    let rotation = Rotation3::from_matrix_unchecked(r);
    let translation = mu_b - scale * (rotation * mu_a);
    Ok(Similarity { scale, rotation, translation })
}

/// Residual statistics over the inliers, millimetres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ResidualStats {
    pub rms_mm: f64,
    pub mean_mm: f64,
    pub median_mm: f64,
    pub max_mm: f64,
}

/// One point's residual.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PointResidual {
    pub index: usize,
    pub residual_mm: f64,
    pub inlier: bool,
}

/// The result, as `hpsg calib solve` prints it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraPoseSolution {
    /// `base_from_camera`, as written in the calibration file.
    pub base_from_camera: PoseSection,
    /// The same pose as a rotation vector (UR pendant format).
    pub base_from_camera_ur: UrPose,
    /// Unitless depth correction (true = measured x depth_scale).
    pub depth_scale: f64,
    pub points: usize,
    pub inliers: usize,
    pub threshold_mm: f64,
    /// Over the inliers.
    pub residuals: ResidualStats,
    pub per_point: Vec<PointResidual>,
    /// TOML to paste into `[camera]` of the calibration file.
    pub toml: String,
    /// Things worth a look (large residuals, a depth scale far from 1, few points).
    pub warnings: Vec<String>,
    #[serde(skip)]
    pub pose: Isometry3<f64>,
}

fn median_of(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let mid = values.len() / 2;
    let (_, m, _) = values.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    *m
}

/// Solves `base_from_camera` (and the depth scale) from point pairs.
pub fn solve_camera_pose(pairs: &[PointPair], opts: &SolveOptions) -> Result<CameraPoseSolution, SolveError> {
    let n = pairs.len();
    if n < MIN_PAIRS {
        return Err(SolveError::TooFewPoints { got: n, min: MIN_PAIRS });
    }
    for (index, p) in pairs.iter().enumerate() {
        if p.point_in_base.iter().chain(&p.point_in_camera).any(|v| !v.is_finite()) {
            return Err(SolveError::NotFinite { index });
        }
    }
    let cam: Vec<Vector3<f64>> = pairs.iter().map(|p| Vector3::from(p.point_in_camera)).collect();
    let base: Vec<Vector3<f64>> = pairs.iter().map(|p| Vector3::from(p.point_in_base)).collect();
    // Whole-set degeneracy first, for a clear message.
    let mut best = umeyama(&cam, &base, opts.estimate_depth_scale)?;
    let residuals = |s: &Similarity, out: &mut Vec<f64>| {
        out.clear();
        out.extend(cam.iter().zip(&base).map(|(c, b)| (s.apply(c) - b).norm()));
    };
    let mut res = Vec::with_capacity(n);
    let mut scratch = Vec::with_capacity(n);
    residuals(&best, &mut res);
    scratch.clone_from(&res);
    let mut best_median = median_of(&mut scratch);

    // RANSAC / LMedS over minimal samples.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.seed);
    let mut sample_a = [Vector3::zeros(); 3];
    let mut sample_b = [Vector3::zeros(); 3];
    for _ in 0..opts.ransac_iterations {
        let i = rng.gen_range(0..n);
        let j = rng.gen_range(0..n);
        let k = rng.gen_range(0..n);
        if i == j || j == k || i == k {
            continue;
        }
        for (slot, idx) in [i, j, k].into_iter().enumerate() {
            sample_a[slot] = cam[idx];
            sample_b[slot] = base[idx];
        }
        let Ok(model) = umeyama(&sample_a, &sample_b, opts.estimate_depth_scale) else {
            continue;
        };
        if !(0.5..2.0).contains(&model.scale) {
            continue;
        }
        residuals(&model, &mut res);
        scratch.clone_from(&res);
        let m = median_of(&mut scratch);
        if m < best_median {
            best_median = m;
            best = model;
        }
    }

    // Inlier threshold: the median of |r| for 3D Gaussian noise is ~1.538 sigma.
    // Capped: beyond 50 % outliers the median is an outlier's residual, and a threshold
    // derived from it would accept them all.
    let threshold =
        opts.inlier_threshold_m.unwrap_or_else(|| (4.0 * best_median / 1.538).clamp(0.3e-3, MAX_AUTO_THRESHOLD_M));
    let mut inliers: Vec<bool> = vec![false; n];
    residuals(&best, &mut res);
    for it in 0..20 {
        let next: Vec<bool> = res.iter().map(|&r| r <= threshold).collect();
        if it > 0 && next == inliers {
            break;
        }
        inliers = next;
        let count = inliers.iter().filter(|&&b| b).count();
        if count < (n / 2).max(MIN_PAIRS.min(n)) {
            return Err(SolveError::TooManyOutliers { inliers: count, total: n, threshold_mm: threshold * 1e3 });
        }
        let (ic, ib): (Vec<_>, Vec<_>) =
            cam.iter().zip(&base).zip(&inliers).filter(|(_, keep)| **keep).map(|((c, b), _)| (*c, *b)).unzip();
        best = umeyama(&ic, &ib, opts.estimate_depth_scale)?;
        residuals(&best, &mut res);
    }
    let count = inliers.iter().filter(|&&b| b).count();
    let mut inlier_res: Vec<f64> = res.iter().zip(&inliers).filter(|(_, k)| **k).map(|(r, _)| r * 1e3).collect();
    let rms = (inlier_res.iter().map(|r| r * r).sum::<f64>() / count as f64).sqrt();
    let mean = inlier_res.iter().sum::<f64>() / count as f64;
    let max = inlier_res.iter().copied().fold(0.0, f64::max);
    let median = median_of(&mut inlier_res);
    let stats = ResidualStats { rms_mm: rms, mean_mm: mean, median_mm: median, max_mm: max };

    let pose = best.isometry();
    let section = PoseSection::from_isometry(&pose);
    let mut warnings = Vec::new();
    if count < 10 {
        warnings.push(format!("only {count} inliers: use 10 or more points spread over the workspace"));
    }
    if rms > 2.0 {
        warnings.push(format!("inlier RMS residual {rms:.2} mm is large for a grasping cell (expect < 2 mm)"));
    }
    if (best.scale - 1.0).abs() > 0.05 {
        warnings.push(format!("depth scale {:.4} is more than 5 % from 1; check the depth units", best.scale));
    }
    if count < n {
        warnings.push(format!("{} outliers rejected (residual > {:.2} mm)", n - count, threshold * 1e3));
    }
    let toml = solution_toml(&section, best.scale);
    Ok(CameraPoseSolution {
        base_from_camera: section,
        base_from_camera_ur: UrPose::from_isometry(&pose),
        depth_scale: best.scale,
        points: n,
        inliers: count,
        threshold_mm: threshold * 1e3,
        residuals: stats,
        per_point: res
            .iter()
            .zip(&inliers)
            .enumerate()
            .map(|(index, (r, &inlier))| PointResidual { index, residual_mm: r * 1e3, inlier })
            .collect(),
        toml,
        warnings,
        pose,
    })
}

fn solution_toml(section: &PoseSection, scale: f64) -> String {
    let t = section.translation_m;
    let mut s = format!(
        "# in [camera]\ndepth_scale = {scale:.6}\n\n[camera.base_from_camera]\ntranslation_m = [{:.6}, {:.6}, {:.6}]\n",
        t[0], t[1], t[2]
    );
    if let Some(m) = section.rotation_matrix {
        s.push_str("rotation_matrix = [\n");
        for row in m {
            s.push_str(&format!("    [{:.9}, {:.9}, {:.9}],\n", row[0], row[1], row[2]));
        }
        s.push_str("]\n");
    }
    s
}

/// One observation as read from a file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Observation {
    /// Robot point and camera point (metres).
    Points { base: [f64; 3], camera: [f64; 3] },
    /// Robot point and pixel + raw metric depth.
    Pixel { base: [f64; 3], u: f64, v: f64, depth_m: f64 },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonObservation {
    base: [f64; 3],
    #[serde(default)]
    camera: Option<[f64; 3]>,
    #[serde(default)]
    pixel: Option<[f64; 2]>,
    #[serde(default)]
    depth_m: Option<f64>,
}

/// Reads observations from a `.csv` or `.json` file (see the module docs).
pub fn read_observations(path: &Path) -> Result<Vec<Observation>, SolveError> {
    let text = std::fs::read_to_string(path).map_err(|source| SolveError::Io { path: path.into(), source })?;
    let is_json = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("json"));
    if is_json { parse_json(&text, path) } else { parse_csv(&text, path) }
}

fn parse_json(text: &str, path: &Path) -> Result<Vec<Observation>, SolveError> {
    let perr = |line: Option<usize>, message: String| SolveError::Parse { path: path.into(), line, message };
    let items: Vec<JsonObservation> = serde_json::from_str(text).map_err(|e| perr(Some(e.line()), e.to_string()))?;
    items
        .into_iter()
        .enumerate()
        .map(|(i, o)| match (o.camera, o.pixel, o.depth_m) {
            (Some(camera), None, None) => Ok(Observation::Points { base: o.base, camera }),
            (None, Some([u, v]), Some(depth_m)) => Ok(Observation::Pixel { base: o.base, u, v, depth_m }),
            _ => Err(perr(None, format!("observation {i}: give either \"camera\", or \"pixel\" and \"depth_m\""))),
        })
        .collect()
}

/// One CSV row. The header decides which of the optional columns a file has (checked once,
/// before the rows); an empty cell reads as `None` and is refused row by row.
#[derive(Deserialize)]
struct CsvRow {
    base_x: f64,
    base_y: f64,
    base_z: f64,
    cam_x: Option<f64>,
    cam_y: Option<f64>,
    cam_z: Option<f64>,
    u: Option<f64>,
    v: Option<f64>,
    depth_m: Option<f64>,
}

/// CSV through the `csv` crate: `#` comment lines, blank lines, surrounding spaces, quoted
/// cells and CRLF line ends are all accepted; column names are case-insensitive and may
/// come in any order (extra columns are ignored). Errors name the file and line.
fn parse_csv(text: &str, path: &Path) -> Result<Vec<Observation>, SolveError> {
    let perr = |line: usize, message: String| SolveError::Parse { path: path.into(), line: Some(line), message };
    let at = |pos: Option<&csv::Position>| line_of(text, pos);
    let cerr = |e: csv::Error| csv_error(&e, path, at(e.position()));
    let mut reader = csv::ReaderBuilder::new().comment(Some(b'#')).trim(csv::Trim::All).from_reader(text.as_bytes());
    let header = reader.headers().map_err(cerr)?.clone();
    if header.iter().all(str::is_empty) {
        return Err(perr(1, "empty file: expected a header line".into()));
    }
    let hline = at(header.position());
    let header: csv::StringRecord = header.iter().map(str::to_ascii_lowercase).collect();
    let has = |names: [&str; 3]| names.iter().all(|n| header.iter().any(|h| h == *n));
    if !has(["base_x", "base_y", "base_z"]) {
        return Err(perr(hline, "header needs base_x,base_y,base_z".into()));
    }
    let kind_points = match (has(["cam_x", "cam_y", "cam_z"]), has(["u", "v", "depth_m"])) {
        (true, false) => true,
        (false, true) => false,
        _ => return Err(perr(hline, "header needs either cam_x,cam_y,cam_z or u,v,depth_m (not both)".into())),
    };
    reader.set_headers(header.clone());
    let mut out = Vec::new();
    for record in reader.records() {
        let record = record.map_err(cerr)?;
        let line = at(record.position());
        let row: CsvRow = record.deserialize(Some(&header)).map_err(|e| match e.kind() {
            csv::ErrorKind::Deserialize { err, .. } => {
                let column = err.field().and_then(|i| header.get(usize::try_from(i).ok()?)).unwrap_or("?");
                let cell = err.field().and_then(|i| record.get(usize::try_from(i).ok()?)).unwrap_or("");
                match err.kind() {
                    csv::DeserializeErrorKind::ParseFloat(_) => {
                        perr(line, format!("{cell:?} is not a number (column {column})"))
                    }
                    other => perr(line, format!("column {column}: {other}")),
                }
            }
            _ => cerr(e),
        })?;
        let need = |column: &str, value: Option<f64>| value.ok_or_else(|| perr(line, format!("{column} is empty")));
        let base = [row.base_x, row.base_y, row.base_z];
        out.push(if kind_points {
            Observation::Points {
                base,
                camera: [need("cam_x", row.cam_x)?, need("cam_y", row.cam_y)?, need("cam_z", row.cam_z)?],
            }
        } else {
            Observation::Pixel {
                base,
                u: need("u", row.u)?,
                v: need("v", row.v)?,
                depth_m: need("depth_m", row.depth_m)?,
            }
        });
    }
    Ok(out)
}

/// The 1-based line of the record that starts at `pos`. csv 1.4 puts a record's position
/// (byte and line) where it started scanning, i.e. on the first of any comment and blank
/// lines it skipped before the record, so the line is computed here from the byte offset,
/// past those lines.
fn line_of(text: &str, pos: Option<&csv::Position>) -> usize {
    let bytes = text.as_bytes();
    let mut at = pos.and_then(|p| usize::try_from(p.byte()).ok()).unwrap_or(0).min(bytes.len());
    while at < bytes.len() {
        let end = bytes[at..].iter().position(|&b| b == b'\n').map_or(bytes.len(), |i| at + i);
        let line = &bytes[at..end];
        if !(line.is_empty() || line == b"\r" || line.starts_with(b"#")) {
            break;
        }
        at = end + 1;
    }
    1 + bytes[..at.min(bytes.len())].iter().filter(|&&b| b == b'\n').count()
}

/// A `csv` error as a [`SolveError::Parse`] naming the file and `line`.
fn csv_error(e: &csv::Error, path: &Path, line: usize) -> SolveError {
    let message = match e.kind() {
        csv::ErrorKind::UnequalLengths { expected_len, len, .. } => {
            format!("{len} fields, the header has {expected_len}")
        }
        csv::ErrorKind::Utf8 { err, .. } => format!("not UTF-8: {err}"),
        _ => e.to_string(),
    };
    SolveError::Parse { path: path.into(), line: Some(line), message }
}

/// Turns observations into point pairs; pixel observations need the camera model (its
/// intrinsics and distortion; its depth scale and pose are ignored).
pub fn pairs_from_observations(
    obs: &[Observation],
    camera: Option<&CameraModel>,
) -> Result<Vec<PointPair>, SolveError> {
    obs.iter()
        .enumerate()
        .map(|(index, o)| match *o {
            Observation::Points { base, camera } => Ok(PointPair { point_in_base: base, point_in_camera: camera }),
            Observation::Pixel { base, u, v, depth_m } => {
                let cam = camera.ok_or(SolveError::NeedCamera { index })?;
                let ray = cam.ray(u, v).filter(|_| depth_m > 0.0 && depth_m.is_finite());
                let p = ray.ok_or(SolveError::BadObservation { index, u, v, depth_m })? * depth_m;
                Ok(PointPair { point_in_base: base, point_in_camera: [p.x, p.y, p.z] })
            }
        })
        .collect()
}

/// `hpsg calib solve`: read a CSV/JSON file of observations and solve.
pub fn solve_file(
    path: &Path,
    camera: Option<&CameraModel>,
    opts: &SolveOptions,
) -> Result<CameraPoseSolution, SolveError> {
    let obs = read_observations(path)?;
    let pairs = pairs_from_observations(&obs, camera)?;
    solve_camera_pose(&pairs, opts)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::tests::sim;
    use rand_chacha::ChaCha8Rng;
    use std::io::Write;

    fn gauss(rng: &mut ChaCha8Rng) -> f64 {
        // Box-Muller; avoids a distributions dependency.
        let u1: f64 = rng.gen_range(1e-12..1.0);
        let u2: f64 = rng.gen_range(0.0..1.0);
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    /// A camera 0.97 m above the table, looking down with a few degrees of tilt and yaw.
    fn true_pose() -> Isometry3<f64> {
        let r = UnitQuaternion::from_euler_angles(3f64.to_radians(), -2f64.to_radians(), 10f64.to_radians())
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        Isometry3::from_parts(Translation3::new(0.52, -0.03, 0.97), r)
    }

    /// TCP positions on a 5 x 5 x 4 grid over the workspace; camera points with depth-scale
    /// error `1 / scale`, Gaussian noise (sigma_xy lateral, sigma_z along the optical axis, in
    /// metres) and a fraction of gross outliers (2-10 cm off).
    fn synthetic(
        seed: u64,
        scale: f64,
        sigma_xy: f64,
        sigma_z: f64,
        outlier_fraction: f64,
    ) -> (Vec<PointPair>, Vec<bool>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let cam_from_base = true_pose().inverse();
        let mut pairs = Vec::new();
        for i in 0..5 {
            for j in 0..5 {
                for k in 0..4 {
                    let base = Vector3::new(0.3 + 0.1 * i as f64, -0.2 + 0.1 * j as f64, 0.02 + 0.09 * k as f64);
                    let c = (cam_from_base * nalgebra::Point3::from(base)).coords / scale;
                    let noise =
                        Vector3::new(sigma_xy * gauss(&mut rng), sigma_xy * gauss(&mut rng), sigma_z * gauss(&mut rng));
                    let c = c + noise;
                    pairs.push(PointPair { point_in_base: base.into(), point_in_camera: c.into() });
                }
            }
        }
        let n = pairs.len();
        let n_out = (n as f64 * outlier_fraction).round() as usize;
        let mut outlier = vec![false; n];
        while outlier.iter().filter(|&&o| o).count() < n_out {
            let i = rng.gen_range(0..n);
            if outlier[i] {
                continue;
            }
            outlier[i] = true;
            let dir = Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)).normalize();
            let c = Vector3::from(pairs[i].point_in_camera) + dir * rng.gen_range(0.02..0.10);
            pairs[i].point_in_camera = c.into();
        }
        (pairs, outlier)
    }

    fn errors(sol: &CameraPoseSolution) -> (f64, f64) {
        let t = true_pose();
        let dt = (sol.pose.translation.vector - t.translation.vector).norm();
        let dr = sol.pose.rotation.angle_to(&t.rotation);
        (dt, dr)
    }

    #[test]
    fn umeyama_is_exact_without_noise() {
        let (pairs, _) = synthetic(1, 1.02, 0.0, 0.0, 0.0);
        let sol = solve_camera_pose(&pairs, &SolveOptions::default()).unwrap();
        let (dt, dr) = errors(&sol);
        assert!(dt < 1e-9 && dr < 1e-9, "{dt} {dr}");
        assert!((sol.depth_scale - 1.02).abs() < 1e-9);
        assert!(sol.residuals.max_mm < 1e-6);
        assert_eq!(sol.inliers, 100);
    }

    /// Largest error of mapping workspace points through the solved camera (what a grasp
    /// sees), over a grid of the workspace volume.
    fn workspace_error(sol: &CameraPoseSolution, true_scale: f64) -> f64 {
        let t = true_pose();
        let mut worst: f64 = 0.0;
        for i in 0..=4 {
            for j in 0..=4 {
                for k in 0..=3 {
                    let p = nalgebra::Point3::new(0.276 + 0.112 * i as f64, -0.224 + 0.112 * j as f64, 0.1 * k as f64);
                    let measured = t.inverse_transform_point(&p).coords / true_scale;
                    let mapped = sol.pose * nalgebra::Point3::from(measured * sol.depth_scale);
                    worst = worst.max((mapped - p).norm());
                }
            }
        }
        worst
    }

    #[test]
    fn recovers_known_pose_from_noisy_points_with_20_percent_outliers() {
        // 0.5 mm depth noise, 0.2 mm lateral (a target detection averaged over a few frames),
        // 20 % gross outliers, a 1.2 % depth-scale error, 8 independent data sets.
        for seed in 0..8 {
            let (pairs, outlier) = synthetic(seed, 0.988, 0.2e-3, 0.5e-3, 0.2);
            let sol = solve_camera_pose(&pairs, &SolveOptions { seed, ..Default::default() }).unwrap();
            let (dt, dr) = errors(&sol);
            assert!(dt < 1e-3, "seed {seed}: translation error {} mm", dt * 1e3);
            assert!(dr.to_degrees() < 0.1, "seed {seed}: rotation error {} deg", dr.to_degrees());
            assert!((sol.depth_scale - 0.988).abs() < 1e-3, "seed {seed}: scale {}", sol.depth_scale);
            assert!(workspace_error(&sol, 0.988) < 0.5e-3, "seed {seed}");
            // Every planted outlier is rejected, and no more than 2 good points with them.
            for (p, &o) in sol.per_point.iter().zip(&outlier) {
                if o {
                    assert!(!p.inlier, "seed {seed}: outlier {} kept ({} mm)", p.index, p.residual_mm);
                }
            }
            assert!(sol.inliers >= 78 && sol.inliers <= 80, "seed {seed}: {} inliers", sol.inliers);
            assert!(sol.residuals.rms_mm < 1.0, "{:?}", sol.residuals);
            assert!(sol.warnings.iter().any(|w| w.contains("outliers rejected")));
        }
    }

    #[test]
    fn noisier_depth_still_maps_the_workspace_within_a_millimetre() {
        // 1 mm depth noise (single frames): the camera *origin* error grows towards 1 mm (the
        // rotation error acts on the ~1 m lever arm), but points in the workspace, which is
        // what grasps use, stay well within 1 mm.
        for seed in 0..8 {
            let (pairs, _) = synthetic(100 + seed, 1.007, 0.3e-3, 1.0e-3, 0.2);
            let sol = solve_camera_pose(&pairs, &SolveOptions::default()).unwrap();
            let (dt, dr) = errors(&sol);
            assert!(dt < 2e-3 && dr.to_degrees() < 0.1, "seed {seed}: {} mm {} deg", dt * 1e3, dr.to_degrees());
            assert!(workspace_error(&sol, 1.007) < 1e-3, "seed {seed}: {} mm", workspace_error(&sol, 1.007) * 1e3);
        }
    }

    #[test]
    fn rigid_only_when_asked() {
        let (pairs, _) = synthetic(3, 1.0, 0.2e-3, 0.5e-3, 0.0);
        let opts = SolveOptions { estimate_depth_scale: false, ..Default::default() };
        let sol = solve_camera_pose(&pairs, &opts).unwrap();
        assert_eq!(sol.depth_scale, 1.0);
        let (dt, dr) = errors(&sol);
        assert!(dt < 1e-3 && dr.to_degrees() < 0.1);
        // The result drops into a calibration file and validates.
        let cal = sim().with_camera_pose(&sol.pose, sol.depth_scale).unwrap();
        assert!((cal.camera().base_from_camera.translation.vector.z - 0.97).abs() < 1e-3);
        assert!(sol.toml.contains("[camera.base_from_camera]\ntranslation_m = [0.5"), "{}", sol.toml);
    }

    #[test]
    fn reflections_are_never_returned() {
        // Mirrored camera points (a swapped axis in the detector): the best proper rotation
        // is returned, with large residuals, never a det = -1 matrix.
        let (mut pairs, _) = synthetic(4, 1.0, 0.0, 0.0, 0.0);
        for p in &mut pairs {
            p.point_in_camera[0] = -p.point_in_camera[0];
        }
        let a: Vec<_> = pairs.iter().map(|p| Vector3::from(p.point_in_camera)).collect();
        let b: Vec<_> = pairs.iter().map(|p| Vector3::from(p.point_in_base)).collect();
        let s = umeyama(&a, &b, true).unwrap();
        assert!((s.rotation.matrix().determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let (pairs, _) = synthetic(5, 1.0, 0.0, 0.0, 0.0);
        let e = solve_camera_pose(&pairs[..4], &SolveOptions::default()).unwrap_err();
        assert_eq!(e.to_string(), "4 point pairs; at least 6 are needed (use 10 or more, spread over the workspace)");
        let line: Vec<PointPair> = (0..10)
            .map(|i| {
                let x = 0.3 + 0.01 * i as f64;
                PointPair { point_in_base: [x, 0.0, 0.1], point_in_camera: [x, 0.0, 0.8] }
            })
            .collect();
        let e = solve_camera_pose(&line, &SolveOptions::default()).unwrap_err();
        assert!(e.to_string().starts_with("points are degenerate: the points are (nearly) collinear"), "{e}");
        let mut nan = pairs.clone();
        nan[3].point_in_camera[1] = f64::NAN;
        assert_eq!(
            solve_camera_pose(&nan, &SolveOptions::default()).unwrap_err().to_string(),
            "point pair 3 is not finite"
        );
        let (junk, _) = synthetic(6, 1.0, 0.3e-3, 1e-3, 0.6);
        let e = solve_camera_pose(&junk, &SolveOptions::default()).unwrap_err();
        assert!(matches!(e, SolveError::TooManyOutliers { .. }), "{e}");
    }

    fn write(dir: &tempfile::TempDir, name: &str, text: &str) -> PathBuf {
        let path = dir.path().join(name);
        std::fs::File::create(&path).unwrap().write_all(text.as_bytes()).unwrap();
        path
    }

    #[test]
    fn csv_and_json_inputs() {
        let dir = tempfile::tempdir().unwrap();
        let (pairs, _) = synthetic(7, 1.0, 0.0, 0.0, 0.0);
        let mut csv = String::from("# observations\nbase_x,base_y,base_z,cam_x,cam_y,cam_z\n");
        for p in &pairs {
            let (b, c) = (p.point_in_base, p.point_in_camera);
            csv.push_str(&format!("{},{},{},{},{},{}\n", b[0], b[1], b[2], c[0], c[1], c[2]));
        }
        let sol = solve_file(&write(&dir, "pairs.csv", &csv), None, &SolveOptions::default()).unwrap();
        assert!(errors(&sol).0 < 1e-9);
        let json = serde_json::to_string(
            &pairs
                .iter()
                .map(|p| serde_json::json!({"base": p.point_in_base, "camera": p.point_in_camera}))
                .collect::<Vec<_>>(),
        )
        .unwrap();
        let sol = solve_file(&write(&dir, "pairs.json", &json), None, &SolveOptions::default()).unwrap();
        assert!(errors(&sol).1 < 1e-9);
        let out = serde_json::to_string(&sol).unwrap();
        assert!(out.contains("\"residuals\":{\"rms_mm\":"), "{out}");

        // Pixel + depth observations go through the calibration's camera model.
        let mut cal_cam = sim().camera().clone();
        cal_cam.base_from_camera = true_pose();
        let mut px = String::from("base_x,base_y,base_z,u,v,depth_m\n");
        for p in &pairs {
            let c = nalgebra::Point3::from(p.point_in_camera);
            let uv = cal_cam.project(&c).unwrap();
            let b = p.point_in_base;
            px.push_str(&format!("{},{},{},{},{},{}\n", b[0], b[1], b[2], uv.x, uv.y, c.z));
        }
        let path = write(&dir, "pixels.csv", &px);
        let e = solve_file(&path, None, &SolveOptions::default()).unwrap_err();
        assert!(e.to_string().starts_with("observation 0 gives a pixel and depth"), "{e}");
        let sol = solve_file(&path, Some(&cal_cam), &SolveOptions::default()).unwrap();
        assert!(errors(&sol).0 < 1e-6, "{}", errors(&sol).0);

        let e = solve_file(
            &write(&dir, "bad.csv", "base_x,base_y,base_z,cam_x,cam_y,cam_z\n1,2,3,4,5\n"),
            None,
            &SolveOptions::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.ends_with("bad.csv:2: 5 fields, the header has 6"), "{e}");
        let e =
            solve_file(&write(&dir, "bad2.csv", "x,y,z\n"), None, &SolveOptions::default()).unwrap_err().to_string();
        assert!(e.ends_with("bad2.csv:1: header needs base_x,base_y,base_z"), "{e}");
        let e = solve_file(
            &write(&dir, "bad.json", "[{\"base\": [1,2,3], \"cam\": [1,2,3]}]"),
            None,
            &SolveOptions::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("unknown field `cam`"), "{e}");
    }
}
