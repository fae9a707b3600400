//! The frame transport: [`RgbdFrame`]s from a camera process to the controller through
//! iceoryx2 shared memory, zero-copy.
//!
//! # Services
//!
//! A camera with service name `S` (default [`DEFAULT_CAMERA_SERVICE`]) uses two iceoryx2
//! services, which any peer (a Python camera driver, a recorder) must open with the same
//! settings:
//!
//! * `S` — publish/subscribe, payload type name [`crate::frame::FRAME_TYPE_NAME`]
//!   (`RgbdFrame`, ~4.6 MB), settings [`ServiceSettings::default`]: subscriber buffer 2,
//!   history 0, at most 2 publishers and 3 subscribers, 2 borrowed samples per subscriber,
//!   **safe overflow on** — a full subscriber queue loses its oldest frame, the publisher
//!   never blocks on a slow reader.
//! * `S/ready` — event service; the publisher notifies [`FRAME_READY_EVENT`] after each
//!   send, and iceoryx2 sends [`PUBLISHER_DEAD_EVENT`] when it cleans up a dead node.
//!
//! # Waiting
//!
//! [`FrameSubscriber::wait_for_frame`] blocks on the event service through an iceoryx2
//! WaitSet (epoll) with a timeout: no spinning. It always returns the **newest** frame in
//! the queue (older ones are released and counted in [`FrameSubscriber::skipped`]), which
//! is what a control loop wants. On a timeout it cleans up dead nodes so
//! [`FrameSubscriber::publisher_count`] tells "camera gone" from "camera stalled".
//!
//! Ports of `ipc::Service` are not `Send`: create a subscriber in the thread that uses it.
//!
//! # Shared-memory budget
//!
//! Each publisher pre-allocates `max_subscribers * (buffer + borrowed) + loans` samples:
//! 3 * (2 + 2) + 1 = 13 frames = 60 MB in `/dev/shm` with the defaults.

use crate::frame::RgbdFrame;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use iceoryx2::waitset::WaitSetRunResult;
use std::ops::Deref;
use std::sync::Once;
use std::time::Duration;

/// Service name of camera 0 of the cell.
pub const DEFAULT_CAMERA_SERVICE: &str = "hpsg/camera/0/rgbd";
/// Event id the publisher sends after each frame.
pub const FRAME_READY_EVENT: usize = 1;
/// Event id iceoryx2 sends when a dead publisher's resources are cleaned up.
pub const PUBLISHER_DEAD_EVENT: usize = 254;

/// Transport failures. Each carries the service name so a log line says which camera.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("invalid iceoryx2 service name '{service}': {detail}")]
    BadServiceName { service: String, detail: String },
    #[error("iceoryx2 {what} for service '{service}' failed: {detail}")]
    Setup { service: String, what: &'static str, detail: String },
    #[error("iceoryx2 {what} on service '{service}' failed: {detail}")]
    Io { service: String, what: &'static str, detail: String },
}

/// Service settings shared by every publisher and subscriber of one camera. The opener's
/// explicitly set values are checked against the existing service, so all peers (also the
/// Python ones) must use the same numbers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceSettings {
    pub subscriber_max_buffer_size: usize,
    pub subscriber_max_borrowed_samples: usize,
    pub max_publishers: usize,
    pub max_subscribers: usize,
}

impl Default for ServiceSettings {
    fn default() -> Self {
        Self {
            subscriber_max_buffer_size: 2,
            subscriber_max_borrowed_samples: 2,
            max_publishers: 2,
            max_subscribers: 3,
        }
    }
}

/// Options of [`FramePublisher::create`].
#[derive(Debug, Clone, Default)]
pub struct PublisherOptions {
    pub service: ServiceSettings,
}

/// Options of [`FrameSubscriber::open`].
#[derive(Debug, Clone, Default)]
pub struct SubscriberOptions {
    pub service: ServiceSettings,
}

type Svc = ipc::Service;

fn init_logging() {
    static ONCE: Once = Once::new();
    // iceoryx2 logs its own errors to stderr; we report every failure once ourselves, so
    // keep only its warnings unless IOX2_LOG_LEVEL asks for more.
    ONCE.call_once(|| set_log_level_from_env_or(LogLevel::Warn));
}

/// Environment variable naming an iceoryx2 TOML config file (root path, prefix), for
/// cells that isolate several cameras or run in a container with a small `/dev/shm`.
pub const IOX2_CONFIG_ENV: &str = "HPSG_IOX2_CONFIG";

/// The iceoryx2 config: the file named by [`IOX2_CONFIG_ENV`], or iceoryx2's defaults
/// (root `/tmp/iceoryx2/`, prefix `iox2_`, which the Python binding also uses). Passing it
/// explicitly keeps iceoryx2 from searching the working directory for config files.
pub fn iceoryx2_config() -> Result<Config, String> {
    match std::env::var_os(IOX2_CONFIG_ENV) {
        None => Ok(Config::default()),
        Some(path) => {
            let text = path.to_string_lossy();
            let file = FilePath::new(text.as_bytes()).map_err(|e| format!("{IOX2_CONFIG_ENV}={text}: {e:?}"))?;
            Config::from_file(&file).map_err(|e| format!("{IOX2_CONFIG_ENV}={text}: {e:?}"))
        }
    }
}

/// What [`clean_dead_nodes`] found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DeadNodeCleanup {
    /// Process ids of the dead nodes whose resources were removed.
    pub removed_pids: Vec<i64>,
    /// Dead nodes that could not be removed, with iceoryx2's reason (another process may
    /// be removing them at the same moment).
    pub failed: Vec<String>,
}

/// Removes the shared-memory resources of every iceoryx2 node whose process died without
/// removing them itself (killed with SIGKILL, crashed), through iceoryx2's own dead-node
/// API (`Node::list`, `DeadNodeView::try_remove_stale_resources`). Every publisher and
/// subscriber runs it when it starts, so the next start after a `kill -9` needs no manual
/// clean-up; it logs what it removed.
pub fn clean_dead_nodes(config: &Config) -> Result<DeadNodeCleanup, TransportError> {
    let mut found = DeadNodeCleanup::default();
    for_each_dead_node(config, "dead-node cleanup", |pid, view| match view.try_remove_stale_resources() {
        Ok(()) => found.removed_pids.push(pid),
        Err(e) => found.failed.push(format!("node of process {pid}: {e:?}")),
    })?;
    Ok(found)
}

/// Process ids of the iceoryx2 nodes on this host whose process is gone but whose
/// resources are still there (what [`clean_dead_nodes`] would remove), without removing them.
pub fn dead_node_pids(config: &Config) -> Result<Vec<i64>, TransportError> {
    let mut pids = Vec::new();
    for_each_dead_node(config, "node list", |pid, _| pids.push(pid))?;
    Ok(pids)
}

/// Calls `f` with the process id (-1 when unreadable) and view of every dead node.
fn for_each_dead_node(
    config: &Config,
    what: &'static str,
    mut f: impl FnMut(i64, iceoryx2::node::DeadNodeView<Svc>),
) -> Result<(), TransportError> {
    use iceoryx2::node::NodeView as _;
    Node::<Svc>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            let pid = view.id().pid::<Svc>().map(|p| i64::from(p.value())).unwrap_or(-1);
            f(pid, view);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::Setup { service: "*".into(), what, detail: e.to_string() })
}

struct Endpoints {
    // Kept alive for as long as the ports: the node owns their liveness token.
    _node: Node<Svc>,
    frames: PubSubFactory<Svc, RgbdFrame, ()>,
    events: iceoryx2::service::port_factory::event::PortFactory<Svc>,
}

fn open_endpoints(service: &str, settings: &ServiceSettings) -> Result<Endpoints, TransportError> {
    init_logging();
    let setup = |what: &'static str| {
        move |e: &dyn std::fmt::Display| TransportError::Setup { service: service.into(), what, detail: e.to_string() }
    };
    let frames_name = ServiceName::new(service)
        .map_err(|e| TransportError::BadServiceName { service: service.into(), detail: e.to_string() })?;
    let events_name = ServiceName::new(&format!("{service}/ready"))
        .map_err(|e| TransportError::BadServiceName { service: service.into(), detail: e.to_string() })?;
    // Signal handling off: iceoryx2 would otherwise swallow SIGINT/SIGTERM in its waits and
    // the process could not be stopped the usual way.
    let config = iceoryx2_config().map_err(|e| setup("config")(&e))?;
    let dead = clean_dead_nodes(&config)?;
    if !dead.removed_pids.is_empty() {
        tracing::warn!(
            processes = ?dead.removed_pids,
            "removed the shared memory of {} dead iceoryx2 node(s): a process on this host was killed before it could clean up",
            dead.removed_pids.len()
        );
    }
    if !dead.failed.is_empty() {
        tracing::warn!(nodes = ?dead.failed, "dead iceoryx2 nodes not removed (another process may be removing them)");
    }
    let node = NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(|e| setup("node creation")(&e))?;
    let frames = open_or_create_retrying(|| {
        node.service_builder(&frames_name)
            .publish_subscribe::<RgbdFrame>()
            .subscriber_max_buffer_size(settings.subscriber_max_buffer_size)
            .subscriber_max_borrowed_samples(settings.subscriber_max_borrowed_samples)
            .history_size(0)
            .max_publishers(settings.max_publishers)
            .max_subscribers(settings.max_subscribers)
            .enable_safe_overflow(true)
            .open_or_create()
    })
    .map_err(|e| setup("frame service open")(&e))?;
    let events = open_or_create_retrying(|| {
        node.service_builder(&events_name)
            .event()
            .notifier_dead_event(EventId::new(PUBLISHER_DEAD_EVENT))
            .open_or_create()
    })
    .map_err(|e| setup("event service open")(&e))?;
    Ok(Endpoints { _node: node, frames, events })
}

/// `open_or_create` can fail transiently while another process is creating or removing
/// the same service (`SystemInFlux`, `IsMarkedForDestruction`, a half-written static
/// config); a few short retries make start-up order between processes irrelevant.
fn open_or_create_retrying<T, E: std::fmt::Debug>(mut f: impl FnMut() -> Result<T, E>) -> Result<T, E> {
    let mut attempt = 0;
    loop {
        match f() {
            Ok(v) => return Ok(v),
            Err(e) if attempt < 20 && is_transient(&format!("{e:?}")) => {
                attempt += 1;
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(e) => return Err(e),
        }
    }
}

fn is_transient(debug: &str) -> bool {
    ["InFlux", "MarkedForDestruction", "BeingCreated", "InCorruptedState", "HangsInCreation"]
        .iter()
        .any(|k| debug.contains(k))
}

/// The camera side: publishes frames written in place into shared memory.
pub struct FramePublisher {
    service: String,
    endpoints: Endpoints,
    publisher: Publisher<Svc, RgbdFrame, ()>,
    notifier: Notifier<Svc>,
    next_sequence: u64,
}

impl FramePublisher {
    /// Open (or create) the camera's services and a publisher on them.
    pub fn create(service: &str, options: &PublisherOptions) -> Result<Self, TransportError> {
        let endpoints = open_endpoints(service, &options.service)?;
        let setup = |what, e: &dyn std::fmt::Display| TransportError::Setup {
            service: service.into(),
            what,
            detail: e.to_string(),
        };
        let publisher = endpoints
            .frames
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(|e| setup("publisher creation", &e))?;
        let notifier = endpoints
            .events
            .notifier_builder()
            .default_event_id(EventId::new(FRAME_READY_EVENT))
            .create()
            .map_err(|e| setup("notifier creation", &e))?;
        Ok(Self { service: service.into(), endpoints, publisher, notifier, next_sequence: 1 })
    }

    /// Loan a frame slot in shared memory, let `fill` write it, stamp the next sequence
    /// number, send it and notify subscribers. Returns the sequence number sent.
    ///
    /// `fill` gets the slot **zeroed only on first use**: slots are reused, so it must set
    /// the header (size, time, scale) and every used pixel. The sequence number is set
    /// after `fill` returns; whatever `fill` wrote there is overwritten.
    pub fn publish_with(&mut self, fill: impl FnOnce(&mut RgbdFrame)) -> Result<u64, TransportError> {
        let sequence = self.next_sequence;
        self.publish_with_sequence(sequence, fill)?;
        Ok(sequence)
    }

    /// Like [`publish_with`](Self::publish_with) but with the sequence number given: for
    /// replaying recorded sequences and for fault injection (repeated or zero sequences).
    /// The next automatic sequence continues after `sequence`.
    pub fn publish_with_sequence(
        &mut self,
        sequence: u64,
        fill: impl FnOnce(&mut RgbdFrame),
    ) -> Result<(), TransportError> {
        let io = |what, e: &dyn std::fmt::Display| TransportError::Io {
            service: self.service.clone(),
            what,
            detail: e.to_string(),
        };
        let mut sample = self.publisher.loan_uninit().map_err(|e| io("loan", &e))?;
        // SAFETY: iceoryx2 hands out chunks of its shared-memory data segment, which is
        // zero-filled when created and only ever holds RgbdFrames written by us; every bit
        // pattern is a valid RgbdFrame (plain integers and floats), so treating the slot as
        // initialised is sound. We never build the 4.6 MB value on the stack.
        let frame: &mut RgbdFrame = unsafe { &mut *sample.payload_mut().as_mut_ptr() };
        fill(frame);
        frame.header.sequence = sequence;
        // SAFETY: see above, the payload is a valid RgbdFrame.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| io("send", &e))?;
        self.next_sequence = sequence.wrapping_add(1);
        self.notifier.notify().map_err(|e| io("notify", &e))?;
        Ok(())
    }

    /// Subscribers currently connected.
    pub fn subscriber_count(&self) -> usize {
        self.endpoints.frames.dynamic_config().number_of_subscribers()
    }

    /// The service name.
    pub fn service(&self) -> &str {
        &self.service
    }
}

/// A received frame, borrowed from shared memory until dropped.
pub struct ReceivedFrame {
    sample: Sample<Svc, RgbdFrame, ()>,
    /// True when this frame comes from another publisher than the previous one (the camera
    /// process restarted): sequence numbers start again, so reset the validator.
    pub new_publisher: bool,
}

impl Deref for ReceivedFrame {
    type Target = RgbdFrame;
    fn deref(&self) -> &RgbdFrame {
        self.sample.payload()
    }
}

impl ReceivedFrame {
    /// iceoryx2's unique id of the publisher that sent it.
    pub fn publisher_id(&self) -> u128 {
        self.sample.header().publisher_id().value()
    }
}

/// Result of [`FrameSubscriber::wait_for_frame`].
pub enum WaitOutcome {
    /// The newest frame in the queue.
    Frame(ReceivedFrame),
    /// Nothing arrived within the timeout.
    Timeout,
    /// The wait was interrupted (signal); the caller decides whether to stop.
    Interrupted,
}

/// The controller side: blocks until a frame arrives or the timeout passes.
pub struct FrameSubscriber {
    service: String,
    endpoints: Endpoints,
    subscriber: Subscriber<Svc, RgbdFrame, ()>,
    listener: Listener<Svc>,
    waitset: WaitSet<Svc>,
    last_publisher: Option<u128>,
    skipped: u64,
    publisher_deaths_seen: u64,
}

impl FrameSubscriber {
    /// Open (or create) the camera's services and subscribe. A subscriber may start before
    /// the camera; it then waits until the first frame.
    pub fn open(service: &str, options: &SubscriberOptions) -> Result<Self, TransportError> {
        let endpoints = open_endpoints(service, &options.service)?;
        let setup = |what, e: &dyn std::fmt::Display| TransportError::Setup {
            service: service.into(),
            what,
            detail: e.to_string(),
        };
        let subscriber =
            endpoints.frames.subscriber_builder().create().map_err(|e| setup("subscriber creation", &e))?;
        let listener = endpoints.events.listener_builder().create().map_err(|e| setup("listener creation", &e))?;
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| setup("waitset creation", &e))?;
        Ok(Self {
            service: service.into(),
            endpoints,
            subscriber,
            listener,
            waitset,
            last_publisher: None,
            skipped: 0,
            publisher_deaths_seen: 0,
        })
    }

    fn io(&self, what: &'static str, e: &dyn std::fmt::Display) -> TransportError {
        TransportError::Io { service: self.service.clone(), what, detail: e.to_string() }
    }

    /// Take the newest queued frame, releasing and counting older ones.
    fn take_newest(&mut self) -> Result<Option<Sample<Svc, RgbdFrame, ()>>, TransportError> {
        let mut newest = None;
        while let Some(sample) = self.subscriber.receive().map_err(|e| self.io("receive", &e))? {
            if newest.replace(sample).is_some() {
                self.skipped += 1;
            }
        }
        Ok(newest)
    }

    /// Block until a frame arrives (returns the newest queued one) or `timeout` passes.
    pub fn wait_for_frame(&mut self, timeout: Duration) -> Result<WaitOutcome, TransportError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(sample) = self.take_newest()? {
                let id = sample.header().publisher_id().value();
                let new_publisher = self.last_publisher.is_some_and(|last| last != id);
                self.last_publisher = Some(id);
                return Ok(WaitOutcome::Frame(ReceivedFrame { sample, new_publisher }));
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                // Reclaim resources of dead peers so publisher_count() is truthful.
                let cleaned = self.endpoints.frames.try_cleanup_dead_nodes();
                if cleaned.cleanups > 0 {
                    tracing::warn!(
                        service = %self.service,
                        "removed {} dead iceoryx2 node(s) of this service: its publisher was killed before it could clean up",
                        cleaned.cleanups
                    );
                }
                return Ok(WaitOutcome::Timeout);
            }
            let guard = self.waitset.attach_notification(&self.listener).map_err(|e| self.io("waitset attach", &e))?;
            let listener = &self.listener;
            let mut deaths = 0;
            let mut drain_error = None;
            let result = self
                .waitset
                .wait_and_process_once_with_timeout(
                    |id| {
                        if id.has_event_from(&guard) {
                            // Drain, or the WaitSet would wake again at once.
                            if let Err(e) = listener.try_wait(|event| {
                                if event.id.as_value() == PUBLISHER_DEAD_EVENT {
                                    deaths += 1;
                                }
                            }) {
                                drain_error = Some(e);
                            }
                        }
                        CallbackProgression::Continue
                    },
                    left,
                )
                .map_err(|e| self.io("wait", &e));
            drop(guard);
            self.publisher_deaths_seen += deaths;
            if let Some(e) = drain_error {
                return Err(self.io("listener drain", &e));
            }
            match result? {
                WaitSetRunResult::Interrupt | WaitSetRunResult::TerminationRequest => {
                    return Ok(WaitOutcome::Interrupted);
                }
                WaitSetRunResult::StopRequest | WaitSetRunResult::AllEventsHandled => {}
            }
        }
    }

    /// Older frames released unseen because a newer one was already queued.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// Publisher-died notifications received.
    pub fn publisher_deaths_seen(&self) -> u64 {
        self.publisher_deaths_seen
    }

    /// Publishers currently connected (after dead-node cleanup on the last timeout).
    pub fn publisher_count(&self) -> usize {
        self.endpoints.frames.dynamic_config().number_of_publishers()
    }

    /// Remove resources of peers that died, then count publishers.
    pub fn cleanup_and_count_publishers(&self) -> usize {
        self.endpoints.frames.try_cleanup_dead_nodes();
        self.publisher_count()
    }

    /// The service name.
    pub fn service(&self) -> &str {
        &self.service
    }
}
