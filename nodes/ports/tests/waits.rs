//! `wait_at_most`: a wait whose timeout has run down to (almost) nothing returns at once, where
//! iceoryx2's own `timed_wait` would block until the next notification (its `SO_RCVTIMEO` takes
//! whole microseconds, and zero means "no timeout"). A job client that computes its wait as
//! "check interval minus the time spent" could hang this way (the likely cause of a CI
//! failure of the partition test of `dem-bridge`).

use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use dem_ports::{SHORTEST_WAIT, wait_at_most};

/// A node and a run name of their own for the test `tag`.
fn node_and_run(tag: &str) -> Result<(iceoryx2::prelude::Node<dem_ports::Svc>, String)> {
    let name = format!("waits_{tag}_{}", std::process::id());
    Ok((dem_ports::node(&name)?, name))
}

#[test]
fn a_wait_shorter_than_a_microsecond_returns_at_once() -> Result<()> {
    let (node, run) = node_and_run("short")?;
    let events = dem_ports::event(&node, &run, "wake")?;
    let notifier = events.notifier_builder().create().context("notifier")?;
    // the waits run on a thread of their own, so that one that blocks fails this test (it is
    // woken afterwards) instead of hanging it
    let (tx, rx) = mpsc::channel();
    let waiter = std::thread::spawn(move || -> Result<()> {
        let node = dem_ports::node(&format!("waits_short_l_{}", std::process::id()))?;
        let events = dem_ports::event(&node, &run, "wake")?;
        let l = events.listener_builder().create().context("listener")?;
        tx.send(None).ok();
        for timeout in [Duration::ZERO, Duration::from_nanos(1), SHORTEST_WAIT / 2] {
            let n = wait_at_most(&l, timeout).context("wait")?;
            tx.send(Some((timeout, n))).ok();
        }
        Ok(())
    });
    rx.recv_timeout(Duration::from_secs(10))
        .context("the listener thread did not start")?;
    for _ in 0..3 {
        match rx.recv_timeout(Duration::from_millis(700)) {
            Ok(Some((timeout, n))) => assert_eq!(n, 0, "{timeout:?}: nothing was notified"),
            _ => {
                for _ in 0..100 {
                    notifier.notify().context("notify")?;
                    std::thread::sleep(Duration::from_millis(10));
                }
                panic!("a wait shorter than {SHORTEST_WAIT:?} blocked");
            }
        }
    }
    waiter
        .join()
        .map_err(|_| anyhow::anyhow!("the listener thread panicked"))??;
    // a pending notification is taken by a zero wait
    let l = events.listener_builder().create().context("listener")?;
    notifier.notify().context("notify")?;
    let t0 = Instant::now();
    assert_eq!(wait_at_most(&l, Duration::ZERO).context("wait")?, 1);
    assert!(t0.elapsed() < Duration::from_millis(500));
    Ok(())
}

#[test]
fn a_wait_of_a_few_milliseconds_lasts_about_that_long() -> Result<()> {
    let (node, run) = node_and_run("long")?;
    let events = dem_ports::event(&node, &run, "wake")?;
    let l = events.listener_builder().create().context("listener")?;
    let t0 = Instant::now();
    assert_eq!(
        wait_at_most(&l, Duration::from_millis(30)).context("wait")?,
        0
    );
    let waited = t0.elapsed();
    assert!(
        waited >= Duration::from_millis(25) && waited < Duration::from_secs(5),
        "waited {waited:?} for 30 ms"
    );
    Ok(())
}

/// The reason for [`wait_at_most`]: iceoryx2's `timed_wait` with a sub-microsecond timeout does
/// not return while nothing is notified. If this starts failing, iceoryx2 has changed and the
/// guard may be dropped (the test above must still pass).
#[test]
fn iceoryx2s_own_wait_with_a_zero_timeout_blocks() -> Result<()> {
    let (node, run) = node_and_run("raw")?;
    let events = dem_ports::event(&node, &run, "wake")?;
    let (tx, rx) = mpsc::channel();
    let waiter = {
        let events_run = run.clone();
        std::thread::spawn(move || -> Result<()> {
            let node = dem_ports::node(&format!("waits_raw_l_{}", std::process::id()))?;
            let events = dem_ports::event(&node, &events_run, "wake")?;
            let l = events.listener_builder().create().context("listener")?;
            tx.send(()).ok();
            l.timed_wait(|_| {}, Duration::ZERO).context("raw wait")?;
            tx.send(()).ok();
            Ok(())
        })
    };
    rx.recv_timeout(Duration::from_secs(10))
        .context("the listener thread did not start")?;
    let returned = rx.recv_timeout(Duration::from_millis(700)).is_ok();
    // wake it so that the thread ends
    let notifier = events.notifier_builder().create().context("notifier")?;
    let woke = {
        let t0 = Instant::now();
        let mut ok = false;
        while t0.elapsed() < Duration::from_secs(10) {
            notifier.notify().context("notify")?;
            if rx.recv_timeout(Duration::from_millis(50)).is_ok() {
                ok = true;
                break;
            }
        }
        ok
    };
    assert!(!returned, "timed_wait(0) returned without a notification");
    assert!(woke, "timed_wait(0) did not return after a notification");
    waiter
        .join()
        .map_err(|_| anyhow::anyhow!("the listener thread panicked"))??;
    Ok(())
}
