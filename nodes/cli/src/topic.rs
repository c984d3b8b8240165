//! `dem topic list | echo | hz`: the services of the runs, like `ros2 topic`.
//!
//! A service's iceoryx2 payload type name is its ROS 2 type name (`dem_msgs/msg/CellState`),
//! mapped here to the Rust type so its ports can be opened. `echo` and `hz` work on the
//! fixed-size types; the particle and contact snapshots (slices) are listed only.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use dem_bus::ports::{self, Svc};
use dem_msgs::{RosMessage, wire};
use iceoryx2::prelude::*;
use serde_json::Value;

use crate::graph::{self, Kind, ServiceInfo};

/// A fixed-size message `echo` and `hz` can handle.
pub trait Msg: ZeroCopySend + std::fmt::Debug + Copy + RosMessage + 'static {
    /// Every `.msg` field, as JSON (through the CDR wire twin).
    fn to_value(&self) -> Value;
    /// Publication wall clock, if the type carries one.
    fn stamp_ns(&self) -> Option<u64>;
    /// `validate()`.
    fn check(&self) -> Result<(), dem_msgs::MsgError>;
}

macro_rules! msgs {
    ($($ty:ident => |$m:ident| $stamp:expr;)*) => {
        $(impl Msg for dem_msgs::$ty {
            fn to_value(&self) -> Value {
                serde_json::to_value(wire::$ty::from(self)).unwrap_or(Value::Null)
            }
            fn stamp_ns(&self) -> Option<u64> {
                let $m = self;
                $stamp
            }
            fn check(&self) -> Result<(), dem_msgs::MsgError> {
                self.validate()
            }
        })*

        /// The fixed-size types, by ROS 2 name.
        pub const FIXED_TYPES: &[&str] = &[$(<dem_msgs::$ty as RosMessage>::TYPE_NAME),*];
    };
}

/// Calls `f::<T>(args...)` with the Rust type `T` of the ROS 2 type name `tn` (one of
/// [`FIXED_TYPES`]; the list is checked against it by a test).
macro_rules! with_type {
    ($tn:expr, $f:ident $args:tt) => {
        with_type!(@go $tn, $f, $args, [
            Header, CellState, ServoInput, ServoCommand, JobRequest, JobProgress, JobResult,
            NodeState, Event, LifecycleCommand
        ])
    };
    (@go $tn:expr, $f:ident, $args:tt, [$($ty:ident),*]) => {{
        let tn: &str = $tn;
        $(if tn == <dem_msgs::$ty as RosMessage>::TYPE_NAME {
            $f::<dem_msgs::$ty> $args
        } else)* {
            Err(unsupported(tn))
        }
    }};
}

msgs! {
    Header => |m| Some(m.stamp_ns);
    CellState => |m| Some(m.header.stamp_ns);
    ServoInput => |m| Some(m.header.stamp_ns);
    ServoCommand => |m| Some(m.header.stamp_ns);
    JobRequest => |_m| None;
    JobProgress => |m| Some(m.header.stamp_ns);
    JobResult => |m| Some(m.header.stamp_ns);
    NodeState => |m| Some(m.stamp_ns);
    Event => |m| Some(m.header.stamp_ns);
    LifecycleCommand => |m| Some(m.header.stamp_ns);
}

fn unsupported(type_name: &str) -> anyhow::Error {
    anyhow!(
        "payload type `{type_name}` is not one of the fixed-size dem_msgs types ({})",
        FIXED_TYPES.join(", ")
    )
}

/// `/dem/<run>/<topic>` from a full name, or a relative one with `--run`.
pub fn full_name(topic: &str, run: Option<&str>) -> Result<String> {
    if let Some(rest) = topic.strip_prefix('/') {
        let (run, name) = rest
            .strip_prefix("dem/")
            .and_then(|r| r.split_once('/'))
            .with_context(|| format!("topic `{topic}`: expected /dem/<run>/<name>"))?;
        return dem_msgs::topic(run, name).with_context(|| format!("topic `{topic}`"));
    }
    let run = run.with_context(|| {
        format!("topic `{topic}` is relative: give the full name /dem/<run>/{topic} or --run RUN")
    })?;
    Ok(dem_msgs::topic(run, topic)?)
}

/// A node for the command line tools.
fn cli_node(name: &str) -> Result<Node<Svc>> {
    graph::quiet_logs();
    ports::node(name)
}

/// Publisher/subscriber (notifier/listener) counts of a service, opened with its type.
fn counts(node: &Node<Svc>, s: &ServiceInfo) -> Result<(usize, usize)> {
    let name = ServiceName::new(&s.name).map_err(|e| anyhow!("service name {}: {e:?}", s.name))?;
    match s.kind {
        Kind::Event => {
            let f = node
                .service_builder(&name)
                .event()
                .open()
                .map_err(|e| anyhow!("{e:?}"))?;
            let d = f.dynamic_config();
            Ok((d.number_of_notifiers(), d.number_of_listeners()))
        }
        Kind::PublishSubscribe => {
            let slice = |elem: &str| s.payload == format!("{elem}[]");
            if slice(dem_msgs::ParticleRecord::TYPE_NAME)
                && s.user_header == dem_msgs::SnapshotHeader::TYPE_NAME
            {
                let f = node
                    .service_builder(&name)
                    .publish_subscribe::<[dem_msgs::ParticleRecord]>()
                    .user_header::<dem_msgs::SnapshotHeader>()
                    .open()
                    .map_err(|e| anyhow!("{e:?}"))?;
                let d = f.dynamic_config();
                return Ok((d.number_of_publishers(), d.number_of_subscribers()));
            }
            if slice(dem_msgs::ContactRecord::TYPE_NAME)
                && s.user_header == dem_msgs::SnapshotHeader::TYPE_NAME
            {
                let f = node
                    .service_builder(&name)
                    .publish_subscribe::<[dem_msgs::ContactRecord]>()
                    .user_header::<dem_msgs::SnapshotHeader>()
                    .open()
                    .map_err(|e| anyhow!("{e:?}"))?;
                let d = f.dynamic_config();
                return Ok((d.number_of_publishers(), d.number_of_subscribers()));
            }
            if s.user_header != "()" {
                bail!("user header `{}` is not known", s.user_header);
            }
            with_type!(&s.payload, pubsub_counts(node, &name))
        }
        _ => bail!("not a publish-subscribe or event service"),
    }
}

fn pubsub_counts<T: Msg>(node: &Node<Svc>, name: &ServiceName) -> Result<(usize, usize)> {
    let f = node
        .service_builder(name)
        .publish_subscribe::<T>()
        .open()
        .map_err(|e| anyhow!("{e:?}"))?;
    let d = f.dynamic_config();
    Ok((d.number_of_publishers(), d.number_of_subscribers()))
}

/// `dem topic list [--run RUN] [--json]`.
pub fn list(run: Option<&str>, json: bool) -> Result<()> {
    let prefix = match run {
        Some(r) => {
            dem_msgs::validate_token("run id", r).map_err(|e| anyhow!("--run {r}: {e}"))?;
            format!("/dem/{r}/")
        }
        None => "/dem/".to_string(),
    };
    let services = graph::list_services(&prefix)?;
    let node = cli_node("dem_topic_list")?;
    let mut rows = Vec::new();
    for s in &services {
        let (publishers, subscribers) = match counts(&node, s) {
            Ok((p, c)) => (Some(p), Some(c)),
            Err(_) => (None, None),
        };
        rows.push((s, publishers, subscribers));
    }
    if json {
        let v: Vec<Value> = rows
            .iter()
            .map(|(s, p, c)| {
                serde_json::json!({
                    "name": s.name,
                    "kind": s.kind,
                    "type": s.payload,
                    "user_header": s.user_header,
                    "publishers": p,
                    "subscribers": c,
                    "nodes": s.nodes.len(),
                })
            })
            .collect();
        println!("{}", Value::Array(v));
        return Ok(());
    }
    if rows.is_empty() {
        println!("no services under {prefix}");
        return Ok(());
    }
    let width = rows
        .iter()
        .map(|(s, ..)| s.name.len())
        .max()
        .unwrap_or(4)
        .max(4);
    println!(
        "{:<width$}  {:<32}  {:>4}  {:>4}  {:>5}",
        "NAME", "TYPE", "PUB", "SUB", "NODES"
    );
    let n = |x: &Option<usize>| x.map_or_else(|| "?".to_string(), |v| v.to_string());
    for (s, p, c) in &rows {
        let ty = match s.kind {
            Kind::PublishSubscribe if s.user_header != "()" => {
                format!("{} (header {})", s.payload, s.user_header)
            }
            Kind::PublishSubscribe => s.payload.clone(),
            Kind::Event => "(event: notifiers/listeners)".to_string(),
            Kind::RequestResponse => "(request-response)".to_string(),
            Kind::Blackboard => "(blackboard)".to_string(),
            Kind::Other => "(other)".to_string(),
        };
        println!(
            "{:<width$}  {:<32}  {:>4}  {:>4}  {:>5}",
            s.name,
            ty,
            n(p),
            n(c),
            s.nodes.len()
        );
    }
    Ok(())
}

/// Waits up to `wait` for the publish-subscribe service `name` to exist.
fn find_service(name: &str, wait: Duration, stop: &AtomicBool) -> Result<ServiceInfo> {
    let start = Instant::now();
    loop {
        if let Some(s) = graph::list_services(name)?
            .into_iter()
            .find(|s| s.name == name)
        {
            if s.kind != Kind::PublishSubscribe {
                bail!("{name} is not a publish-subscribe service ({:?})", s.kind);
            }
            return Ok(s);
        }
        if start.elapsed() >= wait || stop.load(Ordering::Relaxed) {
            bail!(
                "no service {name} within {:.1} s (dem topic list shows what exists)",
                wait.as_secs_f64()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn stop_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .map_err(|e| anyhow!("installing the SIGINT/SIGTERM handler: {e}"))?;
    Ok(stop)
}

/// YAML-like text of a JSON value, `indent` spaces deep (ros2 topic echo style).
fn yaml(v: &Value, indent: usize, out: &mut String) {
    let pad = " ".repeat(indent);
    if let Value::Object(map) = v {
        for (k, x) in map {
            match x {
                Value::Object(_) => {
                    out.push_str(&format!("{pad}{k}:\n"));
                    yaml(x, indent + 2, out);
                }
                _ => out.push_str(&format!("{pad}{k}: {x}\n")),
            }
        }
    } else {
        out.push_str(&format!("{pad}{v}\n"));
    }
}

struct EchoOpts {
    count: Option<u64>,
    json: bool,
}

fn echo_typed<T: Msg>(
    node: &Node<Svc>,
    name: &ServiceName,
    opts: &EchoOpts,
    stop: &AtomicBool,
) -> Result<()> {
    let service = node
        .service_builder(name)
        .publish_subscribe::<T>()
        .open()
        .map_err(|e| anyhow!("opening {name} as {}: {e:?}", T::TYPE_NAME))?;
    let sub = service
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow!("subscribing to {name}: {e:?}"))?;
    let mut seen = 0u64;
    loop {
        while let Some(sample) = sub
            .receive()
            .map_err(|e| anyhow!("receiving on {name}: {e:?}"))?
        {
            let m: T = *sample;
            drop(sample);
            let invalid = m.check().err();
            let v = m.to_value();
            if opts.json {
                let mut line =
                    serde_json::json!({ "topic": name.as_str(), "type": T::TYPE_NAME, "msg": v });
                if let (Some(e), Value::Object(map)) = (&invalid, &mut line) {
                    map.insert("invalid".to_string(), Value::String(e.to_string()));
                }
                println!("{line}");
            } else {
                let mut text = String::new();
                if let Some(e) = &invalid {
                    text.push_str(&format!("# invalid message: {e}\n"));
                }
                yaml(&v, 0, &mut text);
                text.push_str("---");
                println!("{text}");
            }
            seen += 1;
            if opts.count.is_some_and(|c| seen >= c) {
                return Ok(());
            }
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        std::thread::sleep(Duration::from_micros(500));
    }
}

/// `dem topic echo TOPIC [--run RUN] [--count N] [--json] [--wait-s S]`.
pub fn echo(
    topic: &str,
    run: Option<&str>,
    count: Option<u64>,
    json: bool,
    wait: Duration,
) -> Result<()> {
    let name = full_name(topic, run)?;
    let stop = stop_flag()?;
    let info = find_service(&name, wait, &stop)?;
    let node = cli_node("dem_topic_echo")?;
    let sname = ServiceName::new(&name).map_err(|e| anyhow!("service name {name}: {e:?}"))?;
    let opts = EchoOpts { count, json };
    with_type!(&info.payload, echo_typed(&node, &sname, &opts, &stop))
        .with_context(|| format!("dem topic echo {name}"))
}

/// Statistics of inter-arrival times (seconds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rate {
    pub rate: f64,
    pub min: f64,
    pub max: f64,
    pub std: f64,
    pub samples: usize,
}

/// Rate statistics of arrival times in nanoseconds (sorted or not).
pub fn rate_of(times_ns: &[u64]) -> Option<Rate> {
    let mut t = times_ns.to_vec();
    t.sort_unstable();
    if t.len() < 2 {
        return None;
    }
    let d: Vec<f64> = t.windows(2).map(|w| (w[1] - w[0]) as f64 * 1e-9).collect();
    let n = d.len() as f64;
    let mean = d.iter().sum::<f64>() / n;
    let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    Some(Rate {
        rate: if mean > 0.0 {
            1.0 / mean
        } else {
            f64::INFINITY
        },
        min: d.iter().copied().fold(f64::INFINITY, f64::min),
        max: d.iter().copied().fold(0.0, f64::max),
        std: var.sqrt(),
        samples: t.len(),
    })
}

struct HzOpts {
    window: Duration,
    reports: Option<u64>,
}

fn hz_typed<T: Msg>(
    node: &Node<Svc>,
    name: &ServiceName,
    opts: &HzOpts,
    stop: &AtomicBool,
) -> Result<()> {
    let service = node
        .service_builder(name)
        .publish_subscribe::<T>()
        .open()
        .map_err(|e| anyhow!("opening {name} as {}: {e:?}", T::TYPE_NAME))?;
    let sub = service
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow!("subscribing to {name}: {e:?}"))?;
    let epoch = Instant::now();
    // (arrival, publication stamp or arrival) in ns
    let mut times: VecDeque<(u64, u64)> = VecDeque::new();
    let mut last_report = Instant::now();
    let mut reports = 0u64;
    let mut new_since_report = 0usize;
    let source = if T::TYPE_NAME == dem_msgs::JobRequest::TYPE_NAME {
        "arrival times"
    } else {
        "publication stamps (header.stamp_ns)"
    };
    println!(
        "measuring {name} from {source}, window {:.1} s",
        opts.window.as_secs_f64()
    );
    loop {
        while let Some(sample) = sub
            .receive()
            .map_err(|e| anyhow!("receiving on {name}: {e:?}"))?
        {
            let m: T = *sample;
            drop(sample);
            let arrival = u64::try_from(epoch.elapsed().as_nanos()).unwrap_or(u64::MAX);
            times.push_back((arrival, m.stamp_ns().unwrap_or(arrival)));
            new_since_report += 1;
        }
        let now = u64::try_from(epoch.elapsed().as_nanos()).unwrap_or(u64::MAX);
        let horizon = now.saturating_sub(u64::try_from(opts.window.as_nanos()).unwrap_or(u64::MAX));
        while times.front().is_some_and(|&(a, _)| a < horizon) {
            times.pop_front();
        }
        if last_report.elapsed() >= Duration::from_secs(1) {
            last_report = Instant::now();
            if new_since_report == 0 {
                println!("no new messages");
            } else {
                let stamps: Vec<u64> = times.iter().map(|&(_, s)| s).collect();
                match rate_of(&stamps) {
                    Some(r) => println!(
                        "average rate: {:.3}\n\tmin: {:.6}s max: {:.6}s std dev: {:.6}s window: {}",
                        r.rate, r.min, r.max, r.std, r.samples
                    ),
                    None => println!("1 message in the window: no rate yet"),
                }
            }
            new_since_report = 0;
            reports += 1;
            if opts.reports.is_some_and(|n| reports >= n) {
                return Ok(());
            }
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        std::thread::sleep(Duration::from_micros(500));
    }
}

/// `dem topic hz TOPIC [--run RUN] [--window S] [--reports N] [--wait-s S]`.
pub fn hz(
    topic: &str,
    run: Option<&str>,
    window: Duration,
    reports: Option<u64>,
    wait: Duration,
) -> Result<()> {
    let name = full_name(topic, run)?;
    let stop = stop_flag()?;
    let info = find_service(&name, wait, &stop)?;
    let node = cli_node("dem_topic_hz")?;
    let sname = ServiceName::new(&name).map_err(|e| anyhow!("service name {name}: {e:?}"))?;
    let opts = HzOpts { window, reports };
    with_type!(&info.payload, hz_typed(&node, &sname, &opts, &stop))
        .with_context(|| format!("dem topic hz {name}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates() {
        let r = rate_of(&[0, 1_000_000, 2_000_000, 4_000_000]).unwrap();
        assert!((r.rate - 750.0).abs() < 1e-9, "{r:?}");
        assert!((r.min - 1e-3).abs() < 1e-15 && (r.max - 2e-3).abs() < 1e-15);
        assert_eq!(r.samples, 4);
        assert!(rate_of(&[5]).is_none());
    }

    #[test]
    fn every_field_is_echoed() {
        let c = dem_msgs::LifecycleCommand {
            transition: 1,
            ..Default::default()
        };
        let mut s = String::new();
        yaml(&c.to_value(), 0, &mut s);
        for f in [
            "header:",
            "  stamp_ns: 0",
            "node_name: \"\"",
            "transition: 1",
            "at_step: 0",
            "sequence: 0",
        ] {
            assert!(s.contains(f), "{f} missing in\n{s}");
        }
        assert!(FIXED_TYPES.contains(&"dem_msgs/msg/CellState"));
        for t in FIXED_TYPES {
            with_type!(t, none()).unwrap();
        }
        assert!(with_type!("dem_msgs/msg/Nope", none()).is_err());
        assert_eq!(
            full_name("/dem/r1/cell_state", None).unwrap(),
            "/dem/r1/cell_state"
        );
        assert_eq!(full_name("events", Some("r1")).unwrap(), "/dem/r1/events");
        assert!(full_name("events", None).is_err());
        assert!(full_name("/ros/x", None).is_err());
        assert!(full_name("/dem/1r/x", None).is_err());
    }

    fn none<T: Msg>() -> Result<()> {
        Ok(())
    }
}
