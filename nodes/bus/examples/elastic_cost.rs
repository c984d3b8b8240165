//! What the elastic moduli and the monitoring of a sim node cost, on an equilibrated point:
//! the stiffness matrix of the contact network ([`dem_analysis::stiffness`]) against three
//! small dynamic stress probes ([`dem_sim::programme::Lab::probe_with`]) that give `C` by
//! finite differences; and what `dem-sim` spends on snapshots and on the network diagnostics
//! of `cell_state` against the engine time of the same control periods.
//!
//! ```sh
//! RAYON_NUM_THREADS=1 cargo run --release -p dem-bus --example elastic_cost -- \
//!     --checkpoint runs/rose_a4_5600/checkpoints/point_p0.ckpt.json \
//!     [--data ../shared/bench/dense5600.data] [--repeats 5] [--amplitude 2.828e-3]
//! ```
//!
//! From the lab checkpoint of an equilibrated investigation point: the stiffness of its
//! network (timed `--repeats` times), then three probes `dsigma = amplitude P e_k` for
//! `k = 11, 22, 12`, each from the checkpoint, with the campaign's defaults (ramp at
//! `0.25 P` per `t0`, criteria `1e-4`, checks every 200 steps) with the lab's own servo law
//! (run with `RAYON_NUM_THREADS=1` for one engine thread, as a campaign worker has). `C_fd = (S_fd)^-1` with the columns of `S_fd` the measured `deps / ds`
//! (elastic plus whatever plastic strain the probes made). With `--data`, the stiffness of that
//! LAMMPS packing's network (benchmark law, forces of one evaluation) is timed too.
//!
//! Monitoring, each timed `--repeats` times: building the particle and contact records of a
//! snapshot; publishing them on the snapshot topics of a fresh run id with no subscriber
//! (`publish`, what a `publish_snapshot` job does, and `publish_if_subscribed`, what a hold
//! point does); one refresh of the network diagnostics of `cell_state` (done every
//! `--diagnostics-every` periods by `dem-sim`) and one `cell_state` message (every period);
//! against `10` control periods of the engine. The last line of stdout is a JSON summary.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};
use clap::Parser;
use dem_analysis::{NetworkSnapshot, StiffnessOptions, stiffness};
use dem_sim::Engine;
use dem_sim::diagnostics::EquilibriumCriteria;
use dem_sim::probe::ProbeSpec;
use dem_sim::programme::{InProcess, LAB_CHECKPOINT, Lab};

#[derive(Parser)]
#[command(about = "Time the stiffness matrix against three finite-difference probes")]
struct Args {
    /// Lab checkpoint of an equilibrated investigation point.
    #[arg(long)]
    checkpoint: PathBuf,
    /// A LAMMPS packing whose network stiffness is timed as well.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Timed repetitions of each stiffness computation.
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Probe amplitude in units of P (the rose's level 1 is 2 sqrt(2) 1e-3).
    #[arg(long, default_value_t = 2.0 * std::f64::consts::SQRT_2 * 1e-3)]
    amplitude: f64,
    /// Ramp rate of the probes, P per t0.
    #[arg(long, default_value_t = 0.25)]
    ramp_rate: f64,
    /// Step budget of a probe.
    #[arg(long, default_value_t = 400_000)]
    max_steps: u64,
}

/// Seconds of each of `repeats` calls of `f`.
fn time_each(repeats: usize, mut f: impl FnMut() -> Result<()>) -> Result<Vec<f64>> {
    let mut times = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let start = Instant::now();
        f()?;
        times.push(start.elapsed().as_secs_f64());
    }
    Ok(times)
}

/// What the monitoring of `dem-sim` costs on `lab` (seconds, each as median/min/max).
fn monitoring(lab: &Lab, repeats: usize) -> Result<serde_json::Value> {
    use dem_bus::snapshot::{SnapshotPublishers, contact_records, particle_records};
    let mut lab = lab.clone();
    let mut records = time_each(repeats, || {
        std::hint::black_box((particle_records(&lab.sim), contact_records(&lab.sim)));
        Ok(())
    })?;
    let run = format!("elastic_cost_{}", std::process::id());
    let node = dem_bus::ports::node(&run)?;
    let start = Instant::now();
    let publishers = SnapshotPublishers::new(
        &node,
        &run,
        lab.sim.particles.len(),
        lab.sim.neighbors.contacts(),
    )?;
    let create = start.elapsed().as_secs_f64();
    ensure!(!publishers.has_subscribers(), "{run} has subscribers");
    let mut publish = time_each(repeats, || publishers.publish(&lab.sim).map(|_| ()))?;
    let mut skipped = time_each(repeats, || {
        ensure!(publishers.publish_if_subscribed(&lab.sim)?.is_none());
        Ok(())
    })?;
    let mut net = dem_bus::state::NetworkDiagnostics::default();
    let mut diagnostics = time_each(repeats, || {
        net = dem_bus::state::NetworkDiagnostics::measure(&mut lab)?;
        Ok(())
    })?;
    let stress = lab.stress()?;
    let mut cell_state = time_each(repeats, || {
        std::hint::black_box(dem_bus::state::cell_state(&lab, stress, &net)?);
        Ok(())
    })?;
    let mut periods = time_each(repeats, || {
        for _ in 0..10 {
            lab.control_step()?;
        }
        Ok(())
    })?;
    let summary = |x: &mut [f64]| {
        let [m, lo, hi] = spread(x);
        serde_json::json!({ "median": m, "min": lo, "max": hi })
    };
    let out = serde_json::json!({
        "snapshot_records": summary(&mut records),
        "snapshot_publishers_create": create,
        "snapshot_publish_no_subscriber": summary(&mut publish),
        "snapshot_publish_if_subscribed_none": summary(&mut skipped),
        "network_diagnostics": summary(&mut diagnostics),
        "cell_state": summary(&mut cell_state),
        "ten_periods": summary(&mut periods),
        "steps_per_period": lab.control_period,
    });
    eprintln!("monitoring: {out}");
    Ok(out)
}

/// Median, min and max of `x` (not empty).
fn spread(x: &mut [f64]) -> [f64; 3] {
    x.sort_by(f64::total_cmp);
    [x[x.len() / 2], x[0], x[x.len() - 1]]
}

/// The inverse of a 3x3 matrix (cofactors), `None` if it is singular.
fn inverse3(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let cof = |r: usize, c: usize| {
        let (r1, r2) = ((r + 1) % 3, (r + 2) % 3);
        let (c1, c2) = ((c + 1) % 3, (c + 2) % 3);
        m[r1][c1] * m[r2][c2] - m[r1][c2] * m[r2][c1]
    };
    let det: f64 = (0..3).map(|c| m[0][c] * cof(0, c)).sum();
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    Some(std::array::from_fn(|r| {
        std::array::from_fn(|c| cof(c, r) / det)
    }))
}

/// Seconds of each of `repeats` stiffness computations of `net`, and the last result.
fn time_stiffness(net: &NetworkSnapshot, repeats: usize) -> Result<(Vec<f64>, [[f64; 3]; 3])> {
    let mut times = Vec::with_capacity(repeats);
    let mut c = [[0.0; 3]; 3];
    for _ in 0..repeats {
        let start = Instant::now();
        let s = stiffness(net, &StiffnessOptions::default()).context("stiffness")?;
        times.push(start.elapsed().as_secs_f64());
        c = s.c;
    }
    Ok((times, c))
}

fn main() -> Result<()> {
    let args = Args::parse();
    ensure!(args.repeats >= 1, "--repeats must be at least 1");
    ensure!(
        args.amplitude.is_finite() && args.amplitude > 0.0,
        "--amplitude must be positive"
    );
    ensure!(
        args.ramp_rate.is_finite() && args.ramp_rate > 0.0,
        "--ramp-rate must be positive"
    );
    let lab: Lab = dem_sim::checkpoint::load(&args.checkpoint, LAB_CHECKPOINT)
        .with_context(|| format!("loading {}", args.checkpoint.display()))?;
    let p = lab.scale.pressure;
    let net = dem_bus::snapshot::network_snapshot(&lab.sim);
    let (mut t_point, c) = time_stiffness(&net, args.repeats)?;
    eprintln!(
        "stiffness of the point's network ({} disks, {} contacts): {:?} s",
        net.particles.len(),
        net.contacts.len(),
        t_point
    );
    let dense = match &args.data {
        Some(path) => {
            let packing = dem_sim::lammps::read(path, dem_sim::lammps::MassConvention::LammpsFile)
                .with_context(|| format!("loading {}", path.display()))?;
            let mut state = packing.benchmark_state(5e-4)?;
            Engine::new().ensure_ready(&mut state)?;
            let net = dem_bus::snapshot::network_snapshot(&state);
            let (times, _) = time_stiffness(&net, args.repeats)?;
            eprintln!(
                "stiffness of {} ({} contacts): {times:?} s",
                path.display(),
                net.contacts.len()
            );
            Some((times, net.contacts.len()))
        }
        None => None,
    };
    let monitoring = monitoring(&lab, args.repeats)?;
    let ds = args.amplitude * p;
    let mut compliance = [[0.0; 3]; 3];
    let mut probes = Vec::new();
    for k in 0..3 {
        let mut probe_lab = lab.clone();
        let mut dsigma = [0.0; 3];
        dsigma[k] = ds;
        let spec = ProbeSpec {
            dsigma,
            ramp_time: args.amplitude / args.ramp_rate,
            criteria: EquilibriumCriteria::default(),
            max_steps: args.max_steps,
            check_every: 200,
            min_steps: 0,
            integral_factor: 1.0,
        };
        let mut ctl = InProcess(probe_lab.servo.clone());
        let start = Instant::now();
        let out = probe_lab.probe_with(&mut ctl, &spec)?;
        let seconds = start.elapsed().as_secs_f64();
        if !out.converged {
            bail!("probe {k} did not converge in {} steps", out.steps);
        }
        for (row, deps) in compliance.iter_mut().zip(out.deps) {
            row[k] = deps / ds;
        }
        eprintln!(
            "probe ds{} = {ds:e}: {} steps, {seconds:.3} s, deps {:?}",
            ["11", "22", "12"][k],
            out.steps,
            out.deps
        );
        probes.push((out.steps, seconds));
    }
    let c_fd = inverse3(&compliance).context("the probes' compliance is singular")?;
    let steps: u64 = probes.iter().map(|p| p.0).sum();
    let probe_seconds: f64 = probes.iter().map(|p| p.1).sum();
    let [median, min, max] = spread(&mut t_point);
    eprintln!("C (stiffness matrix) = {c:?}");
    eprintln!("C (3 probes)         = {c_fd:?}");
    eprintln!(
        "stiffness {median:.4} s (min {min:.4}, max {max:.4}); 3 probes {steps} steps, {probe_seconds:.3} s: ratio {:.1}",
        probe_seconds / median
    );
    let summary = serde_json::json!({
        "particles": lab.sim.particles.len(),
        "stiffness_seconds": { "median": median, "min": min, "max": max },
        "dense_stiffness_seconds": dense.map(|(mut t, contacts)| {
            let [m, lo, hi] = spread(&mut t);
            serde_json::json!({ "median": m, "min": lo, "max": hi, "contacts": contacts })
        }),
        "probe_steps": probes.iter().map(|p| p.0).collect::<Vec<_>>(),
        "probe_seconds": probes.iter().map(|p| p.1).collect::<Vec<_>>(),
        "probes_total_seconds": probe_seconds,
        "c_stiffness": c,
        "c_probes": c_fd,
        "monitoring": monitoring,
    });
    println!("{summary}");
    Ok(())
}
