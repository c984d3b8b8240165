//! Services of a run and their quality of service. Both ends of a service open it through
//! these functions, so their settings always match (iceoryx2 refuses mismatched openers).

use anyhow::{Context, Result};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::Builder as PubSubBuilder;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

/// The iceoryx2 service flavour of every node: inter-process.
pub type Svc = ipc::Service;

/// Publishers per lock-step topic: the old and the new servo overlap during a swap, and a
/// killed servo occupies its slot until its resources are cleaned.
pub const MAX_PUBLISHERS: usize = 4;
/// Subscribers per topic (servo, recorder, bridge, analysis, introspection...).
pub const MAX_SUBSCRIBERS: usize = 8;
/// Nodes per service.
pub const MAX_NODES: usize = 16;
/// Samples a subscriber can hold before the oldest is overwritten.
pub const BUFFER: usize = 8;

/// The quality of service every publish-subscribe service of a run shares.
fn with_qos<P, U>(builder: PubSubBuilder<P, U, Svc>) -> PubSubBuilder<P, U, Svc>
where
    P: std::fmt::Debug + IceoryxSend + ?Sized,
    U: std::fmt::Debug + ZeroCopySend,
{
    builder
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .subscriber_max_buffer_size(BUFFER)
        .history_size(0)
        .enable_safe_overflow(true)
}

/// Opens (or creates) the publish-subscribe service `/dem/<run>/<topic>` of payload `T`.
pub fn pubsub<T>(node: &Node<Svc>, run: &str, topic: &str) -> Result<PubSubFactory<Svc, T, ()>>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let name = dem_msgs::service_name(run, topic)?;
    with_qos(node.service_builder(&name).publish_subscribe::<T>())
        .open_or_create()
        .with_context(|| {
            format!(
                "opening service {name} (payload {})",
                std::any::type_name::<T>()
            )
        })
}

/// Opens (or creates) the slice service `/dem/<run>/<topic>` of `[T]` with a
/// [`dem_msgs::SnapshotHeader`] user header, with the quality of service of [`pubsub`].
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
    )
    .open_or_create()
    .with_context(|| {
        format!(
            "opening slice service {name} (payload [{}])",
            std::any::type_name::<T>()
        )
    })
}

/// Opens (or creates) the event service `/dem/<run>/<topic>` (wake-ups of the lock step).
pub fn event(node: &Node<Svc>, run: &str, topic: &str) -> Result<EventFactory<Svc>> {
    let name = dem_msgs::service_name(run, topic)?;
    node.service_builder(&name)
        .event()
        .max_notifiers(MAX_PUBLISHERS + 2)
        .max_listeners(MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .with_context(|| format!("opening event service {name}"))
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
