//! Real-time scheduling for the cell PC: the `[realtime]` section of the cell file.
//!
//! ```toml
//! [realtime]
//! perception_priority = 80   # SCHED_FIFO priority 1..=99 of the perception thread
//! motion_priority = 70       # ... of the motion thread
//! perception_cpus = [1]      # CPU affinity of the perception thread
//! motion_cpus = [0]
//! preprocess_cpus = [0]      # ... of the pre-processing worker (policy.rotation_runs =
//!                            # "pipelined"; it takes the perception thread's priority)
//! lock_memory = true         # mlockall(MCL_CURRENT | MCL_FUTURE): no page faults later
//! prefault_stack_kib = 256   # touch this much of each real-time thread's stack at start
//! required = false           # true: a refused setting stops the start (error)
//! ```
//!
//! Every setting is applied with an `info` log line saying what it did, or refused with a
//! `warn` line saying why (no permission, no such CPU, …) — never silently — and the
//! outcomes are returned so that a run report or a bench can show them. Nothing here
//! panics; with `required = true` the first refusal becomes the error.
//!
//! Buffers: the perception pipeline allocates and touches all of its buffers at load (the
//! warm-up runs write every input, output and map buffer), so with `lock_memory` they stay
//! resident; `prefault_stack_kib` does the same for each real-time thread's stack.

use serde::{Deserialize, Serialize};

/// The `[realtime]` section. Absent: normal scheduling, nothing applied.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    #[serde(default)]
    pub perception_priority: Option<u8>,
    #[serde(default)]
    pub motion_priority: Option<u8>,
    #[serde(default)]
    pub perception_cpus: Option<Vec<usize>>,
    #[serde(default)]
    pub motion_cpus: Option<Vec<usize>>,
    /// Affinity of the pipelined front end's pre-processing worker (it runs at the
    /// perception thread's priority, which waits for it).
    #[serde(default)]
    pub preprocess_cpus: Option<Vec<usize>>,
    #[serde(default)]
    pub lock_memory: bool,
    #[serde(default)]
    pub prefault_stack_kib: usize,
    #[serde(default)]
    pub required: bool,
}

/// The threads that take settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, strum::IntoStaticStr)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum RtThread {
    Perception,
    Motion,
    /// The pipelined front end's worker (`hpsg_models::Pipeline::run_on_worker`).
    Preprocess,
}

/// What happened to one setting.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum RtOutcome {
    Applied { setting: String, detail: String },
    Refused { setting: String, reason: String },
}

/// A refused setting under `required = true`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("[realtime] {setting} refused: {reason} (required = true)")]
pub struct RtRefused {
    pub setting: String,
    pub reason: String,
}

/// The largest stack pre-fault accepted (a typo of MiB for KiB would otherwise overflow
/// the thread's stack).
pub const MAX_PREFAULT_STACK_KIB: usize = 1024;

impl RealtimeConfig {
    /// Checks ranges that need no system call (priority 1..=99, non-empty CPU lists,
    /// bounded stack pre-fault); the cell file loader calls it.
    pub fn check(&self) -> Result<(), String> {
        for (name, p) in [("perception_priority", self.perception_priority), ("motion_priority", self.motion_priority)]
        {
            if let Some(p) = p
                && !(1..=99).contains(&p)
            {
                return Err(format!("realtime.{name} = {p}: SCHED_FIFO priorities are 1..=99"));
            }
        }
        for (name, cpus) in [
            ("perception_cpus", &self.perception_cpus),
            ("motion_cpus", &self.motion_cpus),
            ("preprocess_cpus", &self.preprocess_cpus),
        ] {
            if let Some(c) = cpus {
                if c.is_empty() {
                    return Err(format!("realtime.{name} is empty: leave it out for no affinity"));
                }
                if let Some(&bad) = c.iter().find(|&&c| c >= libc::CPU_SETSIZE as usize) {
                    return Err(format!("realtime.{name}: CPU {bad} is beyond CPU_SETSIZE ({})", libc::CPU_SETSIZE));
                }
            }
        }
        if self.prefault_stack_kib > MAX_PREFAULT_STACK_KIB {
            return Err(format!(
                "realtime.prefault_stack_kib = {} exceeds {MAX_PREFAULT_STACK_KIB} (the thread's stack is 2 MiB)",
                self.prefault_stack_kib
            ));
        }
        Ok(())
    }

    /// What `hpsg bench perception --realtime` applies when the cell file has no
    /// `[realtime]` settings: SCHED_FIFO 80 for the perception thread, memory locked,
    /// 256 KiB of stack pre-faulted, no affinity (the twin needs the other core).
    pub fn bench_default() -> Self {
        Self { perception_priority: Some(80), lock_memory: true, prefault_stack_kib: 256, ..Self::default() }
    }

    /// Whether anything is asked for at all.
    pub fn is_empty(&self) -> bool {
        self.perception_priority.is_none()
            && self.motion_priority.is_none()
            && self.perception_cpus.is_none()
            && self.motion_cpus.is_none()
            && self.preprocess_cpus.is_none()
            && !self.lock_memory
            && self.prefault_stack_kib == 0
    }

    /// Process-wide settings (memory locking); call once at start, before the threads.
    pub fn apply_process(&self) -> Result<Vec<RtOutcome>, RtRefused> {
        let mut out = Vec::new();
        if self.lock_memory {
            // SAFETY: mlockall takes flags only and touches no Rust-visible memory.
            let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
            out.push(if rc == 0 {
                applied("lock_memory", "mlockall(MCL_CURRENT | MCL_FUTURE): all pages resident from now on".into())
            } else {
                refused("lock_memory", errno_reason("mlockall"))
            });
        }
        self.finish(out)
    }

    /// The settings of `thread`, applied to the calling thread (call first thing in it).
    pub fn apply_thread(&self, thread: RtThread) -> Result<Vec<RtOutcome>, RtRefused> {
        let (priority, cpus) = match thread {
            RtThread::Perception => (self.perception_priority, &self.perception_cpus),
            RtThread::Motion => (self.motion_priority, &self.motion_cpus),
            RtThread::Preprocess => (self.perception_priority, &self.preprocess_cpus),
        };
        let name: &'static str = thread.into();
        let mut out = Vec::new();
        if let Some(cpus) = cpus {
            out.push(set_affinity(name, cpus));
        }
        if let Some(p) = priority {
            out.push(set_fifo(name, p));
        }
        if self.prefault_stack_kib > 0 && (priority.is_some() || cpus.is_some()) {
            prefault_stack(self.prefault_stack_kib);
            out.push(applied(
                &format!("{name}.prefault_stack_kib"),
                format!("{} KiB of stack touched", self.prefault_stack_kib),
            ));
        }
        self.finish(out)
    }

    /// The [`RtThread::Preprocess`] settings, applied on `pipeline`'s pre-processing worker
    /// (call from the perception thread, after its own settings). A batched pipeline has
    /// no worker: then `preprocess_cpus`, if set, is refused with that reason.
    pub fn apply_preprocess_worker(&self, pipeline: &mut hpsg_models::Pipeline) -> anyhow::Result<Vec<RtOutcome>> {
        let rt = self.clone();
        match pipeline.run_on_worker(move || rt.apply_thread(RtThread::Preprocess))? {
            Some(outcomes) => Ok(outcomes?),
            None if self.preprocess_cpus.is_some() => Ok(self.finish(vec![refused(
                "preprocess_cpus",
                "policy.rotation_runs is batched: there is no pre-processing worker to pin".to_owned(),
            )])?),
            None => Ok(Vec::new()),
        }
    }

    /// Logs every outcome; with `required`, the first refusal is the error.
    fn finish(&self, out: Vec<RtOutcome>) -> Result<Vec<RtOutcome>, RtRefused> {
        for o in &out {
            match o {
                RtOutcome::Applied { setting, detail } => tracing::info!(%setting, "realtime: {detail}"),
                RtOutcome::Refused { setting, reason } => {
                    tracing::warn!(%setting, "realtime setting refused: {reason}")
                }
            }
        }
        if self.required
            && let Some(RtOutcome::Refused { setting, reason }) =
                out.iter().find(|o| matches!(o, RtOutcome::Refused { .. }))
        {
            return Err(RtRefused { setting: setting.clone(), reason: reason.clone() });
        }
        Ok(out)
    }
}

fn applied(setting: &str, detail: String) -> RtOutcome {
    RtOutcome::Applied { setting: setting.to_owned(), detail }
}

fn refused(setting: &str, reason: String) -> RtOutcome {
    RtOutcome::Refused { setting: setting.to_owned(), reason }
}

fn errno_reason(call: &str) -> String {
    let e = std::io::Error::last_os_error();
    let hint = match e.raw_os_error() {
        Some(libc::EPERM) => {
            " (no permission: run with CAP_SYS_NICE / CAP_IPC_LOCK, or raise RLIMIT_RTPRIO / RLIMIT_MEMLOCK in limits.conf)"
        }
        Some(libc::EINVAL) => " (invalid value for this system)",
        Some(libc::ENOMEM) => " (RLIMIT_MEMLOCK too small for the process)",
        _ => "",
    };
    format!("{call}: {e}{hint}")
}

fn set_affinity(thread: &str, cpus: &[usize]) -> RtOutcome {
    let setting = format!("{thread}_cpus");
    let online = std::thread::available_parallelism().map_or(1, |n| n.get());
    // SAFETY: sysconf has no memory effects.
    let configured = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) };
    let limit = if configured > 0 { configured as usize } else { online };
    if let Some(&bad) = cpus.iter().find(|&&c| c >= limit) {
        return refused(&setting, format!("no CPU {bad} on this machine (CPUs 0..{})", limit - 1));
    }
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET writes inside it for indices
    // below CPU_SETSIZE (checked by `check`), and sched_setaffinity reads it.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus {
            libc::CPU_SET(c, &mut set);
        }
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        applied(&setting, format!("{thread} thread pinned to CPU(s) {cpus:?}"))
    } else {
        refused(&setting, errno_reason("sched_setaffinity"))
    }
}

fn set_fifo(thread: &str, priority: u8) -> RtOutcome {
    let setting = format!("{thread}_priority");
    let param = libc::sched_param { sched_priority: i32::from(priority) };
    // SAFETY: pthread_self is the calling thread; param lives across the call.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        applied(&setting, format!("{thread} thread runs SCHED_FIFO at priority {priority}"))
    } else {
        // pthread_* return the error instead of setting errno.
        let e = std::io::Error::from_raw_os_error(rc);
        let hint = if rc == libc::EPERM { " (no permission: CAP_SYS_NICE or RLIMIT_RTPRIO needed)" } else { "" };
        refused(&setting, format!("pthread_setschedparam(SCHED_FIFO, {priority}): {e}{hint}"))
    }
}

/// Touches `kib` KiB of the calling thread's stack so that its pages exist (and, under
/// mlockall, stay) before the first real-time cycle.
#[inline(never)]
fn prefault_stack(kib: usize) {
    const CHUNK: usize = 16 * 1024;
    fn touch(left: usize) {
        let mut page = [0u8; CHUNK];
        std::hint::black_box(&mut page);
        if left > CHUNK {
            touch(left - CHUNK);
        }
        std::hint::black_box(&page);
    }
    touch(kib * 1024);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<RealtimeConfig, String> {
        let c: RealtimeConfig = toml::from_str(text).map_err(|e| e.to_string())?;
        c.check().map(|()| c)
    }

    #[test]
    fn the_section_is_checked_before_anything_is_applied() {
        assert!(parse("").unwrap().is_empty());
        assert!(parse("perception_priority = 0").unwrap_err().contains("1..=99"));
        assert!(parse("motion_priority = 100").unwrap_err().contains("1..=99"));
        assert!(parse("perception_cpus = []").unwrap_err().contains("empty"));
        assert!(parse("motion_cpus = [5000]").unwrap_err().contains("CPU_SETSIZE"));
        assert!(parse("prefault_stack_kib = 4096").unwrap_err().contains("exceeds"));
        assert!(parse("priority = 3").unwrap_err().contains("unknown field"));
        let ok = parse("perception_priority = 80\nperception_cpus = [0]\nlock_memory = true").unwrap();
        assert!(!ok.is_empty());
    }

    #[test]
    fn a_missing_cpu_is_refused_with_its_reason_and_required_makes_it_an_error() {
        let cfg = RealtimeConfig { perception_cpus: Some(vec![1000]), ..Default::default() };
        let out = std::thread::spawn(move || cfg.apply_thread(RtThread::Perception)).join().unwrap().unwrap();
        match &out[..] {
            [RtOutcome::Refused { setting, reason }] => {
                assert_eq!(setting, "perception_cpus");
                assert!(reason.contains("no CPU 1000"), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        let cfg = RealtimeConfig { motion_cpus: Some(vec![1000]), required: true, ..Default::default() };
        let err = std::thread::spawn(move || cfg.apply_thread(RtThread::Motion)).join().unwrap().unwrap_err();
        assert!(err.to_string().contains("motion_cpus refused: no CPU 1000"), "{err}");
    }

    #[test]
    fn affinity_applies_on_cpu_zero_and_the_thread_then_runs_there() {
        let cfg = RealtimeConfig { perception_cpus: Some(vec![0]), prefault_stack_kib: 64, ..Default::default() };
        let (out, cpu) = std::thread::spawn(move || {
            let out = cfg.apply_thread(RtThread::Perception);
            // SAFETY: sched_getcpu has no memory effects.
            (out, unsafe { libc::sched_getcpu() })
        })
        .join()
        .unwrap();
        let out = out.unwrap();
        assert!(matches!(&out[0], RtOutcome::Applied { setting, .. } if setting == "perception_cpus"), "{out:?}");
        assert!(matches!(&out[1], RtOutcome::Applied { setting, .. } if setting == "perception.prefault_stack_kib"));
        assert_eq!(cpu, 0);
    }

    fn shipped_pipeline(rotation_runs: hpsg_models::runtime::RotationRuns) -> hpsg_models::Pipeline {
        let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/shipped/reference-fcn.onnx");
        let runtime = hpsg_models::runtime::RuntimeConfig { rotation_runs, ..Default::default() };
        hpsg_models::Pipeline::load(&model, hpsg_models::contract::ModelKind::Policy, &runtime).unwrap()
    }

    #[test]
    fn the_preprocess_worker_is_pinned_on_its_own_thread_or_the_setting_is_refused() {
        use hpsg_models::runtime::RotationRuns;
        let cfg = RealtimeConfig { preprocess_cpus: Some(vec![0]), ..Default::default() };
        let mut pipelined = shipped_pipeline(RotationRuns::Pipelined);
        let out = cfg.apply_preprocess_worker(&mut pipelined).unwrap();
        assert!(matches!(&out[..], [RtOutcome::Applied { setting, .. }] if setting == "preprocess_cpus"), "{out:?}");
        // SAFETY: sched_getcpu has no memory effects.
        let cpu = pipelined.run_on_worker(|| unsafe { libc::sched_getcpu() }).unwrap();
        assert_eq!(cpu, Some(0), "the worker runs on the CPU it was pinned to");

        let mut batched = shipped_pipeline(RotationRuns::Batched);
        let out = cfg.apply_preprocess_worker(&mut batched).unwrap();
        match &out[..] {
            [RtOutcome::Refused { setting, reason }] => {
                assert_eq!(setting, "preprocess_cpus");
                assert!(reason.contains("batched"), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        let required = RealtimeConfig { required: true, ..cfg };
        assert!(required.apply_preprocess_worker(&mut batched).is_err());
        assert!(RealtimeConfig::default().apply_preprocess_worker(&mut batched).unwrap().is_empty());
    }

    #[test]
    fn fifo_is_applied_or_refused_with_a_reason_never_silently() {
        let cfg = RealtimeConfig { motion_priority: Some(10), ..Default::default() };
        let out = std::thread::spawn(move || cfg.apply_thread(RtThread::Motion)).join().unwrap().unwrap();
        match &out[..] {
            [RtOutcome::Applied { detail, .. }] => assert!(detail.contains("SCHED_FIFO at priority 10")),
            [RtOutcome::Refused { reason, .. }] => assert!(reason.contains("pthread_setschedparam"), "{reason}"),
            other => panic!("{other:?}"),
        }
    }
}
