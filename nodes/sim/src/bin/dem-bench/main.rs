//! `dem-bench`: throughput of [`Engine::step`] on a packing read from a LAMMPS data file.
//!
//! Loads the packing (optionally tiled `K x K` periodically), numbers its disks in space
//! order (`--order space`, the default, [`dem_sim::space_order`]; `--order file` keeps the
//! atom-id order), builds the paper's contact law
//! with the given stiffnesses, warms up untimed, then times `--steps` steps in a rayon pool of
//! `--threads` threads (the engine's persistent team, or the pool itself with
//! `--parallel rayon`), at rest (`L = 0`) or under a constant axial strain rate (`--deform`).
//! Human-readable lines go to stderr; the last line of stdout is one JSON object:
//! `{"particles", "steps", "threads", "seconds", "particle_steps_per_s", "cpu_seconds",
//! "cpu_particle_steps_per_s", "contacts_per_particle", ..., "digest"}`. `cpu_seconds` is the
//! on-CPU time of the thread that ran the timed loop (Linux `schedstat`; `null` elsewhere):
//! on a shared machine it leaves out the time the thread waited for a core, and with one
//! thread it is the whole work. `digest` is that of the final state, for bit-identity checks
//! between builds.
//!
//! `--forces-only` times the contact-force stage alone on the packing as read (no warm-up
//! steps): `--steps` evaluations of [`dem_sim::forces::contact_forces_accumulate`] over the
//! whole Verlet list, on one thread, with the positions and velocities frozen. Every law then
//! sees the same pairs and contacts, so laws that differ only in what they model (`--mu 0`,
//! `--zeta 0`) are compared on identical geometry.
//!
//! `--pair-loop scalar|avx2` picks the implementation of the pair loop that
//! `--forces-only` times (default: the fastest the CPU runs; all give the same bits).
//!
//! `--paired-blocks K` times `--threads` threads against 1 thread in one process, alternating
//! blocks of K steps between two copies of the state, so that a shared machine's slow and fast
//! phases hit both alike; it prints the speed-up and fails if the copies end with different
//! bits. With `--against-force-blocks B` the reference copy runs on `--threads` threads too,
//! with B force blocks instead of `--force-blocks` (an A/B of the block count; the bits
//! differ).
//!
//! `--paired-blocks B --against-replicate K` times the packing tiled `K x K` against the
//! packing itself (both on `--threads` threads), alternating B steps of the tiled copy with
//! `K^2 B` steps of the other, and prints each one's cost per particle-step and their ratio.
//! Give blocks of several hundred steps: on the machine of BENCHMARKS.md the tiled copy, which
//! streams from the L3, ran 1.6-1.7x slower per particle-step with blocks of 5-20 steps and
//! 1.4-1.5x with 400-1000, as if the memory system took a good part of a second to come back
//! up to speed after each stretch of the small packing's work.
//!
//! `--independent-blocks K` runs `--threads` independent 1-thread engines at once in one
//! process (each its own thread and copy of the state) against one of them alone, in
//! alternating blocks of K steps: the speed-up they reach shares nothing and never waits, the
//! ceiling of a `--threads` engine on this machine for the engine's own mix of work.
//!
//! `--calibrate-parallel` instead times a trivially parallel compute loop (a sum of square
//! roots) on 1 thread and on `--threads` threads (all cores if `--threads 1`) and prints the
//! speed-up, the ceiling against which the engine's own parallel speed-up can be judged. With
//! `--calibrate-lockstep US` it also times that loop in lock step: steps of `US` microseconds
//! of 1-thread work, each one job of a team, as the engine's sweep runs.
//! `--paired-blocks K --calibrate-in-run` times that loop and a second one (chains of 256-bit
//! fused multiply-adds) in slices between the engine's blocks, in the same minutes, and
//! prints the engine's speed-up as a share of each loop's (`share_of_sqrt`, `share_of_fma`).
//! `--independent-blocks K --calibrate-in-run` does the same after every round of the
//! independent engines' blocks, and prints their combined and lock-step speed-ups as shares of
//! each loop's (`combined_share_of_sqrt`, `lockstep_share_of_sqrt`, ...): how close to the
//! loops the engine's kernel itself can come on this machine, with nothing shared.
//!
//! The binary allocates through [`dem_sim::huge_pages::HugePages`]: arrays of 1 MiB or more
//! lie on transparent huge pages. `--no-huge-pages` turns the advice off (the `huge_pages`
//! field of the JSON says which), to compare the two with one binary; the bits are the same.

mod parallel_loops;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};
use clap::Parser;
use dem_sim::forces::{Accumulated, Body, ForceInputs, PairLoop, contact_forces_accumulate_with};
use dem_sim::lammps::{self, MassConvention};
use dem_sim::{Cell, ContactLaw, DampingModel, Engine, Mat2, Particles, SimState};

/// Large arrays on huge pages ([`dem_sim::huge_pages`]).
#[global_allocator]
static ALLOC: dem_sim::huge_pages::HugePages = dem_sim::huge_pages::HugePages;

#[derive(Parser)]
#[command(about = "Time Engine::step on a LAMMPS packing (JSON summary on stdout)")]
struct Args {
    /// LAMMPS data file (atom_style sphere, 2D), e.g. ../shared/bench/dense5600.data.
    #[arg(long, required_unless_present = "calibrate_parallel")]
    data: Option<PathBuf>,
    /// Timed steps.
    #[arg(long, default_value_t = 2000)]
    steps: u64,
    /// Steps per `Engine::run` call (a control period at one velocity gradient; the step's
    /// passes are then fused across steps); 1: every step is one `Engine::step` call.
    #[arg(long, default_value_t = 1)]
    run_steps: u64,
    /// Time --threads threads against 1 thread in the same process, alternating blocks of this
    /// many steps between two copies of the state (0: off). Slow and fast phases of a shared
    /// machine then hit both alike; prints the speed-up and checks that both copies end with
    /// the same bits.
    #[arg(long, default_value_t = 0)]
    paired_blocks: u64,
    /// Untimed warm-up steps before the timed ones.
    #[arg(long, default_value_t = 100)]
    warmup: u64,
    /// Threads of the step's passes (the engine's team, or the rayon pool with
    /// `--parallel rayon`).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// How the step's passes run on --threads threads: `team` (a persistent team kept
    /// spinning between the passes, `Engine::use_team`) or `rayon` (the pool).
    #[arg(long, default_value = "team", value_parser = ["team", "rayon"])]
    parallel: String,
    /// Blocks of the force pass (default: the engine's, `dem_sim::force_blocks::FORCE_BLOCKS`).
    /// Part of the arithmetic: a different count gives different last bits.
    #[arg(long)]
    force_blocks: Option<usize>,
    /// With --paired-blocks: time --threads threads on a copy of the state with this many
    /// force blocks against --threads threads with --force-blocks, instead of against 1
    /// thread (the digests then differ, and are not compared).
    #[arg(long, requires = "paired_blocks")]
    against_force_blocks: Option<usize>,
    /// With `--parallel team`: bind the team's threads to cores (`Engine::use_pinned_team`;
    /// member `t` to core `t mod cores`, the stepping thread to the first core).
    #[arg(long)]
    pin: bool,
    /// Do not advise huge pages for large arrays (`dem_sim::huge_pages::set_advice`), to
    /// compare against the default, which does.
    #[arg(long)]
    no_huge_pages: bool,
    /// Run the pair loop and the per-disk passes with the portable scalar loops even where
    /// the CPU has vector units: `--pair-loop scalar` (the same bits).
    #[arg(long, conflicts_with = "pair_loop")]
    scalar_only: bool,
    /// Numbering of the disks: `space` (renumbered strip by strip after any tiling,
    /// `dem_sim::space_order`, as LAMMPS sorts its atoms) or `file` (in atom-id order, tiles
    /// one after the other). Part of the arithmetic (the last bits differ); it decides how
    /// much of their data the threads of a team share.
    #[arg(long, default_value = "space", value_parser = ["space", "file"])]
    order: String,
    /// Tile the packing K x K periodically (N -> K^2 N).
    #[arg(long, default_value_t = 1)]
    replicate: usize,
    /// Normal stiffness K_N.
    #[arg(long, default_value_t = 1e4)]
    kn: f64,
    /// Tangential stiffness K_T.
    #[arg(long, default_value_t = 1e4)]
    kt: f64,
    /// Friction coefficient.
    #[arg(long, default_value_t = 0.3)]
    mu: f64,
    /// Damping ratio zeta (global dashpot, mass of a disk of the mean diameter).
    #[arg(long, default_value_t = 0.9)]
    zeta: f64,
    /// Time step.
    #[arg(long, default_value_t = 5e-4)]
    dt: f64,
    /// Verlet skin (length).
    #[arg(long, default_value_t = 0.1)]
    skin: f64,
    /// Deform the cell at a constant axial strain rate: L = diag(0, -rate).
    #[arg(long)]
    deform: bool,
    /// Axial strain rate of --deform (1/time, compression positive).
    #[arg(long, default_value_t = 1e-4)]
    rate: f64,
    /// Time the contact-force stage alone on the frozen packing as read, without warm-up
    /// (one thread; see the module documentation).
    #[arg(long)]
    forces_only: bool,
    /// Code of the pair loop and the fused pass (`Engine::loops`; all give the same bits):
    /// scalar, avx2 or avx512vl (the AVX2 code compiled with AVX-512VL's 32 registers);
    /// default: the fastest the CPU runs. One the CPU lacks is an error.
    #[arg(long, value_parser = parse_pair_loop)]
    pair_loop: Option<PairLoop>,
    /// With --paired-blocks: time --threads threads with --pair-loop against --threads threads
    /// with this pair loop, on a copy of the state (the digests must agree), instead of
    /// against 1 thread.
    #[arg(long, requires = "paired_blocks", value_parser = parse_pair_loop)]
    against_pair_loop: Option<PairLoop>,
    /// How the inner steps of `Engine::run` run (`Engine::sweep`; all give the same bits):
    /// `auto` (one sweep over the force blocks on one thread, and on a team when the disks
    /// are numbered in space order; two passes otherwise), `sweep` (the sweep on a team too)
    /// or `two-passes`.
    #[arg(long, default_value = "auto", value_parser = ["auto", "sweep", "two-passes"])]
    inner_steps: String,
    /// With --paired-blocks: time --threads threads with --inner-steps against --threads
    /// threads with these inner steps (auto, sweep or two-passes), on a copy of the state
    /// (the digests must agree), instead of against 1 thread.
    #[arg(long, requires = "paired_blocks", value_parser = ["auto", "sweep", "two-passes"])]
    against_inner_steps: Option<String>,
    /// With --paired-blocks B: time the packing tiled K x K (on top of --replicate) against the
    /// packing itself, both on --threads threads, alternating B steps of the tiled copy with
    /// K^2 B steps of the other (the same particle-steps, so that both meet the same phases of
    /// a shared machine); prints each one's cost per particle-step and their ratio, the
    /// measure of how the cost grows with the packing.
    #[arg(long, requires = "paired_blocks", value_name = "K")]
    against_replicate: Option<usize>,
    /// Time --threads independent 1-thread engines running at once, each on its own thread
    /// and copy of the state, against one of them alone, alternating blocks of this many
    /// steps (0: off): the in-process ceiling of a 2-thread engine on this machine (nothing
    /// shared, no synchronisation).
    #[arg(long, default_value_t = 0)]
    independent_blocks: u64,
    /// With --paired-blocks (against 1 thread) or --independent-blocks: after every pair of
    /// blocks (every round of blocks), also time a slice of each trivially parallel loop (a sum
    /// of square roots, chains of fused multiply-adds) on 1 and on --threads threads, each
    /// slice about as long as a 1-thread block; prints the loops' speed-ups over the same
    /// minutes, and the engine's (the independent engines') as a share of each.
    #[arg(long)]
    calibrate_in_run: bool,
    /// Instead of the engine, time a trivially parallel loop on 1 and on --threads threads.
    #[arg(long)]
    calibrate_parallel: bool,
    /// Elements of the --calibrate-parallel loop.
    #[arg(long, default_value_t = 100_000_000)]
    calibrate_elements: u64,
    /// With --calibrate-parallel: also time the sum of square roots in lock step, as a
    /// time-stepping engine runs: steps of this many microseconds of work on 1 thread (120 is
    /// dense5600's sweep), each step one job of --lockstep-parts parts on a team of --threads
    /// (pinned with --pin), against the same steps on 1 thread, alternating blocks of 200
    /// steps for about 2 s of 1-thread work; prints its speed-up and its share of the free
    /// loop's: the ceiling of an engine that synchronises its threads every step.
    #[arg(long, requires = "calibrate_parallel", value_name = "MICROSECONDS")]
    calibrate_lockstep: Option<f64>,
    /// Parts of each step of --calibrate-lockstep.
    #[arg(long, default_value_t = 16, requires = "calibrate_lockstep")]
    lockstep_parts: usize,
}

/// `Engine::sweep` of an `--inner-steps` value (one of the values clap allows).
fn inner_steps(value: &str) -> Option<bool> {
    match value {
        "sweep" => Some(true),
        "two-passes" => Some(false),
        _ => None,
    }
}

/// Gives `engine` the team of `--parallel team` (bound to cores with `--pin`).
fn give_team(args: &Args, engine: &mut Engine) -> Result<()> {
    engine.loops = Some(pair_loop(args)?);
    engine.sweep = inner_steps(&args.inner_steps);
    ensure!(
        !args.pin || args.parallel == "team",
        "--pin binds the threads of a team: it needs --parallel team"
    );
    if args.parallel == "team" {
        if args.pin {
            engine.use_pinned_team(args.threads)?;
        } else {
            engine.use_team(args.threads)?;
        }
    }
    Ok(())
}

/// `--paired-blocks`: --threads threads (team or pool) against 1 thread, alternating.
fn paired(args: &Args, mut many: SimState, l: &Mat2) -> Result<()> {
    let against_other = args.against_force_blocks.is_some()
        || args.against_pair_loop.is_some()
        || args.against_inner_steps.is_some();
    ensure!(
        args.threads > 1 || against_other,
        "--paired-blocks needs --threads 2 or more (or --against-force-blocks, --against-pair-loop, --against-inner-steps)"
    );
    ensure!(
        !args.forces_only,
        "--paired-blocks times whole steps, not --forces-only"
    );
    let n = many.particles.len();
    let mut one = many.clone();
    // the reference copy: 1 thread, or --threads threads with --against-force-blocks blocks
    let reference_threads = if let Some(b) = args.against_force_blocks {
        one.neighbors
            .set_force_blocks_count(b)
            .context("--against-force-blocks")?;
        args.threads
    } else if args.against_pair_loop.is_some() || args.against_inner_steps.is_some() {
        args.threads
    } else {
        1
    };
    let (pool_n, pool_1) = (pool(args.threads)?, pool(reference_threads)?);
    let (mut engine_n, mut engine_1) = (Engine::new(), Engine::new());
    give_team(args, &mut engine_n)?;
    if reference_threads > 1 {
        give_team(args, &mut engine_1)?;
    } else {
        engine_1.loops = Some(pair_loop(args)?);
        engine_1.sweep = inner_steps(&args.inner_steps);
    }
    if let Some(against) = &args.against_inner_steps {
        engine_1.sweep = inner_steps(against);
    }
    if let Some(against) = args.against_pair_loop {
        ensure!(
            against.is_available(),
            "--against-pair-loop {} is not available on this CPU",
            against.name()
        );
        engine_1.loops = Some(against);
    }
    let run = |pool: &rayon::ThreadPool, e: &mut Engine, s: &mut SimState, steps: u64| {
        pool.install(|| -> Result<f64> {
            let start = Instant::now();
            let mut left = steps;
            while left > 0 {
                let k = left.min(args.run_steps.max(1));
                if k == 1 {
                    e.step(s, l)?;
                } else {
                    e.run(s, l, k)?;
                }
                left -= k;
            }
            Ok(start.elapsed().as_secs_f64())
        })
    };
    ensure!(
        !args.calibrate_in_run || reference_threads == 1,
        "--calibrate-in-run compares --threads threads with 1: not with --against-force-blocks, --against-pair-loop or --against-inner-steps"
    );
    run(&pool_n, &mut engine_n, &mut many, args.warmup)?;
    let warm_1 = run(&pool_1, &mut engine_1, &mut one, args.warmup)?;
    let per_step = if args.warmup > 0 {
        warm_1 / args.warmup as f64
    } else {
        1e-4
    };
    let mut in_run = if args.calibrate_in_run {
        Some(
            parallel_loops::InRun::new(args.threads, per_step * args.paired_blocks as f64)
                .context("sizing the slices of --calibrate-in-run")?,
        )
    } else {
        None
    };
    let (mut t_n, mut t_1) = (0.0, 0.0);
    let mut done = 0;
    while done < args.steps {
        let k = (args.steps - done).min(args.paired_blocks);
        t_n += run(&pool_n, &mut engine_n, &mut many, k)?;
        t_1 += run(&pool_1, &mut engine_1, &mut one, k)?;
        if let Some(c) = &mut in_run {
            c.take_slice()
                .context("timing a slice of --calibrate-in-run")?;
        }
        done += k;
    }
    let loops = in_run.map(|c| c.speedups()).unwrap_or_default();
    let speedup = t_1 / t_n;
    for (name, s) in &loops {
        eprintln!(
            "trivially parallel {name} loop in the same run: speed-up {s:.3}; the engine's is {:.3} of it",
            speedup / s
        );
    }
    let loops_json: Vec<String> = loops
        .iter()
        .map(|(name, s)| {
            format!(
                "\"{name}_speedup\":{},\"share_of_{name}\":{}",
                num(*s),
                num(speedup / s)
            )
        })
        .collect();
    let loops_json = if loops_json.is_empty() {
        String::new()
    } else {
        format!(",{}", loops_json.join(","))
    };
    let (digest_n, digest_1) = (
        dem_sim::checkpoint::digest(&many),
        dem_sim::checkpoint::digest(&one),
    );
    ensure!(
        digest_n == digest_1 || args.against_force_blocks.is_some(),
        "{} threads ({}) and {reference_threads} thread(s) ({}) ended with different states ({digest_n} against {digest_1})",
        args.threads,
        engine_n.loops_in_use().name(),
        engine_1.loops_in_use().name()
    );
    let work = n as f64 * args.steps as f64;
    let (blocks_n, blocks_1) = (
        many.neighbors.force_blocks_count(),
        one.neighbors.force_blocks_count(),
    );
    let (loops_n, loops_1) = (
        engine_n.loops_in_use().name(),
        engine_1.loops_in_use().name(),
    );
    eprintln!(
        "{} steps x {n} disks, alternating blocks of {}: {} threads ({}, {blocks_n} force blocks, {loops_n}) {:.4e}, reference {reference_threads} thread(s) ({blocks_1} force blocks, {loops_1}) {:.4e} particle-steps/s, speed-up {:.3}",
        args.steps,
        args.paired_blocks,
        args.threads,
        args.parallel,
        work / t_n,
        work / t_1,
        t_1 / t_n
    );
    println!(
        "{{\"particles\":{n},\"steps\":{},\"threads\":{},\"parallel\":\"{}\",\"pinned\":{},\"unbound_threads\":{},\"force_blocks\":{blocks_n},\"reference_threads\":{reference_threads},\"reference_force_blocks\":{blocks_1},\"pair_loop\":\"{loops_n}\",\"reference_pair_loop\":\"{loops_1}\",\"inner_steps\":\"{}\",\"reference_inner_steps\":\"{}\",\"paired_blocks\":{},\"run_steps\":{},\"particle_steps_per_s\":{},\"one_thread_particle_steps_per_s\":{},\"speedup\":{}{loops_json},\"digest\":\"{digest_n}\"}}",
        args.steps,
        args.threads,
        args.parallel,
        args.pin,
        engine_n.team().map_or(0, |t| t.unbound_threads()),
        args.inner_steps,
        args.against_inner_steps
            .as_deref()
            .unwrap_or(&args.inner_steps),
        args.paired_blocks,
        args.run_steps.max(1),
        num(work / t_n),
        num(work / t_1),
        num(speedup)
    );
    Ok(())
}

/// Steps `state` by `steps` with `engine` in control periods of `--run-steps`; returns seconds.
fn timed_run(args: &Args, e: &mut Engine, s: &mut SimState, l: &Mat2, steps: u64) -> Result<f64> {
    let start = Instant::now();
    let mut left = steps;
    while left > 0 {
        let k = left.min(args.run_steps.max(1));
        e.run(s, l, k)?;
        left -= k;
    }
    Ok(start.elapsed().as_secs_f64())
}

/// `--against-replicate K`: the packing tiled `K x K` against the packing itself, in
/// alternating blocks of the same particle-steps.
fn against_replicate(args: &Args, mut small: SimState, l: &Mat2, k: usize) -> Result<()> {
    ensure!(
        (2..=16).contains(&k),
        "--against-replicate must be between 2 and 16 (tiles per side), got {k}"
    );
    ensure!(
        args.paired_blocks > 0 && !args.forces_only,
        "--against-replicate times whole steps in blocks of --paired-blocks: give --paired-blocks, not --forces-only"
    );
    if args.paired_blocks < 200 {
        eprintln!(
            "note: blocks of {} steps of the tiled copy; on a machine like that of BENCHMARKS.md blocks under a few hundred steps make the tiled copy look slower than it runs on its own",
            args.paired_blocks
        );
    }
    let (particles, cell) = replicate(&small.particles, &small.cell, k)?;
    let particles = numbered(args, particles, &cell)?;
    let mut big = SimState::new(particles, cell, small.law, small.dt, args.skin)
        .context("building the tiled state")?;
    big.neighbors
        .set_force_blocks_count(small.neighbors.force_blocks_count())
        .context("the tiled state's force blocks")?;
    let (n, tiles) = (small.particles.len(), (k * k) as u64);
    let pool = pool(args.threads)?;
    let (mut engine_small, mut engine_big) = (Engine::new(), Engine::new());
    give_team(args, &mut engine_small)?;
    give_team(args, &mut engine_big)?;
    let run = |e: &mut Engine, s: &mut SimState, steps: u64| {
        pool.install(|| timed_run(args, e, s, l, steps))
    };
    run(&mut engine_small, &mut small, args.warmup * tiles)?;
    run(&mut engine_big, &mut big, args.warmup)?;
    let (mut t_small, mut t_big, mut done) = (0.0, 0.0, 0);
    let mut per_round = Vec::new();
    while done < args.steps {
        let b = (args.steps - done).min(args.paired_blocks);
        let tb = run(&mut engine_big, &mut big, b)?;
        let ts = run(&mut engine_small, &mut small, b * tiles)?;
        (t_big, t_small) = (t_big + tb, t_small + ts);
        per_round.push(tb / ts);
        done += b;
    }
    per_round.sort_by(f64::total_cmp);
    let median = per_round[per_round.len() / 2];
    // both did N K^2 x --steps particle-steps
    let work = (n as u64 * tiles * args.steps) as f64;
    let (ns_small, ns_big) = (1e9 * t_small / work, 1e9 * t_big / work);
    eprintln!(
        "{n} disks against {} (tiled {k} x {k}), {} thread(s), blocks of {} steps of the tiled copy: {ns_small:.2} and {ns_big:.2} ns per particle-step, ratio {:.3} (median of {} rounds {median:.3})",
        n as u64 * tiles,
        args.threads,
        args.paired_blocks,
        ns_big / ns_small,
        per_round.len()
    );
    println!(
        "{{\"particles\":{n},\"tiled_particles\":{},\"tiles_per_side\":{k},\"threads\":{},\"steps_of_the_tiled\":{},\"paired_blocks\":{},\"run_steps\":{},\"ns_per_particle_step\":{},\"tiled_ns_per_particle_step\":{},\"cost_ratio\":{},\"median_round_ratio\":{},\"huge_pages\":{}}}",
        n as u64 * tiles,
        args.threads,
        args.steps,
        args.paired_blocks,
        args.run_steps.max(1),
        num(ns_small),
        num(ns_big),
        num(ns_big / ns_small),
        num(median),
        dem_sim::huge_pages::advice()
    );
    Ok(())
}

/// `--independent-blocks`: --threads independent 1-thread engines at once against one alone.
/// The threads take turns at running a block alone while the others wait, then all run a
/// block together. Prints
/// the combined speed-up `sum_t T_alone / T_t` (what perfectly balanced threads could reach)
/// and the lock-step one `N T_alone / T_slowest` (what an even, static split reaches).
fn independent(args: &Args, state: &SimState, l: &Mat2) -> Result<()> {
    let threads = args.threads;
    ensure!(
        threads > 1,
        "--independent-blocks needs --threads 2 or more"
    );
    ensure!(
        !args.forces_only && args.paired_blocks == 0,
        "--independent-blocks times whole steps on its own: not with --forces-only or --paired-blocks"
    );
    let n = state.particles.len();
    let blocks = args.steps.div_ceil(args.independent_blocks);
    let barrier = std::sync::Barrier::new(threads);
    // per thread: (steps and seconds alone, seconds together, per-block together times, the
    // loops' speed-ups of --calibrate-in-run, timed by thread 0)
    type Times = ((u64, f64), f64, Vec<f64>, Vec<(&'static str, f64)>);
    let results: Vec<Result<Times>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let (barrier, mut s) = (&barrier, state.clone());
                scope.spawn(move || -> Result<Times> {
                    let own = pool(1)?;
                    own.install(|| {
                        let mut e = Engine::new();
                        e.loops = Some(pair_loop(args)?);
                        e.sweep = inner_steps(&args.inner_steps);
                        let warm = timed_run(args, &mut e, &mut s, l, args.warmup)?;
                        let per_step = if args.warmup > 0 {
                            warm / args.warmup as f64
                        } else {
                            1e-4
                        };
                        // the loops' slices, between the blocks, as long as a block alone
                        let mut in_run = if args.calibrate_in_run && t == 0 {
                            Some(
                                parallel_loops::InRun::new(
                                    threads,
                                    per_step * args.independent_blocks as f64,
                                )
                                .context("sizing the slices of --calibrate-in-run")?,
                            )
                        } else {
                            None
                        };
                        let (mut alone, mut together) = ((0, 0.0), 0.0);
                        let mut per_block = Vec::new();
                        let mut slice_error = None;
                        for b in 0..blocks {
                            let k = (args.steps - b * args.independent_blocks)
                                .min(args.independent_blocks);
                            barrier.wait();
                            // the threads take turns at the block alone: every core's speed
                            // enters the 1-thread reference
                            if t as u64 == b % threads as u64 {
                                alone.0 += k;
                                alone.1 += timed_run(args, &mut e, &mut s, l, k)?;
                            }
                            barrier.wait();
                            let dt = timed_run(args, &mut e, &mut s, l, k)?;
                            together += dt;
                            per_block.push(dt);
                            barrier.wait();
                            // a failed slice ends the loops' timing, not the rounds: the
                            // other engines wait for this one at the next block's barrier
                            if let Some(Err(e)) = in_run.as_mut().map(|c| c.take_slice()) {
                                in_run = None;
                                slice_error.get_or_insert(e);
                            }
                        }
                        if let Some(e) = slice_error {
                            return Err(e).context("timing a slice of --calibrate-in-run");
                        }
                        let loops = in_run.map(|c| c.speedups()).unwrap_or_default();
                        Ok((alone, together, per_block, loops))
                    })
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| bail!("an engine thread panicked"))
            })
            .collect()
    });
    let results = results.into_iter().collect::<Result<Vec<_>>>()?;
    let (alone_steps, alone_seconds) = results
        .iter()
        .fold((0, 0.0), |a, r| (a.0 + r.0.0, a.1 + r.0.1));
    // seconds one engine alone takes for --steps steps
    let alone = alone_seconds * args.steps as f64 / alone_steps.max(1) as f64;
    let combined: f64 = results.iter().map(|r| alone / r.1).sum();
    let slowest: f64 = (0..blocks as usize)
        .map(|b| results.iter().map(|r| r.2[b]).fold(0.0, f64::max))
        .sum();
    let lockstep = threads as f64 * alone / slowest;
    let loops: Vec<(&str, f64)> = results.iter().flat_map(|r| r.3.clone()).collect();
    for (name, s) in &loops {
        eprintln!(
            "trivially parallel {name} loop in the same run: speed-up {s:.3}; the engines' combined speed-up is {:.3} of it, their lock-step one {:.3}",
            combined / s,
            lockstep / s
        );
    }
    let loops_json: String = loops
        .iter()
        .map(|(name, s)| {
            format!(
                ",\"{name}_speedup\":{},\"combined_share_of_{name}\":{},\"lockstep_share_of_{name}\":{}",
                num(*s),
                num(combined / s),
                num(lockstep / s)
            )
        })
        .collect();
    let work = n as f64 * args.steps as f64;
    let rates: Vec<f64> = results.iter().map(|r| work / r.1).collect();
    eprintln!(
        "{} steps x {n} disks, blocks of {}: 1 engine alone {:.4e} particle-steps/s; {threads} at once {}; combined speed-up {combined:.3}, lock-step {lockstep:.3}",
        args.steps,
        args.independent_blocks,
        work / alone,
        rates
            .iter()
            .map(|r| format!("{r:.4e}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "{{\"particles\":{n},\"steps\":{},\"threads\":{threads},\"independent_blocks\":{},\"run_steps\":{},\"alone_particle_steps_per_s\":{},\"together_particle_steps_per_s\":[{}],\"combined_speedup\":{},\"lockstep_speedup\":{}{loops_json}}}",
        args.steps,
        args.independent_blocks,
        args.run_steps.max(1),
        num(work / alone),
        rates.iter().map(|r| num(*r)).collect::<Vec<_>>().join(","),
        num(combined),
        num(lockstep)
    );
    Ok(())
}

/// The `--pair-loop` names.
fn parse_pair_loop(name: &str) -> Result<PairLoop, String> {
    match name {
        "scalar" => Ok(PairLoop::Scalar),
        "avx2" => Ok(PairLoop::BatchedAvx2),
        "avx512vl" => Ok(PairLoop::BatchedAvx512Vl),
        other => Err(format!(
            "unknown pair loop {other:?} (scalar, avx2, avx512vl)"
        )),
    }
}

/// The pair loop of `--pair-loop` / `--scalar-only` (default: the fastest the CPU runs); an
/// error if the CPU lacks it.
fn pair_loop(args: &Args) -> Result<PairLoop> {
    let which = if args.scalar_only {
        PairLoop::Scalar
    } else {
        args.pair_loop.unwrap_or_else(PairLoop::fastest)
    };
    ensure!(
        which.is_available(),
        "--pair-loop {} is not available on this CPU (the fastest it runs: {})",
        which.name(),
        PairLoop::fastest().name()
    );
    Ok(which)
}

/// A JSON number (`null` for non-finite values).
fn num(x: f64) -> String {
    serde_json::Value::from(x).to_string()
}

fn pool(threads: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .with_context(|| format!("starting a pool of {threads} threads"))
}

/// Tiles a packing `k x k` times ([`dem_sim::tiling::tile`]: `s' = (s + (a, b)) / k`,
/// `H' = k H`, same radii, masses, velocities and spins).
fn replicate(particles: &Particles, cell: &Cell, k: usize) -> Result<(Particles, Cell)> {
    dem_sim::tiling::tile(particles, cell, k).context("--replicate")
}

/// The disks as `--order` numbers them.
fn numbered(args: &Args, particles: Particles, cell: &Cell) -> Result<Particles> {
    if args.order == "file" {
        return Ok(particles);
    }
    let order = dem_sim::space_order::default_strip_order(&particles, cell)
        .context("numbering the disks in space order")?;
    particles
        .renumbered(&order)
        .context("numbering the disks in space order")
}

fn load(args: &Args, path: &Path) -> Result<SimState> {
    let packing = lammps::read(path, MassConvention::LammpsFile)
        .with_context(|| format!("loading {}", path.display()))?;
    let (particles, cell) = replicate(&packing.particles, &packing.cell, args.replicate)?;
    let particles = numbered(args, particles, &cell)?;
    ensure!(!particles.is_empty(), "{} holds no disks", path.display());
    let d = particles.mean_diameter();
    let law = ContactLaw {
        kn: args.kn,
        kt: args.kt,
        mu: args.mu,
        zeta: args.zeta,
        typical_mass: std::f64::consts::PI * d * d / 4.0,
        damping: DampingModel::Global,
    };
    let m_min = particles.min_mass();
    let c = args.dt / (m_min / law.kn).sqrt();
    let est = dem_sim::stability::estimate(&law, m_min);
    let (lx, ly) = cell.heights();
    eprintln!(
        "packing: {} disks (replicated {k} x {k}, numbered in {} order), cell {lx:.3} x {ly:.3}, mean diameter {d:.4}, packing fraction {:.4}",
        particles.len(),
        args.order,
        particles.solid_area() / cell.area(),
        k = args.replicate,
    );
    eprintln!(
        "law: kn {:e}, kt {:e}, mu {}, zeta {}, typical mass {:.4}, alpha_N {:.4}",
        law.kn,
        law.kt,
        law.mu,
        law.zeta,
        law.typical_mass,
        law.alpha_global()
    );
    eprintln!(
        "time step: dt {:e} = c sqrt(m_min/kn) with c = {c:.4} (m_min {m_min:.4}); stability estimate c_limit {:.4} (tangential {:.4}, normal {:.4})",
        args.dt, est.c_limit, est.c_tangential, est.c_normal
    );
    if c > est.c_limit {
        eprintln!("warning: c is above the estimated stability limit");
    }
    SimState::new(particles, cell, law, args.dt, args.skin).context("building the state")
}

fn bench(args: &Args, path: &Path) -> Result<()> {
    ensure!(args.steps > 0, "--steps must be positive");
    ensure!(args.threads > 0, "--threads must be positive");
    ensure!(
        !args.calibrate_in_run || args.paired_blocks > 0 || args.independent_blocks > 0,
        "--calibrate-in-run times its loops between the blocks of --paired-blocks or --independent-blocks: give one of them"
    );
    let mut state = load(args, path)?;
    if let Some(b) = args.force_blocks {
        state
            .neighbors
            .set_force_blocks_count(b)
            .context("--force-blocks")?;
    }
    let n = state.particles.len();
    let l = if args.deform {
        ensure!(args.rate.is_finite(), "--rate must be finite");
        Mat2::new(0.0, 0.0, 0.0, -args.rate)
    } else {
        Mat2::zeros()
    };
    if let Some(k) = args.against_replicate {
        return against_replicate(args, state, &l, k);
    }
    if args.paired_blocks > 0 {
        return paired(args, state, &l);
    }
    if args.independent_blocks > 0 {
        return independent(args, &state, &l);
    }
    let pool = pool(args.threads)?;
    let mut engine = Engine::new();
    give_team(args, &mut engine)?;
    let (seconds, rebuilds, cpu) = pool.install(|| -> Result<(f64, u64, Option<f64>)> {
        engine.ensure_ready(&mut state)?;
        if args.forces_only {
            let cpu0 = thread_cpu_seconds();
            let which = pair_loop(args)?;
            let seconds = forces_only(&mut state, args.steps, which);
            return Ok((seconds, 0, cpu_since(cpu0)));
        }
        for _ in 0..args.warmup {
            engine.step(&mut state, &l)?;
        }
        if args.run_steps > 1 {
            let sweeps = engine.sweeps_inner_steps(&mut state);
            eprintln!(
                "inner steps of each run: {}",
                if sweeps {
                    "one sweep over the force blocks"
                } else {
                    "two passes (force blocks, then disks)"
                }
            );
        }
        let cpu0 = thread_cpu_seconds();
        let rebuilds0 = engine.rebuilds;
        let start = Instant::now();
        if args.run_steps <= 1 {
            for _ in 0..args.steps {
                engine.step(&mut state, &l)?;
            }
        } else {
            let mut left = args.steps;
            while left > 0 {
                let k = left.min(args.run_steps);
                engine.run(&mut state, &l, k)?;
                left -= k;
            }
        }
        let seconds = start.elapsed().as_secs_f64();
        Ok((seconds, engine.rebuilds - rebuilds0, cpu_since(cpu0)))
    })?;
    let rate = (n as f64 * args.steps as f64) / seconds;
    let cpu_rate = cpu.map(|c| (n as f64 * args.steps as f64) / c);
    let contacts = state.neighbors.contacts() as f64 / n as f64;
    let pairs = state.neighbors.pairs.len() as f64 / n as f64;
    eprintln!(
        "{} {} x {n} disks on {} thread(s){}: {seconds:.3} s, {rate:.4e} particle-steps/s, {:.1} ns per particle-step",
        args.steps,
        if args.forces_only {
            "force-stage evaluations (frozen configuration)"
        } else {
            "steps"
        },
        args.threads,
        if args.deform {
            format!(" (deforming, rate {:e})", args.rate)
        } else {
            String::new()
        },
        1e9 / rate
    );
    eprintln!(
        "{rebuilds} neighbour-list rebuilds (every {:.1} steps); {contacts:.3} contacts and {pairs:.3} candidate pairs per disk",
        args.steps as f64 / rebuilds.max(1) as f64
    );
    println!(
        "{{\"particles\":{n},\"steps\":{},\"threads\":{},\"parallel\":\"{}\",\"pinned\":{},\"unbound_threads\":{},\"force_blocks\":{},\"seconds\":{},\"particle_steps_per_s\":{},\"cpu_seconds\":{},\"cpu_particle_steps_per_s\":{},\"contacts_per_particle\":{},\"rebuilds\":{rebuilds},\"run_steps\":{},\"deform\":{},\"pairs_per_particle\":{},\"forces_only\":{},\"pair_loop\":\"{}\",\"inner_steps\":\"{}\",\"mu\":{},\"zeta\":{},\"huge_pages\":{},\"order\":\"{}\",\"digest\":\"{}\"}}",
        args.steps,
        args.threads,
        args.parallel,
        args.pin,
        engine.team().map_or(0, |t| t.unbound_threads()),
        state.neighbors.force_blocks_count(),
        num(seconds),
        num(rate),
        cpu.map_or("null".to_string(), num),
        cpu_rate.map_or("null".to_string(), num),
        num(contacts),
        args.run_steps.max(1),
        args.deform,
        num(pairs),
        args.forces_only,
        pair_loop(args)?.name(),
        args.inner_steps,
        num(args.mu),
        num(args.zeta),
        dem_sim::huge_pages::advice(),
        args.order,
        dem_sim::checkpoint::digest(&state),
    );
    Ok(())
}

/// On-CPU time of the calling thread so far (seconds), from `/proc/thread-self/schedstat`
/// (Linux); `None` where that is not available.
fn thread_cpu_seconds() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: u64 = text.split_whitespace().next()?.parse().ok()?;
    Some(ns as f64 * 1e-9)
}

/// On-CPU seconds of the calling thread since `start` (see [`thread_cpu_seconds`]).
fn cpu_since(start: Option<f64>) -> Option<f64> {
    Some(thread_cpu_seconds()? - start?)
}

/// Seconds for `evaluations` passes of the contact-force stage over the whole Verlet list of
/// `state` with the pair loop `which`, positions and velocities frozen (the tangential history
/// still evolves).
fn forces_only(state: &mut SimState, evaluations: u64, which: PairLoop) -> f64 {
    let bodies = Body::collect(&state.particles, &state.cell.h);
    let mut acc = vec![Accumulated::default(); state.particles.len()];
    let SimState {
        particles,
        cell,
        law,
        neighbors,
        dt,
        ..
    } = state;
    let inputs = ForceInputs {
        law,
        bodies: &bodies,
        h: &cell.h,
        l: &cell.l,
        dt: *dt,
    };
    let start = Instant::now();
    for _ in 0..evaluations {
        std::hint::black_box(contact_forces_accumulate_with(
            which,
            &inputs,
            particles,
            &neighbors.pairs,
            &mut neighbors.ut,
            &mut neighbors.fnorm,
            &mut neighbors.ftan,
            &mut acc,
        ));
    }
    start.elapsed().as_secs_f64()
}

/// Seconds for one parallel sum of `sqrt(i)` over `0..elements` (best of 3) and the sum.
/// Best of 3 timings of `units` of `kernel` on `threads` threads, and its result.
fn best_of_three(kernel: parallel_loops::Kernel, threads: usize, units: u64) -> Result<(f64, f64)> {
    let mut best = (f64::INFINITY, 0.0);
    for _ in 0..3 {
        let (t, sum) = kernel
            .time(threads, units)
            .with_context(|| format!("timing the {} loop", kernel.name()))?;
        if t < best.0 {
            best = (t, sum);
        }
    }
    Ok(best)
}

fn calibrate(args: &Args) -> Result<()> {
    let threads = if args.threads > 1 {
        args.threads
    } else {
        std::thread::available_parallelism().map_or(2, |n| n.get())
    };
    if threads < 2 {
        bail!("--calibrate-parallel needs at least 2 threads (machine reports 1 core)");
    }
    let elements = args.calibrate_elements;
    ensure!(elements > 0, "--calibrate-elements must be positive");
    if let Some(step_us) = args.calibrate_lockstep {
        ensure!(
            step_us.is_finite() && (10.0..=100_000.0).contains(&step_us),
            "--calibrate-lockstep must be between 10 and 100000 microseconds (one step's work on 1 thread), got {step_us}"
        );
        ensure!(
            (1..=4096).contains(&args.lockstep_parts),
            "--lockstep-parts must be between 1 and 4096, got {}",
            args.lockstep_parts
        );
    }
    let (t1, s1) = best_of_three(parallel_loops::Kernel::Sqrt, 1, elements)?;
    let (tn, sn) = best_of_three(parallel_loops::Kernel::Sqrt, threads, elements)?;
    let speedup = t1 / tn;
    eprintln!(
        "trivially parallel sqrt sum over {elements} elements: 1 thread {t1:.4} s, {threads} threads {tn:.4} s, speed-up {speedup:.3} (sums {s1:.6e}, {sn:.6e})"
    );
    let lockstep = match args.calibrate_lockstep {
        Some(step_us) => {
            let run = lockstep(args, threads, step_us)?;
            let lockstep_speedup = run.seconds_1 / run.seconds_n;
            format!(
                ",\"lockstep_step_us\":{},\"lockstep_parts\":{},\"lockstep_steps\":{},\"lockstep_seconds_1\":{},\"lockstep_seconds_n\":{},\"lockstep_speedup\":{},\"lockstep_share_of_free\":{}",
                num(step_us),
                args.lockstep_parts,
                run.steps,
                num(run.seconds_1),
                num(run.seconds_n),
                num(lockstep_speedup),
                num(lockstep_speedup / speedup)
            )
        }
        None => String::new(),
    };
    println!(
        "{{\"calibrate\":\"sqrt_sum\",\"elements\":{elements},\"threads\":{threads},\"seconds_1\":{},\"seconds_n\":{},\"speedup\":{}{lockstep}}}",
        num(t1),
        num(tn),
        num(speedup)
    );
    Ok(())
}

/// What `--calibrate-lockstep` timed: the steps each side ran, and its seconds on 1 thread
/// and on the team.
struct LockstepRun {
    steps: u64,
    seconds_1: f64,
    seconds_n: f64,
}

/// `--calibrate-lockstep`: the sum of square roots in steps of `step_us` microseconds of
/// 1-thread work, on a team of `threads` and on 1 thread in alternating blocks of 200 steps.
fn lockstep(args: &Args, threads: usize, step_us: f64) -> Result<LockstepRun> {
    let kernel = parallel_loops::Kernel::Sqrt;
    let units = kernel
        .units_for(step_us * 1e-6)
        .context("sizing the steps of --calibrate-lockstep")?;
    let team = if args.pin {
        dem_sim::team::Team::pinned(threads)
    } else {
        dem_sim::team::Team::new(threads)
    }
    .context("starting the team of --calibrate-lockstep")?;
    const BLOCK: u64 = 200;
    let steps = ((2.0 / (step_us * 1e-6)) as u64).div_ceil(BLOCK).max(1) * BLOCK;
    let shape = parallel_loops::LockstepShape {
        parts: args.lockstep_parts,
        units,
        steps: BLOCK,
    };
    // a first block of each, untimed: the team's threads spinning, the cores awake
    parallel_loops::lockstep_time(kernel, Some(&team), shape);
    parallel_loops::lockstep_time(kernel, None, shape);
    let (mut t1, mut tn) = (0.0, 0.0);
    for _ in 0..steps / BLOCK {
        tn += parallel_loops::lockstep_time(kernel, Some(&team), shape).0;
        t1 += parallel_loops::lockstep_time(kernel, None, shape).0;
    }
    eprintln!(
        "the sqrt sum in lock step ({steps} steps of {step_us} us on 1 thread, {} parts each): 1 thread {t1:.4} s, {threads} threads {tn:.4} s, speed-up {:.3}",
        args.lockstep_parts,
        t1 / tn
    );
    Ok(LockstepRun {
        steps,
        seconds_1: t1,
        seconds_n: tn,
    })
}

fn main() -> Result<()> {
    let args = Args::parse();
    dem_sim::huge_pages::set_advice(!args.no_huge_pages);
    if args.calibrate_parallel {
        return calibrate(&args);
    }
    let Some(path) = args.data.clone() else {
        bail!("--data is required");
    };
    bench(&args, &path)
}
