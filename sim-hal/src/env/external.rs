//! Attempts driven from outside the twin: the controller runs the grasp primitive itself,
//! over the device link, exactly as on the real cell (`hpsg sim serve`). The twin only
//! watches: [`SimEnv::begin_external_attempt`] snapshots the scene and arms the
//! ground-truth observer, [`ExternalAttempt::phase`] receives the primitive's phases, and
//! [`SimEnv::end_external_attempt`] judges the outcome with the same rules as
//! [`SimEnv::execute_grasp`].

use super::*;
use crate::cell::ObjectState;
use hpsg_hal::devices::GraspReport;

/// An attempt in progress, driven by an external controller.
pub struct ExternalAttempt {
    truth: GroundTruth,
    before: Vec<ObjectState>,
    command: GraspCommand,
    start: AttemptStart,
}

impl std::fmt::Debug for ExternalAttempt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ExternalAttempt").field("command", &self.command).finish_non_exhaustive()
    }
}

impl ExternalAttempt {
    /// The controller's primitive entered `phase`.
    pub fn phase(&mut self, phase: GraspPhase) {
        self.truth.phase_started(phase);
    }
}

impl SimEnv {
    /// Start watching an attempt at `command` that someone else executes.
    pub fn begin_external_attempt(&mut self, command: &GraspCommand) -> SimResult<ExternalAttempt> {
        if self.episode.status.is_over() {
            return Err(SimError::EpisodeOver(self.episode.status.name()));
        }
        command.validate()?;
        Ok(ExternalAttempt {
            truth: GroundTruth::new(self.cell.clone(), command.z, None),
            before: self.cell.objects(),
            command: *command,
            start: self.attempt_start(),
        })
    }

    /// Judge an external attempt after the controller's primitive has finished (the arm is
    /// home). `report` is what the controller's devices saw, if it sent it.
    pub fn end_external_attempt(
        &mut self,
        mut attempt: ExternalAttempt,
        report: Option<GraspReport>,
    ) -> SimResult<SimAttempt> {
        attempt.truth.finished();
        // Let released or pushed objects come to rest before judging the scene.
        self.cell.step(150);
        let report = report.unwrap_or_else(GraspReport::not_run);
        self.judge_attempt(&attempt.before, &attempt.truth.carried, attempt.command, report, attempt.start)
    }
}
