//! The grasp set the agreement examples share: per scene, the scripted policy's grasp
//! first, then grasps jittered around random objects (±3 cm, one of the 8 yaw bins),
//! so one seed gives the same grasps in every example.

use hpsg_sim::prelude::*;
use rand::Rng;

/// Grasp `k` of a scene whose objects are at `poses`: `None` when the scripted policy has
/// nothing to grasp (k = 0 only).
pub fn scene_grasp(
    env: &SimEnv,
    poses: &[([f64; 3], [f64; 4])],
    k: usize,
    rng: &mut impl Rng,
) -> Result<Option<GraspCommand>, SimError> {
    if k == 0 {
        return Ok(env.oracle_grasp());
    }
    let o = &poses[rng.gen_range(0..poses.len())].0;
    Ok(Some(GraspCommand::new(
        o[0] + rng.gen_range(-0.03..0.03),
        o[1] + rng.gen_range(-0.03..0.03),
        (o[2] - 0.005).max(0.012),
        rng.gen_range(0..8) as f64 * std::f64::consts::PI / 8.0,
    )?))
}
