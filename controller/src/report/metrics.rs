//! The paper's metrics and the run's counts from the attempt and episode records (see
//! the module docs of [`crate::report`] for what counts), and the one-line summary.

use super::*;

/// The run's metrics and counts (see the module docs for the definitions).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    pub episodes: usize,
    /// Attempts (records other than `no_action`).
    pub attempts: usize,
    /// Attempts that never moved the arm (no command: unplannable, or a stop before motion).
    pub attempts_without_motion: usize,
    /// The three metrics below come from the simulator's ground truth.
    pub ground_truth: bool,
    /// Successful grasps (ground truth).
    pub successes: Option<usize>,
    /// Attempts with a collision during the descent (ground truth).
    pub collisions: Option<usize>,
    /// Episodes in which every object was grasped successfully (ground truth; the paper's
    /// completion).
    pub completed_episodes: Option<usize>,
    /// Episodes whose workspace ended empty, pushed-out objects included (ground truth).
    pub cleared_episodes: Option<usize>,
    pub grasp_success_rate: Option<f64>,
    pub completion_rate: Option<f64>,
    pub cleared_rate: Option<f64>,
    pub collision_rate: Option<f64>,
    /// Mean over episodes (with at least one attempt) of each episode's success ratio.
    pub grasp_success_rate_episode_mean: Option<f64>,
    /// Mean over episodes (with at least one attempt) of each episode's collision ratio.
    pub collision_rate_episode_mean: Option<f64>,
    /// Successes by the devices' own verdict (the object flag at the drop-off).
    pub device_successes: usize,
    pub device_success_rate: Option<f64>,
    /// Attempts where the device verdict differs from the ground truth (`None` without it).
    pub device_truth_disagreements: Option<usize>,
    pub mean_attempts_per_episode: Option<f64>,
    /// Attempts executed with a fallback candidate because the selected action could not
    /// be planned (the controller tries up to 3 more; training counts such an action as a
    /// failed attempt instead).
    pub fallback_attempts: usize,
    /// Candidates refused by the planner over the run.
    pub refused_candidates: usize,
    /// Closes that timed out on the gripper (fingers stalled without an object flag).
    pub gripper_close_timeouts: usize,
    /// Faults recorded on attempts, by kind (snake_case).
    pub faults: BTreeMap<&'static str, usize>,
    /// Faults that stopped an episode (and the run), by kind.
    pub stop_faults: BTreeMap<&'static str, usize>,
    /// Why episodes ended, by kind (snake_case).
    pub episode_ends: BTreeMap<&'static str, usize>,
}

/// Whether a record counts as a grasp attempt (everything but `no_action`).
pub(super) fn is_attempt(a: &AttemptRecord) -> bool {
    a.fault != Some(CellFault::NoAction)
}

/// No grasp was sent to the arm.
pub(super) fn without_motion(a: &AttemptRecord) -> bool {
    a.command.is_none()
}

/// `(success, collision)` by the ground truth; an attempt without motion is known to be
/// a failure without collision. `None`: unknown.
pub(super) fn true_outcome(a: &AttemptRecord) -> Option<(bool, bool)> {
    match &a.truth {
        Some(t) => Some((t.success, t.collision)),
        None if without_motion(a) => Some((false, false)),
        None => None,
    }
}

pub(super) fn ratio(num: usize, den: usize) -> Option<f64> {
    (den > 0).then(|| num as f64 / den as f64)
}

pub(super) fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Per-episode tallies from the attempt records.
#[derive(Default)]
pub(super) struct EpisodeTally {
    attempts: usize,
    successes: usize,
    collisions: usize,
    /// `(attempt number, objects remaining by the truth)` of the latest attempt.
    last: Option<(u32, Option<usize>)>,
}

/// The metrics and counts of a run (see the module docs for what counts).
pub fn summarize(episodes: &[EpisodeRecord], attempts: &[AttemptRecord]) -> RunSummary {
    let counted: Vec<&AttemptRecord> = attempts.iter().filter(|a| is_attempt(a)).collect();
    let outcomes: Vec<Option<(bool, bool)>> = counted.iter().map(|a| true_outcome(a)).collect();
    let truth_source =
        counted.iter().any(|a| a.truth.is_some()) || episodes.iter().any(|e| e.objects_at_start.is_some());
    let ground_truth = truth_source && outcomes.iter().all(Option::is_some);

    let mut per_episode: BTreeMap<u32, EpisodeTally> = BTreeMap::new();
    let mut faults = BTreeMap::new();
    for (a, outcome) in counted.iter().zip(&outcomes) {
        let tally = per_episode.entry(a.episode).or_default();
        tally.attempts += 1;
        if let Some((success, collision)) = *outcome {
            tally.successes += usize::from(success);
            tally.collisions += usize::from(collision);
        }
        if tally.last.is_none_or(|(n, _)| a.attempt >= n) {
            tally.last = Some((a.attempt, a.truth.as_ref().map(|t| t.objects_remaining)));
        }
        if let Some(f) = a.fault {
            *faults.entry(f.name()).or_insert(0) += 1;
        }
    }
    let mut stop_faults = BTreeMap::new();
    let mut episode_ends = BTreeMap::new();
    for e in episodes {
        *episode_ends.entry(e.end.name()).or_insert(0) += 1;
        if let Some(f) = e.stop_fault {
            *stop_faults.entry(f.name()).or_insert(0) += 1;
        }
    }

    let n = counted.len();
    let device_successes = counted.iter().filter(|a| a.device_success).count();
    let (successes, collisions, completed, cleared, disagreements) = if ground_truth {
        let successes = outcomes.iter().flatten().filter(|(s, _)| *s).count();
        let collisions = outcomes.iter().flatten().filter(|(_, c)| *c).count();
        let completed = episodes
            .iter()
            .filter(|e| {
                let grasped = per_episode.get(&e.episode).map_or(0, |t| t.successes);
                e.objects_at_start.is_some_and(|n| n > 0 && grasped >= n)
            })
            .count();
        let cleared = episodes
            .iter()
            .filter(|e| {
                e.end == EpisodeEnd::Cleared
                    || per_episode.get(&e.episode).and_then(|t| t.last).is_some_and(|(_, left)| left == Some(0))
            })
            .count();
        let disagreements =
            counted.iter().zip(&outcomes).filter(|(a, o)| o.is_some_and(|(s, _)| s != a.device_success));
        (Some(successes), Some(collisions), Some(completed), Some(cleared), Some(disagreements.count()))
    } else {
        (None, None, None, None, None)
    };
    // Per-episode ratios, over the listed episodes that have attempts.
    let episode_ratios = |pick: fn(&EpisodeTally) -> usize| -> Option<f64> {
        let ratios: Vec<f64> = episodes
            .iter()
            .filter_map(|e| per_episode.get(&e.episode))
            .filter_map(|t| ratio(pick(t), t.attempts))
            .collect();
        mean(&ratios)
    };
    let (success_mean, collision_mean) =
        if ground_truth { (episode_ratios(|t| t.successes), episode_ratios(|t| t.collisions)) } else { (None, None) };

    RunSummary {
        episodes: episodes.len(),
        attempts: n,
        attempts_without_motion: counted.iter().filter(|a| without_motion(a)).count(),
        ground_truth,
        successes,
        collisions,
        completed_episodes: completed,
        cleared_episodes: cleared,
        grasp_success_rate: successes.and_then(|s| ratio(s, n)),
        completion_rate: completed.and_then(|c| ratio(c, episodes.len())),
        cleared_rate: cleared.and_then(|c| ratio(c, episodes.len())),
        collision_rate: collisions.and_then(|c| ratio(c, n)),
        grasp_success_rate_episode_mean: success_mean,
        collision_rate_episode_mean: collision_mean,
        device_successes,
        device_success_rate: ratio(device_successes, n),
        device_truth_disagreements: disagreements,
        mean_attempts_per_episode: ratio(n, episodes.len()),
        fallback_attempts: counted.iter().filter(|a| a.refused_candidates > 0 && a.command.is_some()).count(),
        refused_candidates: counted.iter().map(|a| a.refused_candidates as usize).sum(),
        gripper_close_timeouts: counted
            .iter()
            .filter(|a| {
                a.fault == Some(CellFault::DeviceTimeout)
                    && a.fault_device == Some(hpsg_hal::devices::Device::Gripper)
                    && a.fault_phase == Some(hpsg_hal::devices::GraspPhase::Close)
            })
            .count(),
        faults,
        stop_faults,
        episode_ends,
    }
}

/// A rate as a percentage with two decimals (as in the paper's tables), or "n/a".
pub(super) fn pct(rate: Option<f64>) -> String {
    match rate {
        Some(r) if r.is_finite() => format!("{:.2} %", r * 100.0),
        _ => "n/a".to_string(),
    }
}

/// "40.00 % (2/5)" or "n/a".
pub(super) fn pct_of(rate: Option<f64>, num: Option<usize>, den: usize) -> String {
    match (rate, num) {
        (Some(_), Some(k)) => format!("{} ({k}/{den})", pct(rate)),
        _ => "n/a".to_string(),
    }
}

pub(super) fn counts_text(counts: &BTreeMap<&'static str, usize>) -> String {
    let parts: Vec<String> = counts.iter().map(|(k, v)| format!("{k} {v}")).collect();
    parts.join(", ")
}

/// One human line for the terminal, e.g.
/// `5 episodes, 42 attempts (8.4/episode): grasp success 88.10 % (37/42), completion
/// 100.00 % (5/5), collision 4.76 % (2/42) [ground truth; cleared 100.00 % (5/5)]; device
/// view 85.71 % (36/42)`.
pub fn summary_line(s: &RunSummary) -> String {
    let per_episode = match s.mean_attempts_per_episode {
        Some(m) if m.is_finite() => format!(" ({m:.1}/episode)"),
        _ => String::new(),
    };
    let mut line = format!("{} episodes, {} attempts{per_episode}: ", s.episodes, s.attempts);
    let device = pct_of(s.device_success_rate, Some(s.device_successes), s.attempts);
    if s.ground_truth {
        line += &format!(
            "grasp success {}, completion {}, collision {} [ground truth; cleared {}]; device view {device}",
            pct_of(s.grasp_success_rate, s.successes, s.attempts),
            pct_of(s.completion_rate, s.completed_episodes, s.episodes),
            pct_of(s.collision_rate, s.collisions, s.attempts),
            pct_of(s.cleared_rate, s.cleared_episodes, s.episodes),
        );
        if let Some(d) = s.device_truth_disagreements.filter(|d| *d > 0) {
            line += &format!(" ({d} disagree with the truth)");
        }
    } else {
        line += &format!("grasp success {device} [device view; no ground truth], completion n/a, collision n/a");
    }
    if !s.faults.is_empty() {
        line += &format!("; faults: {}", counts_text(&s.faults));
    }
    if !s.stop_faults.is_empty() {
        line += &format!("; stopped by: {}", counts_text(&s.stop_faults));
    }
    line
}
