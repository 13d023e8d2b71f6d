//! iceoryx2 nodes and services, set up so that nothing is dropped silently.
//!
//! Per topic there is one publish-subscribe service (`Topic::service_name(run_id)`) and one
//! event service (the same name + `/event`). A publisher writes into a loaned sample in place,
//! sends it, then notifies the event service; a receiver waits on a WaitSet with a timeout
//! (never `blocking_wait`, which does not return if the peer dies) and drains its subscribers.
//!
//! Settings per topic (see [`qos`]): safe overflow OFF, publishers
//! `BackpressureStrategy::RetryUntilDelivered` (a full subscriber buffer makes the publisher wait,
//! it never drops), subscriber buffers of up to a run's worth of small messages (2048) and 8
//! for the large ones, a history of 2 samples so that a restarted subscriber also gets what was
//! published while it was coming up, and enough publishers, subscribers and nodes for the
//! supervisor's recorder, restarted processes and test injectors.

use anyhow::{Context, anyhow};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use prefhrl_protocol::*;
use prefhrl_protocol::ProcessId;
use std::any::Any;
use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

pub type Svc = ipc::Service;

/// The iceoryx2 configuration every process uses (the built-in defaults; no file is read, so
/// all processes agree whatever their working directory).
pub fn iox_config() -> iceoryx2::config::Config {
    let mut cfg = iceoryx2::config::Config::default();
    if let Some(prefix) = std::env::var_os(IOX_PREFIX_ENV).and_then(|p| p.into_string().ok())
        && let Ok(name) = FileName::new(prefix.as_bytes())
    {
        cfg.global.prefix = name;
    }
    cfg
}

/// Environment variable that sets the prefix of every iceoryx2 file this process and its
/// children create (default `iox2_`): tests that damage shared-memory files use their own.
pub const IOX_PREFIX_ENV: &str = "PREFHRL_IOX_PREFIX";

pub use crate::deadline::{HALF_CREATED_MIN_AGE, remove_half_created_files};
use crate::deadline::{Hot, guard, guard_hot};

/// Quality of service of one topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    pub subscriber_buffer: usize,
    pub history: usize,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
}

/// The settings of `topic`'s service. Every process uses this one function, so the services
/// are always opened with the settings they were created with.
pub fn qos(topic: Topic) -> Qos {
    // ~256 KB of queue per connection, between 8 and a run's worth (MAX_OUTCOMES) of messages.
    let buffer = (256 * 1024 / topic.payload_size()).clamp(8, MAX_OUTCOMES);
    match topic {
        Topic::Heartbeat => Qos { subscriber_buffer: buffer, history: 0, max_publishers: 32, max_subscribers: 8, max_nodes: 64 },
        _ => Qos { subscriber_buffer: buffer, history: 2, max_publishers: 8, max_subscribers: 8, max_nodes: 64 },
    }
}

/// Which topics each process publishes (Algorithm 1's wiring; see the protocol crate). A
/// process's publishers are created at start, before its first heartbeat; a publish on any
/// other topic creates the publisher on first use.
pub fn publishes(p: ProcessId) -> &'static [Topic] {
    match p {
        ProcessId::Supervisor => &[Topic::RunControl],
        ProcessId::Physics => &[Topic::Scene, Topic::Outcome, Topic::GroundTruth],
        ProcessId::Perception => &[Topic::Candidates],
        ProcessId::Gating => &[Topic::Action, Topic::Dataset],
        ProcessId::Orm => &[Topic::Query, Topic::RewardTable],
        ProcessId::Learner => &[Topic::PolicySet],
        ProcessId::Oracle => &[Topic::Preference],
    }
}

pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The node name of `process` in run `run_id` (lets cleanup and tests find a run's nodes).
pub fn node_name(run_id: u64, process: &str) -> String {
    format!("prefhrl-{run_id:016x}-{process}")
}

/// One iceoryx2 node of a run.
pub struct Ipc {
    /// Dropped under the watchdog (a node's destruction cleans up dead nodes too).
    pub node: std::mem::ManuallyDrop<Node<Svc>>,
    pub run_id: u64,
}

impl Drop for Ipc {
    fn drop(&mut self) {
        let name = self.node.name().to_string();
        // SAFETY: the node is dropped once, here, and never used after.
        guard(format!("removing node {name}"), || unsafe { std::mem::ManuallyDrop::drop(&mut self.node) });
    }
}

fn event_name(topic: Topic, run_id: u64) -> String {
    format!("{}/event", topic.service_name(run_id))
}

impl Ipc {
    pub fn open(run_id: u64, process: &str) -> anyhow::Result<Ipc> {
        let name = NodeName::new(&node_name(run_id, process)).map_err(|e| anyhow!("node name: {e:?}"))?;
        // Creating a node cleans up dead nodes: it can spin on a half-created file.
        let node = guard(format!("creating node {name}"), || {
            NodeBuilder::new().name(&name).config(&iox_config()).signal_handling_mode(SignalHandlingMode::Disabled).create::<Svc>()
        })
        .map_err(|e| anyhow!("creating iceoryx2 node {name}: {e:?}"))?;
        Ok(Ipc { node: std::mem::ManuallyDrop::new(node), run_id })
    }

    fn pubsub<T: Message>(&self) -> anyhow::Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, T, ()>> {
        let q = qos(T::TOPIC);
        let name = T::TOPIC.service_name(self.run_id);
        let sname = ServiceName::new(&name).map_err(|e| anyhow!("service name {name}: {e:?}"))?;
        self.node
            .service_builder(&sname)
            .publish_subscribe::<T>()
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(q.subscriber_buffer)
            .subscriber_max_borrowed_samples(2)
            .history_size(q.history)
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .max_nodes(q.max_nodes)
            .open_or_create()
            .map_err(|e| anyhow!("opening service {name}: {e:?}"))
    }

    fn event(&self, topic: Topic) -> anyhow::Result<iceoryx2::service::port_factory::event::PortFactory<Svc>> {
        let name = event_name(topic, self.run_id);
        let sname = ServiceName::new(&name).map_err(|e| anyhow!("service name {name}: {e:?}"))?;
        self.node
            .service_builder(&sname)
            .event()
            .max_listeners(16)
            .max_notifiers(64)
            .max_nodes(64)
            .open_or_create()
            .map_err(|e| anyhow!("opening event service {name}: {e:?}"))
    }

    /// A publisher of `T` that never drops (RetryUntilDelivered) plus its wake-up notifier.
    pub fn publisher<T: Message>(&self) -> anyhow::Result<Pub<T>> {
        guard(format!("opening service {} (publisher)", T::TOPIC.service_name(self.run_id)), || self.publisher_unguarded::<T>())
    }

    fn publisher_unguarded<T: Message>(&self) -> anyhow::Result<Pub<T>> {
        let service = self.pubsub::<T>()?;
        let publisher = service
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| anyhow!("publisher of {}: {e:?}", T::TOPIC.name()))?;
        let notifier = self
            .event(T::TOPIC)?
            .notifier_builder()
            .default_event_id(EventId::new(T::TOPIC as usize))
            .create()
            .map_err(|e| anyhow!("notifier of {}: {e:?}", T::TOPIC.name()))?;
        Ok(Pub { publisher, notifier, run_id: self.run_id, sent: 0 })
    }

    /// A subscriber of `T` (buffer = the service's maximum, history requested) and its listener.
    pub fn subscriber<T: Message>(&self) -> anyhow::Result<Sub<T>> {
        guard(format!("opening service {} (subscriber)", T::TOPIC.service_name(self.run_id)), || self.subscriber_unguarded::<T>())
    }

    fn subscriber_unguarded<T: Message>(&self) -> anyhow::Result<Sub<T>> {
        let q = qos(T::TOPIC);
        let service = self.pubsub::<T>()?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(q.subscriber_buffer)
            .history_request(q.history)
            .create()
            .map_err(|e| anyhow!("subscriber of {}: {e:?}", T::TOPIC.name()))?;
        let listener = self
            .event(T::TOPIC)?
            .listener_builder()
            .create()
            .map_err(|e| anyhow!("listener of {}: {e:?}", T::TOPIC.name()))?;
        Ok(Sub { subscriber, listener })
    }

    /// A type-erased subscriber of `topic`.
    pub fn subscriber_dyn(&self, topic: Topic) -> anyhow::Result<Box<dyn AnySub>> {
        macro_rules! dispatch {
            ($($t:ident),*) => {
                match topic { $(Topic::$t => Box::new(self.subscriber::<$t>()?),)* }
            };
        }
        Ok(prefhrl_protocol::for_each_topic!(dispatch))
    }

    /// A type-erased publisher of `topic` (stored in a [`Publishers`] map).
    pub fn publisher_dyn(&self, topic: Topic) -> anyhow::Result<Box<dyn AnyPub>> {
        macro_rules! dispatch {
            ($($t:ident),*) => {
                match topic { $(Topic::$t => Box::new(self.publisher::<$t>()?),)* }
            };
        }
        Ok(prefhrl_protocol::for_each_topic!(dispatch))
    }

    /// Removes the resources of dead nodes from every service (call after a child died, so that
    /// publishers stop counting its subscribers).
    pub fn cleanup_dead_nodes(&self) -> u64 {
        remove_half_created_files(HALF_CREATED_MIN_AGE);
        guard("cleaning up dead nodes", || self.node.try_cleanup_dead_nodes().cleanups)
    }
}

/// A publisher of one topic: loans in place, sends, wakes the receivers.
pub struct Pub<T: Message> {
    publisher: Publisher<Svc, T, ()>,
    notifier: Notifier<Svc>,
    run_id: u64,
    sent: u64,
}

pub use prefhrl_protocol::Stamp;

impl<T: Message> Pub<T> {
    /// Loans a sample, zeroes it in place, lets `fill` write the body, stamps the header
    /// (run id, episode, sequence, sender, topic, send time), sends and notifies. Returns the
    /// header as sent.
    pub fn publish(&mut self, stamp: Stamp, fill: impl FnOnce(&mut T)) -> anyhow::Result<Header> {
        // Connecting to new subscribers opens their connection files: under the watchdog
        // (the send below then finds nothing new to connect).
        let _ = guard_hot(Hot::Connect, || self.publisher.update_connections());
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| anyhow!("loan on {}: {e:?}", T::TOPIC.name()))?;
        let msg = T::zero_in_place(sample.payload_mut());
        fill(msg);
        let mut header = stamp.header(self.run_id, T::TOPIC, now_ns());
        *msg.header_mut() = header;
        if let Some(key) = crate::mac::key_for(stamp.sender as u32) {
            header.mac = crate::mac::mac(key, as_bytes(&*msg));
            msg.header_mut().mac = header.mac;
        }
        // SAFETY: zero_in_place initialised the whole payload.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| anyhow!("send on {}: {e:?}", T::TOPIC.name()))?;
        self.notifier.notify().map_err(|e| anyhow!("notify on {}: {e:?}", T::TOPIC.name()))?;
        self.sent += 1;
        crate::trace::message_sent(T::TOPIC, &header);
        Ok(header)
    }

    /// Sends a message exactly as given (header included): for tests that inject bad messages.
    pub fn publish_raw(&mut self, fill: impl FnOnce(&mut T)) -> anyhow::Result<()> {
        let mut sample = self.publisher.loan_uninit().map_err(|e| anyhow!("loan: {e:?}"))?;
        let msg = T::zero_in_place(sample.payload_mut());
        fill(msg);
        // SAFETY: initialised above.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| anyhow!("send: {e:?}"))?;
        self.notifier.notify().map_err(|e| anyhow!("notify: {e:?}"))?;
        Ok(())
    }

    pub fn sent(&self) -> u64 {
        self.sent
    }

    /// Connects new subscribers and delivers the history to them.
    pub fn update_connections(&self) {
        let _ = guard_hot(Hot::Connect, || self.publisher.update_connections());
    }
}

/// A type-erased publisher.
pub trait AnyPub: Any {
    fn topic(&self) -> Topic;
    fn update_connections(&self);
    fn as_any(&mut self) -> &mut dyn Any;
}

impl<T: Message> AnyPub for Pub<T> {
    fn topic(&self) -> Topic {
        T::TOPIC
    }
    fn update_connections(&self) {
        Pub::update_connections(self)
    }
    fn as_any(&mut self) -> &mut dyn Any {
        self
    }
}

/// A subscriber of one topic and its wake-up listener.
pub struct Sub<T: Message> {
    subscriber: Subscriber<Svc, T, ()>,
    listener: Listener<Svc>,
}

impl<T: Message> Sub<T> {
    /// Receives one sample and hands it to `f`.
    pub fn receive_with<R>(&self, f: impl FnOnce(&T) -> R) -> anyhow::Result<Option<R>> {
        match guard_hot(Hot::Receive, || self.subscriber.receive()).map_err(|e| anyhow!("receive on {}: {e:?}", T::TOPIC.name()))? {
            Some(s) => Ok(Some(f(s.payload()))),
            None => Ok(None),
        }
    }
    pub fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }
}

/// A type-erased subscriber.
pub trait AnySub {
    fn topic(&self) -> Topic;
    fn listener(&self) -> &Listener<Svc>;
    /// Hands every waiting sample to `f`; returns how many.
    fn drain(&self, f: &mut dyn FnMut(Input<'_>)) -> anyhow::Result<usize>;
    /// Connects to publishers that appeared since the last receive. A sender blocks on a
    /// full buffer (RetryUntilDelivered) only once the receiving side is connected; before
    /// that, what overflows the buffer is lost — so a receiver busy elsewhere (a replay)
    /// connects now and then.
    fn update_connections(&self);
    /// Consumes pending wake-up events.
    fn clear_events(&self) {
        let _ = self.listener().try_wait(|_| {});
    }
}

impl<T: Message> AnySub for Sub<T> {
    fn topic(&self) -> Topic {
        T::TOPIC
    }
    fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }
    fn update_connections(&self) {
        let _ = guard_hot(Hot::Connect, || self.subscriber.update_connections());
    }
    fn drain(&self, f: &mut dyn FnMut(Input<'_>)) -> anyhow::Result<usize> {
        let mut n = 0;
        while let Some(sample) = guard_hot(Hot::Receive, || self.subscriber.receive())
            .map_err(|e| anyhow!("receive on {}: {e:?}", T::TOPIC.name()))?
        {
            n += 1;
            match Input::from_bytes(T::TOPIC, as_bytes(sample.payload())) {
                Some(input) => f(input),
                None => tracing::error!(topic = T::TOPIC.name(), "sample cannot be decoded (size/alignment)"),
            }
        }
        Ok(n)
    }
}

/// A process's publishers by topic, created up front or on first use.
pub struct Publishers {
    map: HashMap<Topic, Box<dyn AnyPub>>,
}

impl Publishers {
    pub fn new(ipc: &Ipc, topics: &[Topic]) -> anyhow::Result<Publishers> {
        let mut map = HashMap::new();
        for &t in topics {
            map.insert(t, ipc.publisher_dyn(t)?);
        }
        Ok(Publishers { map })
    }

    pub fn get<T: Message>(&mut self, ipc: &Ipc) -> anyhow::Result<&mut Pub<T>> {
        if !self.map.contains_key(&T::TOPIC) {
            tracing::warn!(topic = T::TOPIC.name(), "publisher created on first use");
            self.map.insert(T::TOPIC, ipc.publisher_dyn(T::TOPIC)?);
        }
        let p = self.map.get_mut(&T::TOPIC).unwrap();
        p.as_any().downcast_mut::<Pub<T>>().ok_or_else(|| anyhow!("publisher type mismatch"))
    }

    pub fn update_connections(&self) {
        for p in self.map.values() {
            p.update_connections();
        }
    }
}

/// Handled/dropped counters (shared with the heartbeat thread).
#[derive(Debug, Default)]
pub struct Counters {
    pub handled: AtomicU64,
    pub dropped: AtomicU64,
    pub duplicates: AtomicU64,
    pub last_episode: AtomicU64,
    /// CLOCK_REALTIME ns at which the main thread began handling its current input or tick;
    /// 0 while it waits. The heartbeat thread reports how long that has lasted (`busy_ms`).
    pub busy_since_ns: AtomicU64,
    /// Of `dropped`: messages that claim the oracle as sender but fail the MAC (in attach mode:
    /// an oracle that did not present the run's token).
    pub refused_oracle: AtomicU64,
}

impl Counters {
    /// Marks the start (`true`) or end of a handling.
    pub fn set_busy(&self, busy: bool) {
        self.busy_since_ns.store(if busy { now_ns().max(1) } else { 0 }, Ordering::Relaxed);
    }

    /// How long the current handling has lasted, in ms (0 while waiting).
    pub fn busy_ms(&self) -> u32 {
        match self.busy_since_ns.load(Ordering::Relaxed) {
            0 => 0,
            since => (now_ns().saturating_sub(since) / 1_000_000).min(u32::MAX as u64) as u32,
        }
    }

    pub fn handled(&self) -> u64 {
        self.handled.load(Ordering::Relaxed)
    }
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// What the inbox hands to its owner.
pub enum Event<'a> {
    /// A validated, not yet seen message.
    Input(Input<'a>),
    /// The tick elapsed (or the wait timed out).
    Tick,
}

/// What the owner wants next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    Stop,
}

/// Key of a message for de-duplication.
pub type MsgKey = (u32, u32, u64);

pub fn msg_key(h: &Header) -> MsgKey {
    (h.sender, h.topic, h.sequence)
}

/// A process's receiving side: subscribers + listeners, validation, de-duplication.
pub struct Inbox {
    subs: Vec<Box<dyn AnySub>>,
    pub validator: Validator,
    pub seen: HashSet<MsgKey>,
    pub counters: Arc<Counters>,
    /// Topics not de-duplicated (heartbeats carry no unique sequence across restarts).
    no_dedupe: HashSet<Topic>,
    /// `serve` returns when SIGINT/SIGTERM arrived (default true; the supervisor turns it off
    /// while it shuts the run down).
    pub stop_on_signal: bool,
}

impl Inbox {
    pub fn new(ipc: &Ipc, topics: &[Topic], validator: Validator) -> anyhow::Result<Inbox> {
        let mut subs = Vec::new();
        let mut uniq = Vec::new();
        for &t in topics {
            if !uniq.contains(&t) {
                uniq.push(t);
                subs.push(ipc.subscriber_dyn(t).with_context(|| format!("subscribing to {}", t.name()))?);
            }
        }
        Ok(Inbox {
            subs,
            validator,
            seen: HashSet::new(),
            counters: Arc::new(Counters::default()),
            no_dedupe: [Topic::Heartbeat].into_iter().collect(),
            stop_on_signal: true,
        })
    }

    pub fn topics(&self) -> Vec<Topic> {
        self.subs.iter().map(|s| s.topic()).collect()
    }

    /// Connects every subscriber to the publishers that appeared since (see
    /// [`AnySub::update_connections`]): call it while busy with anything but `serve`.
    pub fn update_connections(&self) {
        for s in &self.subs {
            s.update_connections();
        }
    }

    /// Validates and de-duplicates; true if the input should be handled. Counts drops.
    pub fn admit(&mut self, input: &Input<'_>) -> bool {
        admit(&self.validator, &mut self.seen, &self.no_dedupe, &self.counters, input)
    }

    /// Waits for messages (WaitSet on the listeners, at most `tick` at a time) and calls `on`
    /// with every admitted message and with a `Tick` at least every `tick`. Returns when `on`
    /// says stop or SIGINT/SIGTERM arrived (returns `true` then).
    pub fn serve(&mut self, tick: Duration, mut on: impl FnMut(Event<'_>) -> Flow) -> anyhow::Result<bool> {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| anyhow!("creating WaitSet: {e:?}"))?;
        let Inbox { subs, validator, seen, counters, no_dedupe, stop_on_signal } = self;
        let stop_on_signal = *stop_on_signal;
        let subs: &Vec<Box<dyn AnySub>> = subs;
        let mut guards = Vec::new();
        for s in subs {
            guards.push(waitset.attach_notification(s.listener()).map_err(|e| anyhow!("attaching listener: {e:?}"))?);
        }
        // No interval attachment: the wait's timeout is the time to the next tick. The fired
        // flags are allocated once, not per wake-up.
        let mut next_tick = Instant::now() + tick;
        let mut fired = vec![false; guards.len()];
        loop {
            if stop_on_signal && crate::signals::termination_requested() {
                return Ok(true);
            }
            // What this process traced since its last wait is formatted now, after it has sent
            // what its handling had to send (see `trace::write_pending`).
            crate::trace::write_pending();
            fired.fill(false);
            let timeout = next_tick.saturating_duration_since(Instant::now());
            let r = waitset.wait_and_process_once_with_timeout(
                |id| {
                    for (i, g) in guards.iter().enumerate() {
                        if id.has_event_from(g) {
                            fired[i] = true;
                        }
                    }
                    CallbackProgression::Continue
                },
                timeout,
            );
            if let Err(e) = r {
                tracing::warn!("WaitSet wait failed: {e:?}");
                std::thread::sleep(Duration::from_millis(1));
            }
            for (i, s) in subs.iter().enumerate() {
                if fired[i] {
                    s.clear_events();
                }
            }
            // Drain every subscriber (events may coalesce; draining all is always correct).
            let mut stop = false;
            for s in subs.iter() {
                s.drain(&mut |input| {
                    if stop {
                        return;
                    }
                    if admit(validator, seen, no_dedupe, counters, &input) {
                        // The receive time now, its trace event after the handling (off the
                        // path to the messages the handling sends).
                        let (topic, header, received) = (input.topic(), *input.header(), now_ns());
                        counters.set_busy(true);
                        if on(Event::Input(input)) == Flow::Stop {
                            stop = true;
                        }
                        counters.set_busy(false);
                        crate::trace::message_received_at(topic, &header, received);
                    }
                })?;
                if stop {
                    return Ok(false);
                }
            }
            let now = Instant::now();
            if now >= next_tick {
                next_tick = now + tick;
                counters.set_busy(true);
                let flow = on(Event::Tick);
                counters.set_busy(false);
                if flow == Flow::Stop {
                    return Ok(false);
                }
            }
        }
    }
}

fn admit(
    validator: &Validator,
    seen: &mut HashSet<MsgKey>,
    no_dedupe: &HashSet<Topic>,
    counters: &Counters,
    input: &Input<'_>,
) -> bool {
    // The MAC first: a message not from the run's processes must not reach validation's
    // verdicts or the de-duplication set (a forged sequence number would shadow a real one).
    if !crate::mac::verify(input.as_bytes(), input.header().sender) {
        let n = counters.dropped.fetch_add(1, Ordering::Relaxed);
        if input.header().sender == ProcessId::Oracle as u32 {
            counters.refused_oracle.fetch_add(1, Ordering::Relaxed);
        }
        if log_drop(n) {
            tracing::warn!(topic = input.topic().name(), sender = input.header().sender, dropped = n + 1, "invalid message dropped: bad MAC (not from this run's processes, or altered)");
        }
        return false;
    }
    if let Err(e) = input.validate(validator) {
        let n = counters.dropped.fetch_add(1, Ordering::Relaxed);
        if log_drop(n) {
            tracing::warn!(topic = input.topic().name(), sender = input.header().sender, error = %e, dropped = n + 1, "invalid message dropped");
        }
        return false;
    }
    if !no_dedupe.contains(&input.topic()) && !seen.insert(msg_key(input.header())) {
        counters.duplicates.fetch_add(1, Ordering::Relaxed);
        tracing::debug!(topic = input.topic().name(), seq = input.header().sequence, "duplicate dropped");
        return false;
    }
    true
}

/// Whether the `n`-th drop (0-based) is logged: the first 20, then every 1000th (a flood of bad
/// messages must not flood the logs; the count is in every heartbeat).
fn log_drop(n: u64) -> bool {
    n < 20 || (n + 1) % 1000 == 0
}

/// The validator of a run.
pub fn validator(config: &prefhrl_config::Config, run_id: u64) -> Validator {
    let d = config.dims();
    Validator { run_id, n_options: d.options, context_len: d.context, omega_len: d.omega, outcome_len: d.outcome }
}

/// Removes the stale iceoryx2 resources of every dead node on this machine (nodes of killed
/// runs). Returns (removed, failed).
pub fn remove_stale_resources() -> (u64, u64) {
    remove_half_created_files(HALF_CREATED_MIN_AGE);
    let cfg = iox_config();
    let mut dead = Vec::new();
    guard("listing nodes", || {
        let _ = Node::<Svc>::list(&cfg, |state| {
            if let NodeState::Dead(view) = state {
                dead.push(view);
            }
            CallbackProgression::Continue
        });
    });
    let (mut ok, mut failed) = (0, 0);
    for view in dead {
        let id = format!("{:?}", view.id());
        match guard(format!("removing the stale resources of dead node {id}"), || view.try_remove_stale_resources()) {
            Ok(()) => ok += 1,
            Err(e) => {
                failed += 1;
                tracing::warn!(node = id, "cannot remove stale iceoryx2 node: {e:?}");
            }
        }
    }
    (ok, failed)
}

/// Names of the iceoryx2 services of run `run_id` that exist now.
pub fn run_services(run_id: u64) -> Vec<String> {
    let marker = format!("prefhrl/{run_id:016x}/");
    let mut out = Vec::new();
    guard("listing services", || {
        let _ = Svc::list(&iox_config(), |d| {
            let name = d.static_details.name().as_str().to_string();
            if name.starts_with(&marker) {
                out.push(name);
            }
            CallbackProgression::Continue
        });
    });
    out
}

/// Nodes of run `run_id` that exist now: (name, alive).
pub fn run_nodes(run_id: u64) -> Vec<(String, bool)> {
    let marker = format!("prefhrl-{run_id:016x}-");
    let mut out = Vec::new();
    guard("listing nodes", || Node::<Svc>::list(&iox_config(), |state| {
        let (details, alive) = match &state {
            NodeState::Alive(v) => (v.details().clone(), true),
            NodeState::Dead(v) => (v.details().clone(), false),
            _ => (None, false),
        };
        if let Some(d) = details {
            let n = d.name().as_str().to_string();
            if n.starts_with(&marker) {
                out.push((n, alive));
            }
        }
        CallbackProgression::Continue
    }))
    .ok();
    out
}
