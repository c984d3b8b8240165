//! The subscriber buffers of the lock-step and monitoring services: a fixed-size service allows
//! `max_buffer::<T>()` samples per subscriber, a subscriber that asks for `BUFFER` keeps only
//! the newest `BUFFER`, one that asks for nothing gets the service's maximum, and the slice
//! services stay at `BUFFER`.

use anyhow::{Context, Result};
use dem_msgs::{CellState, Event, JobRequest};
use dem_ports::{BUFFER, MAX_BUFFER, RECORD_BUFFER_BYTES, max_buffer};
use iceoryx2::service::port_factory::PortFactory as _;

fn unique_run(tag: &str) -> String {
    format!("ports_{tag}_{}", std::process::id())
}

#[test]
fn the_largest_buffer_follows_the_payload_size() {
    assert_eq!(max_buffer::<u8>(), MAX_BUFFER);
    assert_eq!(max_buffer::<[u8; 1024]>(), RECORD_BUFFER_BYTES / 1024);
    assert_eq!(max_buffer::<[u8; 1 << 20]>(), BUFFER);
    // the topics a worker's recorder records hold at least 512 samples; a job request (4 KiB)
    // fewer, but more than the lock-step buffer
    for (name, n) in [
        ("CellState", max_buffer::<CellState>()),
        ("Event", max_buffer::<Event>()),
    ] {
        assert!((512..=MAX_BUFFER).contains(&n), "{name}: {n}");
    }
    let n = max_buffer::<JobRequest>();
    assert!(n > BUFFER && n < MAX_BUFFER, "JobRequest: {n}");
    assert!(n * std::mem::size_of::<JobRequest>() <= RECORD_BUFFER_BYTES);
}

#[test]
fn subscribers_hold_what_they_ask_for() -> Result<()> {
    let run = unique_run("fixed");
    let node = dem_ports::node("ports_buffers_test")?;
    let service = dem_ports::pubsub::<CellState>(&node, &run, "cell_state")?;
    let full = service.subscriber_builder().create()?;
    let small = service.subscriber_builder().buffer_size(BUFFER).create()?;
    assert_eq!(full.buffer_size(), max_buffer::<CellState>());
    assert_eq!(small.buffer_size(), BUFFER);
    // a second opener with the same QoS is accepted
    let again = dem_ports::pubsub::<CellState>(&node, &run, "cell_state")?;
    assert_eq!(
        again.static_config().subscriber_max_buffer_size(),
        max_buffer::<CellState>()
    );

    let publisher = service.publisher_builder().create()?;
    let n = max_buffer::<CellState>() + 3;
    for k in 0..n {
        let mut m = CellState::default();
        m.header.step = k as u64;
        publisher.send_copy(m).context("publishing")?;
    }
    let steps = |sub: &iceoryx2::port::subscriber::Subscriber<dem_ports::Svc, CellState, ()>| {
        let mut v = Vec::new();
        while let Some(s) = sub.receive().expect("receive") {
            v.push(s.header.step);
        }
        v
    };
    // the oldest are overwritten: each keeps exactly the newest it can hold
    let want_full: Vec<u64> = (3..n as u64).collect();
    assert_eq!(steps(&full), want_full);
    let want_small: Vec<u64> = ((n - BUFFER) as u64..n as u64).collect();
    assert_eq!(steps(&small), want_small);
    Ok(())
}

#[test]
fn slice_services_keep_the_small_buffer() -> Result<()> {
    let run = unique_run("slices");
    let node = dem_ports::node("ports_slices_test")?;
    let service = dem_ports::slice_pubsub::<u64>(&node, &run, "particles")?;
    assert_eq!(service.static_config().subscriber_max_buffer_size(), BUFFER);
    let sub = service.subscriber_builder().create()?;
    assert_eq!(sub.buffer_size(), BUFFER);
    Ok(())
}
