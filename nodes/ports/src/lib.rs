//! `dem-ports`: the services of a run and their quality of service. Both ends of a service
//! open it through these functions, so their settings always match (iceoryx2 refuses
//! mismatched openers). `dem_bus::ports` is this crate; it lives apart from `dem-bus` so that
//! the nodes that need no engine (recorder, analysis) can open the services too.
//!
//! Two qualities of service:
//! * the lock-step and monitoring topics ([`pubsub`], [`slice_pubsub`]): a bounded buffer whose
//!   oldest sample is overwritten (a slow subscriber loses samples, the publisher never waits).
//!   The nodes' subscribers ask for [`BUFFER`] samples (`buffer_size(BUFFER)`); the fixed-size
//!   services allow up to [`max_buffer`], which a recorder takes to wake up less often;
//! * the campaign's results ([`results_pubsub`], [`results_slice_pubsub`], the topics of
//!   [`is_results_topic`]): nothing may be lost, so no overflow, a large buffer, and publishers
//!   ([`results_publisher`]) that wait for a full subscriber ([`RESULTS_SEND_TIMEOUT`] at most).

use std::time::Duration;

use anyhow::{Context, Result};
use iceoryx2::port::BackpressureAction;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::Builder as PubSubBuilder;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use iceoryx2::service::port_factory::publisher::PortFactoryPublisher;

pub mod parent;

/// The iceoryx2 service flavour of every node: inter-process.
pub type Svc = ipc::Service;

/// Publishers per lock-step topic: the old and the new servo overlap during a swap, and a
/// killed servo occupies its slot until its resources are cleaned.
pub const MAX_PUBLISHERS: usize = 4;
/// Subscribers per topic (servo, recorder, bridge, analysis, introspection...).
pub const MAX_SUBSCRIBERS: usize = 8;
/// Nodes per service.
pub const MAX_NODES: usize = 16;
/// Samples a subscriber of a lock-step or monitoring topic holds before the oldest is
/// overwritten: what the nodes' subscribers ask for (`buffer_size(BUFFER)`), and the most
/// that the slice services allow.
pub const BUFFER: usize = 8;
/// Bytes of payload that one subscriber of a fixed-size service may hold at most: the service
/// allows `RECORD_BUFFER_BYTES / size_of::<T>()` samples per subscriber ([`max_buffer`]). Each
/// publisher of the service reserves this for each of its [`MAX_SUBSCRIBERS`] subscribers in
/// shared memory (2 MiB per publisher).
pub const RECORD_BUFFER_BYTES: usize = 256 * 1024;
/// Most samples a subscriber of a fixed-size service may hold ([`max_buffer`]).
pub const MAX_BUFFER: usize = 1024;

/// The largest subscriber buffer (samples) of the fixed-size service of payload `T`:
/// [`RECORD_BUFFER_BYTES`] / `size_of::<T>()`, within [`BUFFER`]..=[`MAX_BUFFER`]. A function
/// of the type only, so that every opener of a service asks for the same.
pub const fn max_buffer<T>() -> usize {
    // a zero-sized payload: as many as allowed
    let n = match RECORD_BUFFER_BYTES.checked_div(std::mem::size_of::<T>()) {
        Some(n) => n,
        None => MAX_BUFFER,
    };
    if n < BUFFER {
        BUFFER
    } else if n > MAX_BUFFER {
        MAX_BUFFER
    } else {
        n
    }
}

/// The quality of service every publish-subscribe service of a run shares, with subscriber
/// buffers of at most `max_buffer` samples.
fn with_qos<P, U>(builder: PubSubBuilder<P, U, Svc>, max_buffer: usize) -> PubSubBuilder<P, U, Svc>
where
    P: std::fmt::Debug + IceoryxSend + ?Sized,
    U: std::fmt::Debug + ZeroCopySend,
{
    builder
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .subscriber_max_buffer_size(max_buffer)
        .history_size(0)
        .enable_safe_overflow(true)
}

/// Opens (or creates) the publish-subscribe service `/dem/<run>/<topic>` of payload `T`; its
/// subscribers hold up to [`max_buffer::<T>`](max_buffer) samples (a subscriber that does not
/// set its `buffer_size` gets that many).
pub fn pubsub<T>(node: &Node<Svc>, run: &str, topic: &str) -> Result<PubSubFactory<Svc, T, ()>>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let name = dem_msgs::service_name(run, topic)?;
    with_qos(
        node.service_builder(&name).publish_subscribe::<T>(),
        max_buffer::<T>(),
    )
    .open_or_create()
    .with_context(|| {
        format!(
            "opening service {name} (payload {})",
            std::any::type_name::<T>()
        )
    })
}

/// Opens (or creates) the slice service `/dem/<run>/<topic>` of `[T]` with a
/// [`dem_msgs::SnapshotHeader`] user header, with the quality of service of [`pubsub`] but
/// subscriber buffers of [`BUFFER`] slices at most (a slice is a whole network).
pub fn slice_pubsub<T>(
    node: &Node<Svc>,
    run: &str,
    topic: &str,
) -> Result<PubSubFactory<Svc, [T], dem_msgs::SnapshotHeader>>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let name = dem_msgs::service_name(run, topic)?;
    with_qos(
        node.service_builder(&name)
            .publish_subscribe::<[T]>()
            .user_header::<dem_msgs::SnapshotHeader>(),
        BUFFER,
    )
    .open_or_create()
    .with_context(|| {
        format!(
            "opening slice service {name} (payload [{}])",
            std::any::type_name::<T>()
        )
    })
}

/// The campaign's result documents (`dem_msgs::JobResult`, one JSON document each) on
/// `/dem/<campaign>/campaign_results`.
pub const RESULTS_TOPIC: &str = "campaign_results";
/// The contact network of each equilibrated investigation point: particle slices.
pub const POINT_PARTICLES_TOPIC: &str = "points/particles";
/// The contact network of each equilibrated investigation point: contact slices.
pub const POINT_CONTACTS_TOPIC: &str = "points/contacts";
/// Samples a subscriber of [`RESULTS_TOPIC`] holds; a publisher waits when it is full.
pub const RESULTS_BUFFER: usize = 256;
/// Slices a subscriber of the point networks holds (each is a whole network: kept small, the
/// publisher waits when it is full).
pub const RESULTS_SLICE_BUFFER: usize = 4;
/// Longest wait of a results publisher for one full subscriber; then the sample is not
/// delivered to it and the send fails (a subscriber that stopped reading).
pub const RESULTS_SEND_TIMEOUT: Duration = Duration::from_secs(60);

/// Whether a topic (relative to the run) carries results, opened with the loss-free quality
/// of service ([`results_pubsub`], [`results_slice_pubsub`]) instead of [`pubsub`].
pub fn is_results_topic(topic: &str) -> bool {
    topic == RESULTS_TOPIC || topic == POINT_PARTICLES_TOPIC || topic == POINT_CONTACTS_TOPIC
}

/// The loss-free quality of service of the results: no overflow, `buffer` samples per
/// subscriber.
fn with_results_qos<P, U>(
    builder: PubSubBuilder<P, U, Svc>,
    buffer: usize,
) -> PubSubBuilder<P, U, Svc>
where
    P: std::fmt::Debug + IceoryxSend + ?Sized,
    U: std::fmt::Debug + ZeroCopySend,
{
    builder
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .subscriber_max_buffer_size(buffer)
        .history_size(0)
        .enable_safe_overflow(false)
}

/// Opens (or creates) the results service `/dem/<run>/<topic>` of payload `T` with the
/// loss-free quality of service (buffer [`RESULTS_BUFFER`], no overflow). Publishers: create
/// them with [`results_publisher`].
pub fn results_pubsub<T>(
    node: &Node<Svc>,
    run: &str,
    topic: &str,
) -> Result<PubSubFactory<Svc, T, ()>>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let name = dem_msgs::service_name(run, topic)?;
    with_results_qos(
        node.service_builder(&name).publish_subscribe::<T>(),
        RESULTS_BUFFER,
    )
    .open_or_create()
    .with_context(|| {
        format!(
            "opening results service {name} (payload {})",
            std::any::type_name::<T>()
        )
    })
}

/// Opens (or creates) the results slice service `/dem/<run>/<topic>` of `[T]` with a
/// [`dem_msgs::SnapshotHeader`] user header, loss-free (buffer [`RESULTS_SLICE_BUFFER`], no
/// overflow).
pub fn results_slice_pubsub<T>(
    node: &Node<Svc>,
    run: &str,
    topic: &str,
) -> Result<PubSubFactory<Svc, [T], dem_msgs::SnapshotHeader>>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let name = dem_msgs::service_name(run, topic)?;
    with_results_qos(
        node.service_builder(&name)
            .publish_subscribe::<[T]>()
            .user_header::<dem_msgs::SnapshotHeader>(),
        RESULTS_SLICE_BUFFER,
    )
    .open_or_create()
    .with_context(|| {
        format!(
            "opening results slice service {name} (payload [{}])",
            std::any::type_name::<T>()
        )
    })
}

/// [`pubsub`] or, for a [results topic](is_results_topic), [`results_pubsub`].
pub fn pubsub_for<T>(node: &Node<Svc>, run: &str, topic: &str) -> Result<PubSubFactory<Svc, T, ()>>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    if is_results_topic(topic) {
        results_pubsub::<T>(node, run, topic)
    } else {
        pubsub::<T>(node, run, topic)
    }
}

/// [`slice_pubsub`] or, for a [results topic](is_results_topic), [`results_slice_pubsub`].
pub fn slice_pubsub_for<T>(
    node: &Node<Svc>,
    run: &str,
    topic: &str,
) -> Result<PubSubFactory<Svc, [T], dem_msgs::SnapshotHeader>>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    if is_results_topic(topic) {
        results_slice_pubsub::<T>(node, run, topic)
    } else {
        slice_pubsub::<T>(node, run, topic)
    }
}

/// A publisher builder of a results service: when a subscriber's buffer is full it waits
/// (polling every 200 µs) until there is room, at most [`RESULTS_SEND_TIMEOUT`]; then the
/// sample is not delivered to that subscriber and the send fails.
pub fn results_publisher<'f, P, U>(
    factory: &'f PubSubFactory<Svc, P, U>,
) -> PortFactoryPublisher<'f, Svc, P, U>
where
    P: std::fmt::Debug + IceoryxSend + ?Sized + 'static,
    U: std::fmt::Debug + ZeroCopySend + 'static,
{
    factory
        .publisher_builder()
        .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
        .set_backpressure_handler(|info: &iceoryx2::port::BackpressureInfo| {
            if info.elapsed_time >= RESULTS_SEND_TIMEOUT {
                BackpressureAction::DiscardDataAndFail
            } else {
                std::thread::sleep(Duration::from_micros(200));
                BackpressureAction::Retry
            }
        })
}

/// An event service factory of a run.
pub type EventFactory = iceoryx2::service::port_factory::event::PortFactory<Svc>;

/// Opens (or creates) the event service `/dem/<run>/<topic>` (wake-ups of the lock step and of
/// the job clients).
pub fn event(node: &Node<Svc>, run: &str, topic: &str) -> Result<EventFactory> {
    let name = dem_msgs::service_name(run, topic)?;
    node.service_builder(&name)
        .event()
        .max_notifiers(MAX_PUBLISHERS + 2)
        .max_listeners(MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .with_context(|| format!("opening event service {name}"))
}

/// The shortest wait [`wait_at_most`] hands to the listener. iceoryx2's listener waits with
/// `SO_RCVTIMEO`, which takes whole microseconds, and a zero `SO_RCVTIMEO` means no timeout at
/// all: a wait shorter than this would block until the next notification, perhaps forever.
pub const SHORTEST_WAIT: std::time::Duration = std::time::Duration::from_micros(1);

/// Blocks on `listener` until a notification arrives or `timeout` has passed, and returns how
/// many notifications were taken. A `timeout` shorter than [`SHORTEST_WAIT`] (for instance
/// one computed as a deadline minus the time already spent, which saturates at zero) only
/// takes what is pending and never blocks: iceoryx2's `timed_wait` would wait forever there.
/// A signal ends the wait early with [`ListenerWaitError::InterruptSignal`].
///
/// [`ListenerWaitError::InterruptSignal`]: iceoryx2::port::listener::ListenerWaitError
pub fn wait_at_most(
    listener: &iceoryx2::port::listener::Listener<Svc>,
    timeout: std::time::Duration,
) -> Result<u64, iceoryx2::port::listener::ListenerWaitError> {
    if timeout < SHORTEST_WAIT {
        listener.try_wait(|_| {})
    } else {
        listener.timed_wait(|_| {}, timeout)
    }
}

/// A node named `name` (a ROS 2 style node name) that leaves signal handling to the caller.
pub fn node(name: &str) -> Result<Node<Svc>> {
    // the defaults are what we use: say nothing about a missing config file unless asked
    // (IOX2_LOG_LEVEL=info or lower)
    set_log_level_from_env_or(LogLevel::Error);
    let node_name: NodeName = name
        .try_into()
        .with_context(|| format!("`{name}` is not a valid node name"))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .with_context(|| format!("creating iceoryx2 node `{name}`"))
}
