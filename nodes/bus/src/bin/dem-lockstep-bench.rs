//! `dem-lockstep-bench`: the cost of running the servo in another process. Loads a LAMMPS
//! packing, holds its stress with the PI law, and runs the same number of control periods
//! (a) with the law in this process and (b) in lock step with a `dem-servo` process, for each
//! waiting strategy (spin, wait, hybrid). Prints per-boundary round-trip latencies (median,
//! p99), the servo's CPU time, and the overhead relative to (a). Last stdout line: JSON.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use dem_bus::lockstep::{LockstepConfig, SimEnd};
use dem_servo::{ServoLaw, Targets};
use dem_sim::lammps::{self, MassConvention};
use dem_sim::programme::{Lab, Scale};

/// Large arrays on huge pages ([`dem_sim::huge_pages`]).
#[global_allocator]
static ALLOC: dem_sim::huge_pages::HugePages = dem_sim::huge_pages::HugePages;

#[derive(Parser)]
#[command(about = "Lock-step overhead: servo in-process vs in another process")]
struct Args {
    /// LAMMPS data file (atom_style sphere, 2D), e.g. ../shared/bench/dense5600.data
    #[arg(long)]
    data: PathBuf,
    /// Control periods per measurement.
    #[arg(long, default_value_t = 300)]
    periods: u64,
    /// Steps per control period.
    #[arg(long, default_value_t = 10)]
    control_period: u64,
    /// Time step.
    #[arg(long, default_value_t = 5e-4)]
    dt: f64,
    /// Busy-poll budget of the hybrid strategy, microseconds.
    #[arg(long, default_value_t = 50)]
    hybrid_spin_us: u64,
}

fn lab(args: &Args) -> Result<Lab> {
    let pk = lammps::read(&args.data, MassConvention::LammpsFile)?;
    let d = pk.particles.mean_diameter();
    let sim = pk.benchmark_state(args.dt)?;
    let scale = Scale {
        pressure: 1.0,
        diameter: d,
        density: 1.0,
    };
    let servo = ServoLaw::by_name("pi", 5e3, 0.2)?;
    let mut lab = Lab::new(sim, servo, Targets::default(), args.control_period, scale);
    let s = lab.stress()?;
    lab.targets = Targets::stress(s[0], s[1], 0.0);
    Ok(lab)
}

/// The servo process of one measurement, killed when dropped: an error in the middle of a
/// measurement must not leave a (possibly spinning) servo behind.
struct ServoProcess(std::process::Child);

impl Drop for ServoProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// User+system CPU seconds of a process, from /proc (Linux).
fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let after = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn main() -> Result<()> {
    let args = Args::parse();
    // on a thread of the engine's pool, as dem-sim runs (see there)
    let pool = rayon::ThreadPoolBuilder::new()
        .build()
        .context("starting the engine's thread pool")?;
    pool.install(move || bench(args))
}

fn bench(args: Args) -> Result<()> {
    let base = lab(&args)?;
    // (a) in process
    let mut a = base.clone();
    a.stress()?;
    let t = Instant::now();
    for _ in 0..args.periods {
        a.control_step()?;
    }
    let in_process = t.elapsed().as_secs_f64();
    let servo_bin = std::env::current_exe()?.with_file_name("dem-servo");
    let mut results = Vec::new();
    for (label, spin) in [
        ("spin", Duration::from_secs(3600)),
        ("wait", Duration::ZERO),
        ("hybrid", Duration::from_micros(args.hybrid_spin_us)),
    ] {
        let run = format!("lsbench_{}_{label}", std::process::id());
        let spin_us = spin.as_micros().min(u64::MAX as u128).to_string();
        let mut child = ServoProcess(
            std::process::Command::new(&servo_bin)
                .args([
                    "--run",
                    &run,
                    "--modulus",
                    "5000",
                    "--relax-time",
                    "0.2",
                    "--spin-us",
                    &spin_us,
                ])
                .spawn()
                .with_context(|| format!("starting {}", servo_bin.display()))?,
        );
        let cfg = LockstepConfig {
            spin,
            ..LockstepConfig::default()
        };
        let mut link = SimEnd::new(&run, "bench_sim", cfg)?;
        let mut b = base.clone();
        b.stress()?;
        link.set_handover(b.servo.name(), b.servo.state());
        // let the servo attach before timing
        while link.servos_attached() == 0 {
            std::thread::sleep(Duration::from_millis(10));
        }
        let cpu0 = cpu_seconds(child.0.id()).unwrap_or(f64::NAN);
        let mut latencies = Vec::with_capacity(args.periods as usize);
        let t = Instant::now();
        for _ in 0..args.periods {
            b.control_step_with(|targets, obs| {
                let start = Instant::now();
                let r = link.exchange(targets, obs);
                latencies.push(start.elapsed().as_secs_f64() * 1e6);
                r.map_err(|e| dem_sim::SimError::invalid("lock step", obs.step, e.to_string()))
            })?;
        }
        let wall = t.elapsed().as_secs_f64();
        let cpu = cpu_seconds(child.0.id()).unwrap_or(f64::NAN) - cpu0;
        let _ = std::process::Command::new("kill")
            .args(["-TERM", &child.0.id().to_string()])
            .status();
        let _ = child.0.wait();
        let same = dem_sim::checkpoint::digest(&b.sim) == dem_sim::checkpoint::digest(&a.sim);
        latencies.sort_by(f64::total_cmp);
        let r = serde_json::json!({
            "strategy": label,
            "seconds": wall,
            "overhead_vs_in_process": wall / in_process - 1.0,
            "round_trip_us_median": percentile(&latencies, 0.5),
            "round_trip_us_p99": percentile(&latencies, 0.99),
            "servo_cpu_seconds": cpu,
            "servo_cpu_fraction_of_wall": cpu / wall,
            "bit_identical_to_in_process": same,
        });
        eprintln!("{r}");
        results.push(r);
    }
    let summary = serde_json::json!({
        "particles": base.sim.particles.len(),
        "periods": args.periods,
        "control_period": args.control_period,
        "in_process_seconds": in_process,
        "strategies": results,
    });
    println!("{summary}");
    Ok(())
}
