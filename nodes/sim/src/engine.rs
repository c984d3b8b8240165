//! The time step, as a pipeline of named stages over a state owned by the caller.
//!
//! [`Engine::step`] advances a [`SimState`] by one time step `dt` under a velocity gradient
//! `L` chosen by the caller (the servo's output):
//!
//! 1. **integration, first half** — `v' += dt/2 (F/m - L v')`, `omega += dt/2 T/I`;
//!    the cell `H <- exp(L dt) H`; drift `s += dt H_mid^-1 v'`;
//! 2. **neighbour search** — rebuild the Verlet list if the rigorous skin test fails
//!    (particle displacements and cell deformation, see [`crate::neighbors`]);
//! 3. **contact detection and forces** — the paper's contact law on every candidate pair
//!    ([`crate::forces`]);
//! 4. **integration, second half** — add up the net force and torque of each disk (in a fixed
//!    order), `v' <- (I + dt/2 L)^-1 (v' + dt/2 F/m)`, `omega += dt/2 T/I`;
//! 5. **blow-up checks** — NaN, overlap beyond a bound, kinetic-energy jumps.
//!
//! The fluctuating-velocity equation is `m dv'/dt = F - m L v'`; the `-L v'` term is
//! O(inertia number) and integrated with the trapezoidal rule (second order), so a free gas in
//! a deforming cell follows `v'(t) = exp(-L t) v'(0)` to O(dt^2). Stress and diagnostics are
//! computed on demand from the state ([`crate::stress`], [`crate::diagnostics`]).
//!
//! Parallel work is split into fixed-size chunks and combined only through exact operations
//! (element-wise writes, maxima), so results are bit-identical for any number of threads. The
//! passes run on the current rayon pool, or on a persistent [`crate::team::Team`] after
//! [`Engine::use_team`]. [`Engine::run`] (a control period at one `L`) fuses stage 4 of each
//! step with stage 1 of the next into one pass over the disks: two passes and two thread
//! synchronisations per step instead of three, with the bits of single steps. Inside a run the
//! disks' velocities, spins and net forces stay in the engine and no pair forces are stored
//! until its last step; on one thread each inner step is a single sweep over the force
//! blocks (`nodes/sim/src/engine/sweep.rs`).

use std::sync::Arc;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::cell::{Cell, Mat2, Vec2};

use crate::error::{SimError, SimResult};
use crate::forces::{
    Accumulated, Body, ForceInputs, PairLoop, WorstOverlap, contact_forces_add_by_slot,
};
use crate::neighbors::NeighborList;
use crate::params::ContactLaw;
use crate::particles::Particles;
use crate::share_plan::SharePlan;
use crate::team::Team;

mod sweep;

/// Particles per parallel task of the sums over particles (fixed, for thread-count
/// independence: the chunks fix the summation order of e.g. the kinetic stress).
pub const PARTICLE_CHUNK: usize = 1024;

/// Particles per parallel task of the time step's per-particle passes (kick, drift, the
/// combination of the force blocks), at most about: the ranges follow the force blocks
/// ([`disk_range_starts`]). Their results are per particle, or exact maxima and minima, so
/// the ranges change no bit; small ranges balance two threads.
pub const KICK_CHUNK: usize = 256;

/// Everything needed to continue a run bit-identically: particles, contact history, cell,
/// contact law, step counter and time step. Owned by the caller; the engine only borrows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimState {
    /// The disks.
    pub particles: Particles,
    /// The periodic cell.
    pub cell: Cell,
    /// The contact law (friction may change during a run).
    pub law: ContactLaw,
    /// Verlet list with the per-pair contact state (tangential history, last forces).
    pub neighbors: NeighborList,
    /// Steps taken since the state was created.
    pub step: u64,
    /// Simulated time (time unit of the scene, `sqrt(m/P)` for the paper's scenes).
    pub time: f64,
    /// Time step.
    pub dt: f64,
    /// Whether `particles.force`, `particles.torque` and the pair forces belong to the current
    /// configuration (false for a freshly built state).
    pub forces_current: bool,
}

impl SimState {
    /// A state at rest; forces are evaluated on the first step.
    pub fn new(
        particles: Particles,
        cell: Cell,
        law: ContactLaw,
        dt: f64,
        skin: f64,
    ) -> SimResult<Self> {
        law.validate()?;
        crate::error::require_positive("dt", dt)?;
        crate::error::require_positive("skin", skin)?;
        Ok(SimState {
            particles,
            cell,
            law,
            neighbors: NeighborList::new(skin),
            step: 0,
            time: 0.0,
            dt,
            forces_current: false,
        })
    }
}

/// Limits of the blow-up detector.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BlowUpLimits {
    /// Largest overlap allowed, as a fraction of the smaller diameter of the pair.
    pub max_overlap: f64,
    /// Largest factor by which the kinetic energy may grow between two checks, relative to the
    /// larger of the previous kinetic and elastic energies (and `energy_floor`).
    pub kinetic_jump: f64,
    /// Energy below which jumps are not judged (energy per unit thickness); `None`: the
    /// elastic energy of every disk compressed by `1e-5` of the mean diameter,
    /// `N K_N (1e-5 d)^2`, far below any working packing and far above round-off.
    pub energy_floor: Option<f64>,
    /// Steps between kinetic-energy checks.
    pub check_every: u64,
}

impl Default for BlowUpLimits {
    fn default() -> Self {
        BlowUpLimits {
            max_overlap: 0.1,
            kinetic_jump: 1e4,
            energy_floor: None,
            check_every: 100,
        }
    }
}

pub use crate::force_blocks::FORCE_BLOCKS;

/// What one step did, for monitoring.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepReport {
    /// Whether the neighbour list was rebuilt in this step.
    pub rebuilt: bool,
    /// Worst overlap of the step as a fraction of the smaller diameter.
    pub worst_overlap: f64,
}

/// Scratch space of the time step. Holds no state that a checkpoint would need.
#[derive(Debug, Clone, Default)]
pub struct Engine {
    bodies: Vec<Body>,
    /// Reciprocal mass and moment of inertia of every disk.
    reciprocals: Vec<[f64; 2]>,
    /// Largest radius (for the skin test).
    r_max: f64,
    /// Identity of the per-disk constants the caches were built from (addresses and length
    /// of the radius, mass and inertia arrays): a different state rebuilds them.
    cache_key: [usize; 4],
    /// The blocks' force sums, one buffer per block of the list's
    /// [`crate::force_blocks::ForceBlocks`], one after the other.
    acc: Vec<Accumulated>,
    /// Blow-up limits (configurable).
    pub limits: BlowUpLimits,
    last_kinetic: Option<(u64, f64)>,
    /// Neighbour-list rebuilds done by this engine.
    pub rebuilds: u64,
    /// The persistent thread team of the step's passes, if one was asked for
    /// ([`Engine::use_team`]); without one the passes go to the current rayon pool.
    team: Option<Arc<Team>>,
    /// The code of the pair loop and of the fused pass of [`Engine::run`]: `None` (the
    /// default) runs the fastest the CPU has ([`PairLoop::fastest`]); `Some` one of them
    /// (one the CPU lacks falls back to the fastest it has). All give the same bits: the choice
    /// is for tests and timing comparisons.
    pub loops: Option<PairLoop>,
    /// How the inner steps of [`Engine::run`] run their force pass and fused pass: as one sweep
    /// over the force blocks (`nodes/sim/src/engine/sweep.rs`) or as two passes (each a job of the
    /// team). `None` (the default): the sweep on one thread, and on a team when at most a
    /// third of the per-disk ranges wait for another thread's blocks
    /// ([`SharePlan::ranges_across`]: a spatially ordered packing); otherwise, and on a rayon
    /// pool of several threads, the two passes. The faster of each, measured on two cores
    /// (BENCHMARKS.md). `Some(true)`: the sweep on one thread or a team (a rayon pool of several
    /// threads runs the two passes); `Some(false)`: the two passes. All give the same bits: the
    /// choice is for tests and timing comparisons.
    pub sweep: Option<bool>,
    /// What each thread of the team reads from the others in a step, to prefetch (rebuilt
    /// with the pair list).
    plan: SharePlan,
    /// The per-disk passes' ranges ([`disk_range_starts`]) and what they were made for: (pair
    /// list build count, pairs, disks, force blocks). Any ranges of the right disk count give
    /// the same bits; these follow the force blocks for the team's sake.
    ranges: ((u64, usize, usize, usize), Vec<usize>),
    /// Whether an inner step of [`Engine::run`] left the disks' velocities and spins in the
    /// bodies alone and their net forces in the block sums alone, the particle arrays not yet
    /// written ([`Engine::settle`] writes them).
    deferred: bool,
    /// The bookkeeping of the inner steps' sweeps (`Engine::sweep_inner_step`).
    sweep_flags: sweep::SweepFlags,
}

impl Engine {
    /// An engine with default blow-up limits.
    pub fn new() -> Self {
        Self::default()
    }

    /// The pair loop and fused-pass code this engine runs: [`Engine::loops`] if the CPU has
    /// it, else (or if unset) the fastest the CPU has.
    pub fn loops_in_use(&self) -> PairLoop {
        match self.loops {
            None => PairLoop::fastest(),
            Some(l) if l.is_available() => l,
            Some(_) => PairLoop::fastest(),
        }
    }

    /// Runs the step's three parallel passes (kick and drift, contact forces, force
    /// combination and kick) on a persistent team of `threads` threads (the caller included)
    /// instead of the current rayon pool; `threads <= 1` goes back to the pool. A team keeps
    /// its threads spinning between the passes of a step (see [`crate::team`]), which two
    /// threads need to gain on a few thousand disks. Results are bit-identical either way and
    /// for any number of threads. Clones of the engine share the team; a clone that finds it
    /// busy runs its passes alone.
    pub fn use_team(&mut self, threads: usize) -> SimResult<()> {
        self.start_team(threads, false)
    }

    /// [`Engine::use_team`] with the team's threads bound to cores ([`Team::pinned`]): member
    /// `t` to core `t mod cores`, and the thread that steps the engine to the first core from
    /// its first step on (it stays bound). For a process that has the machine to itself.
    pub fn use_pinned_team(&mut self, threads: usize) -> SimResult<()> {
        self.start_team(threads, true)
    }

    /// A team of `threads` (bound to cores if `pinned`), or none for `threads <= 1`.
    fn start_team(&mut self, threads: usize, pinned: bool) -> SimResult<()> {
        self.team = if threads > 1 {
            let team = if pinned {
                Team::pinned(threads)
            } else {
                Team::new(threads)
            };
            Some(Arc::new(team.map_err(|e| SimError::Io {
                context: format!(
                    "starting the engine's {}team of {threads} threads",
                    if pinned { "pinned " } else { "" }
                ),
                source: e,
            })?))
        } else {
            None
        };
        Ok(())
    }

    /// The engine's team, if its passes run on one.
    pub fn team(&self) -> Option<&Team> {
        self.team.as_deref()
    }

    /// Threads of the step's passes: the team's size, or 0 when the passes use the rayon pool.
    pub fn team_threads(&self) -> usize {
        self.team.as_ref().map_or(0, |t| t.size())
    }

    /// Makes the forces of `state` current (builds the neighbour list and evaluates the
    /// contacts with the current velocities) if they are not. Call before reading forces of a
    /// fresh state; [`Engine::step`] calls it itself.
    pub fn ensure_ready(&mut self, state: &mut SimState) -> SimResult<()> {
        let p = &state.particles;
        let key = [
            p.radius.as_ptr() as usize,
            p.mass.as_ptr() as usize,
            p.inertia.as_ptr() as usize,
            p.len(),
        ];
        if key != self.cache_key {
            // a state new to this engine: its list may come from a checkpoint
            state.neighbors.check(p.len())?;
            self.r_max = p.max_radius();
            self.reciprocals = p
                .mass
                .iter()
                .zip(&p.inertia)
                .map(|(m, i)| [1.0 / m, 1.0 / i])
                .collect();
            self.update_positions(state);
            self.cache_key = key;
        }
        if state.neighbors.builds == 0 {
            state.neighbors.rebuild(&mut state.particles, &state.cell)?;
            self.rebuilds += 1;
        }
        if !state.forces_current {
            self.update_positions(state);

            self.contact_forces(state, true).map_err(|e| match e {
                SimError::BlowUp {
                    subject,
                    value,
                    limit,
                    ..
                } => SimError::InvalidPacking(format!(
                    "{subject} overlaps by {value:.4} of the smaller diameter (allowed: <= {limit})"
                )),
                other => other,
            })?;
            self.combine_and_kick(state, None);
            state.forces_current = true;
        }
        Ok(())
    }

    /// Refreshes the bodies (positions, velocities, spins, radii) from the state.
    fn update_positions(&mut self, state: &SimState) {
        let h = state.cell.h;
        let p = &state.particles;
        self.bodies.resize(p.len(), Body::default());
        self.bodies
            .par_chunks_mut(KICK_CHUNK)
            .enumerate()
            .for_each(|(chunk, bodies)| {
                let base = chunk * KICK_CHUNK;
                for (k, b) in bodies.iter_mut().enumerate() {
                    let q = base + k;
                    *b = Body {
                        r: h * p.s[q],
                        v: p.v[q],
                        omega: p.omega[q],
                        radius: p.radius[q],
                        inv_diameter: 0.5 / p.radius[q],
                    };
                }
            });
    }

    /// Stage 3: the contact forces of every pair, added up per block (returns the worst
    /// overlap ratio, an error beyond the limit). [`Engine::combine_and_kick`] then makes the
    /// net force and torque of every disk.
    ///
    /// The pair list is cut into the state's number of blocks
    /// ([`NeighborList::force_blocks_count`], [`FORCE_BLOCKS`] by default), fixed
    /// independently of the thread count ([`crate::force_blocks`]). Each block zeroes its own
    /// buffer and adds the forces of its pairs into it, in pair order (blocks run in parallel
    /// when threads are available); each disk then adds its entries in block order. The
    /// arithmetic is the same for any number of threads, so results are bit-identical.
    ///
    /// With `store_pair_forces`, the pass writes each pair's normal and tangential force into
    /// the list ([`NeighborList::fnorm`], [`NeighborList::ftan`]); without, it only adds them
    /// up (the same bits for everything else): the steps inside a run, whose pair forces no
    /// one reads, save the stores.
    fn contact_forces(&mut self, state: &mut SimState, store_pair_forces: bool) -> SimResult<f64> {
        let worst = self.force_pass(state, store_pair_forces);
        if let Err(e) = self.check_overlap(state, worst) {
            // the failing evaluation's net forces, with the configuration they belong to
            self.settle_velocities(state);
            self.combine_and_kick(state, None);
            return Err(e);
        }
        Ok(worst.ratio)
    }

    /// The force pass of [`Engine::contact_forces`], its worst overlap not judged.
    fn force_pass(&mut self, state: &mut SimState, store_pair_forces: bool) -> WorstOverlap {
        self.refresh_plan(state);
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
            bodies: &self.bodies,
            h: &cell.h,
            l: &cell.l,
            dt: *dt,
        };
        let (layout, pairs, ut, fnorm, ftan) = neighbors.force_pass_parts(particles.len());
        let block = layout.block_pairs().max(1);
        self.acc.resize(layout.buffer_len(), Accumulated::default());
        let particles_ref: &Particles = particles;
        let pair_loop = self.loops_in_use();
        let threads = self.team_threads().max(1);
        let blocks = layout.blocks();
        let (plan, bodies) = (&self.plan, &self.bodies);
        let block_forces = |b: usize, (acc, pairs, slots, ut, forces): &mut BlockParts<'_>| {
            if let Some(t) = first_of_a_share(b, blocks, threads) {
                plan.prefetch_bodies(t, bodies);
            }
            acc.fill(Accumulated::default());
            let mut w = contact_forces_add_by_slot(
                pair_loop,
                &inputs,
                particles_ref,
                pairs,
                slots,
                ut,
                forces.as_mut().map(|(n, t)| (&mut **n, &mut **t)),
                acc,
            );
            w.pair += b * block;
            w
        };
        let (mut fnorm, mut ftan) = (fnorm.chunks_mut(block), ftan.chunks_mut(block));
        let blocks = layout
            .split(&mut self.acc)
            .into_iter()
            .zip(pairs.chunks(block))
            .zip(layout.slots().chunks(block))
            .zip(ut.chunks_mut(block))
            .map(|(((acc, pairs), slots), ut)| {
                let forces = if store_pair_forces {
                    fnorm.next().zip(ftan.next())
                } else {
                    None
                };
                (acc, pairs, slots, ut, forces)
            });
        let mut parts: Vec<(BlockParts<'_>, WorstOverlap)> =
            blocks.map(|p| (p, WorstOverlap::default())).collect();
        for_each_part(&self.team, &mut parts, |b, (p, w)| *w = block_forces(b, p));
        parts
            .into_iter()
            .map(|(_, w)| w)
            .fold(WorstOverlap::default(), crate::forces::worse)
    }

    /// Whether the inner steps of [`Engine::run`] on `state` are one sweep over the force
    /// blocks (`true`) or two passes, as [`Engine::sweep`], the engine's team and the current
    /// rayon pool decide now (the same bits either way).
    pub fn sweeps_inner_steps(&mut self, state: &mut SimState) -> bool {
        // the sweep runs on the team or on this thread alone, not on a larger rayon pool
        let alone = self.team.is_none() && rayon::current_num_threads() == 1;
        match self.sweep {
            None => alone || (self.team.is_some() && self.sweep_suits_team(state)),
            Some(sweep) => sweep && (alone || self.team.is_some()),
        }
    }

    /// Whether the team runs the inner steps as one sweep ([`Engine::sweep`] `None`): at most a
    /// third of the per-disk ranges wait for another thread's blocks. In a packing whose disks
    /// are numbered in space order only the ranges along the shares' boundaries do; in one
    /// numbered at random nearly all do, and the threads then wait for each other within the
    /// sweep (measured on 2 vCPUs, BENCHMARKS.md: the sweep 0.96 times the two passes' speed on
    /// the packing as LAMMPS wrote it, 1.03 times on it in space order).
    fn sweep_suits_team(&mut self, state: &mut SimState) -> bool {
        state.neighbors.force_pass_parts(state.particles.len());
        self.refresh_plan(state);
        let (across, ranges) = self.plan.ranges_across();
        ranges > 0 && 3 * across <= ranges
    }

    /// Remakes the team's [`SharePlan`] if the pair list, the disks or the team changed.
    fn refresh_plan(&mut self, state: &SimState) {
        let threads = self.team_threads().max(1);
        let n = state.particles.len();
        let list = &state.neighbors;
        let Some(layout) = list.force_blocks() else {
            return;
        };
        if self
            .plan
            .fits(list.builds, list.pairs.len(), n, threads, layout.blocks())
        {
            return;
        }
        self.refresh_ranges(state);
        self.plan = SharePlan::new(list.builds, &list.pairs, n, layout, &self.ranges.1, threads);
    }

    /// Remakes the per-disk passes' ranges if the pair list or the disks changed.
    fn refresh_ranges(&mut self, state: &SimState) {
        let list = &state.neighbors;
        let layout = list.force_blocks();
        let n = state.particles.len();
        let key = (
            list.builds,
            list.pairs.len(),
            n,
            layout.map_or(0, |l| l.blocks()),
        );
        if self.ranges.0 != key || self.ranges.1.last() != Some(&n) {
            self.ranges = (key, disk_range_starts(n, layout));
        }
    }

    /// The blow-up error of a force pass whose worst overlap is `worst`, if beyond the limit.
    fn check_overlap(&self, state: &SimState, worst: WorstOverlap) -> SimResult<()> {
        if worst.ratio.is_nan() || worst.ratio > self.limits.max_overlap {
            let p = state.neighbors.pairs[worst.pair];
            return Err(SimError::BlowUp {
                step: state.step,
                quantity: "overlap / smaller diameter",
                subject: format!(
                    "contact {} (disks {} and {}, image shift ({}, {}))",
                    worst.pair, p.i, p.j, p.n1, p.n2
                ),
                value: worst.ratio,
                limit: self.limits.max_overlap,
                cause: "time step too large for the stiffness (lower `time_step.c`), a servo driving the cell too fast (raise `servo.relax_periods`, lower its rate cap), or kappa too small for the pressure",
            });
        }
        Ok(())
    }

    /// Net force and torque of every disk from the blocks' buffers (added in block order) and
    /// the second half kick (`kick = (dt, M)`; none: the combination alone).
    fn combine_and_kick(&mut self, state: &mut SimState, kick: Option<(f64, Mat2)>) {
        self.refresh_ranges(state);
        let Particles {
            s,
            v,
            omega,
            force,
            torque,
            ..
        } = &mut state.particles;
        let combine = CombineInputs {
            recip: &self.reciprocals,
            sums: &self.acc,
            layout: state.neighbors.force_blocks(),
            kick,
        };
        // the drift inputs are not read by the combination alone
        let shared = DriftInputs {
            s_build: &state.neighbors.s_build,
            l: Mat2::zeros(),
            h1: Mat2::zeros(),
            h_mid_inv: Mat2::zeros(),
            dt: 0.0,
        };
        let pass = FusedPass::new(&combine, &shared, self.loops_in_use());
        let threads = self.team_threads().max(1);
        let starts = &self.ranges.1;
        let mut parts = fused_parts(starts, s, v, omega, force, torque, &mut self.bodies);
        let ranges = parts.len();
        let (plan, sums) = (&self.plan, &self.acc);
        let range = |chunk: usize, (s, v, omega, force, torque, r): &mut FusedParts<'_>| {
            if let Some(t) = first_of_a_share(chunk, ranges, threads) {
                plan.prefetch_entries(t, sums);
            }
            let mut unused = (0.0, None);
            pass.disks::<true, false>(starts[chunk], s, v, omega, force, torque, r, &mut unused);
        };
        for_each_part(&self.team, &mut parts, range);
        // with a kick, velocities, spins and net forces are written; without, the net forces
        // (the velocities were written back first, see `settle`): the particles hold the
        // disks' state
        self.deferred = false;
    }

    /// Writes back into the particles what an inner step of [`Engine::run`] left in the
    /// engine alone: the velocities and spins the bodies hold, and the net forces and
    /// torques of the block sums (the same bits as the passes that write them). Nothing if
    /// the particles are up to date.
    fn settle(&mut self, state: &mut SimState) {
        if self.deferred {
            self.settle_velocities(state);
            self.combine_and_kick(state, None);
        }
    }

    /// Writes the velocities and spins of the bodies back into the particles if an inner step
    /// left them there; the net forces then still wait in the block sums
    /// ([`Engine::combine_and_kick`] without a kick writes them and ends the deferral).
    fn settle_velocities(&mut self, state: &mut SimState) {
        if self.deferred {
            let p = &mut state.particles;
            for (b, (v, omega)) in self.bodies.iter().zip(p.v.iter_mut().zip(&mut p.omega)) {
                (*v, *omega) = (b.v, b.omega);
            }
        }
    }

    /// Advances `state` by one step under the velocity gradient `l` (1/time, compression
    /// negative on the diagonal: `L = -eps_dot`).
    ///
    /// After an error the state is as the failing step left it, for inspection: a non-finite
    /// disk or a failed rebuild leaves the drifted positions and the half-kicked velocities;
    /// an overlap beyond the limit leaves, in addition, the failing evaluation's pair forces
    /// and net forces (the velocities not kicked with them).
    pub fn step(&mut self, state: &mut SimState, l: &Mat2) -> SimResult<StepReport> {
        self.ensure_ready(state)?;
        // 1. integration, first half: kick, cell, drift
        let cell = advance_cell(state, l)?;
        let drift = self.first_half(state, l, cell);
        self.finish_step(state, l, drift)
    }

    /// Runs `steps` steps at a constant velocity gradient: the same bits as `steps` calls of
    /// [`Engine::step`], in fewer passes over the disks and fewer bytes moved. Between two
    /// steps, the force combination and second half kick of one and the first half kick and
    /// drift of the next are one pass (one synchronisation of the threads instead of two),
    /// except before a kinetic-energy check, which needs the velocities of a whole step.
    ///
    /// Inside the run the disks' velocities and spins live in the engine's bodies and their
    /// net forces in the block sums: the inner steps do not write them to the particle arrays,
    /// nor the pairs' normal and tangential forces to the list, since no one can read them
    /// before the run ends. The last step (and each step before a kinetic-energy check)
    /// writes everything, so the state after the run is the one `steps` calls of
    /// [`Engine::step`] leave, bit for bit.
    ///
    /// On one thread (no team, a rayon pool of one) each inner step's force pass and fused pass are
    /// one sweep over the force blocks, each block's disks integrated as soon as its pairs are done
    /// (`nodes/sim/src/engine/sweep.rs`; chosen by [`Engine::sweep`]): the same bits, fewer bytes
    /// through the caches.
    ///
    /// If a step fails, the error is returned with the velocities, spins and net forces
    /// written back first. The error (step, subject, value) is the one [`Engine::step`]
    /// reports, and the state is the same for any number of threads. A non-finite disk or a
    /// failed rebuild leaves the state single steps leave, bit for bit. An overlap beyond the
    /// limit found by an inner step's force pass is reported once that step's pass over the
    /// disks is done: the state is then one step on (the step counted, the cell advanced, the
    /// positions drifted with the next step's first half), with the failing evaluation's net
    /// forces and tangential history, as single steps leave them. The pair forces
    /// ([`NeighborList::fnorm`], [`NeighborList::ftan`]) of a failure in an inner step are those
    /// of the last step that stored them, or zero if the list was rebuilt since.
    pub fn run(&mut self, state: &mut SimState, l: &Mat2, steps: u64) -> SimResult<()> {
        if steps == 0 {
            return Ok(());
        }
        self.ensure_ready(state)?;
        let result = self.run_steps(state, l, steps);
        if result.is_err() {
            self.settle(state);
        }
        result
    }

    /// The steps of [`Engine::run`] on a state whose forces are current.
    fn run_steps(&mut self, state: &mut SimState, l: &Mat2, steps: u64) -> SimResult<()> {
        let cell = advance_cell(state, l)?;
        let mut drift = self.first_half(state, l, cell);
        for k in 0..steps {
            let last = k + 1 == steps;
            let check_due = self.limits.check_every > 0
                && (state.step + 1).is_multiple_of(self.limits.check_every);
            // the cell the step would leave; a step after which it turns singular ends in
            // full, as in `step`, before the error is reported
            let ahead = (!last && !check_due)
                .then(|| cell_ahead(state, l).ok())
                .flatten();
            let Some((next, cell)) = ahead else {
                self.finish_step(state, l, drift)?;
                if !last {
                    let cell = advance_cell(state, l)?;
                    drift = self.first_half(state, l, cell);
                }
                continue;
            };
            self.neighbour_search(state, drift)?;
            drift = self.inner_step(state, l, next, cell)?;
        }
        Ok(())
    }

    /// An inner step of [`Engine::run`] whose first half is done and whose neighbour search passed:
    /// the force pass (no pair forces stored) and the fused pass with the next step's first half,
    /// the cell advanced to `next` (`cell`). On one thread the two passes are one sweep over the
    /// force blocks (`Engine::sweep_inner_step`, the same bits). An overlap beyond the limit is
    /// reported once the fused pass is done (the error names the step, contact and value that
    /// [`Engine::step`] names), so that the state it leaves is the same for any number of threads.
    fn inner_step(
        &mut self,
        state: &mut SimState,
        l: &Mat2,
        next: Cell,
        cell: CellStep,
    ) -> SimResult<(f64, Option<usize>)> {
        let kick = (state.dt, second_kick_matrix(l, state.dt));
        let swept = if self.sweeps_inner_steps(state) {
            self.sweep_inner_step(state, l, kick, cell)
        } else {
            None
        };
        let (worst, drift) = match swept {
            Some(done) => done,
            None => {
                let worst = self.force_pass(state, false);
                (worst, self.combine_kick_and_drift(state, l, kick, cell))
            }
        };
        let overlap = self.check_overlap(state, worst);
        state.step += 1;
        state.time += state.dt;
        state.cell = next;
        overlap?;
        Ok(drift)
    }

    /// Stages 2-5 of a step whose first half (`drift`) is done.
    fn finish_step(
        &mut self,
        state: &mut SimState,
        l: &Mat2,
        drift: (f64, Option<usize>),
    ) -> SimResult<StepReport> {
        let mut report = StepReport {
            rebuilt: self.neighbour_search(state, drift)?,
            ..StepReport::default()
        };
        // 3. contact detection and forces, 4. integration, second half
        report.worst_overlap = self.contact_forces(state, true)?;
        self.combine_and_kick(state, Some((state.dt, second_kick_matrix(l, state.dt))));
        state.step += 1;
        state.time += state.dt;
        // 5. kinetic-energy jump check
        if self.limits.check_every > 0 && state.step.is_multiple_of(self.limits.check_every) {
            self.check_kinetic_jump(state)?;
        }
        Ok(report)
    }

    /// Stage 2 after the first half's `(largest squared displacement, first non-finite disk)`:
    /// reports a non-finite disk, and rebuilds the neighbour list if the skin test asks for it
    /// (returns whether it did).
    fn neighbour_search(
        &mut self,
        state: &mut SimState,
        (max_disp2, nan_at): (f64, Option<usize>),
    ) -> SimResult<bool> {
        if let Some(p) = nan_at {
            return Err(SimError::BlowUp {
                step: state.step,
                quantity: "position or angular velocity",
                subject: format!("disk {p}"),
                value: f64::NAN,
                limit: f64::MAX,
                cause: "numerical instability: time step above the stability limit (lower `time_step.c`) or a diverging servo (raise `servo.relax_periods`)",
            });
        }
        if state
            .neighbors
            .needs_rebuild(&state.cell, max_disp2, self.r_max)
        {
            // the bodies are remade from the particles, and the sums' layout changes
            self.settle(state);
            state.neighbors.rebuild(&mut state.particles, &state.cell)?;
            self.update_positions(state);
            self.rebuilds += 1;
            return Ok(true);
        }
        Ok(false)
    }

    /// Stage 1 on the disks (the cell already advanced to `cell`): first half kick, drift and
    /// body refresh. Returns the largest squared displacement since the list was built and the
    /// first disk that became non-finite.
    fn first_half(
        &mut self,
        state: &mut SimState,
        l: &Mat2,
        cell: CellStep,
    ) -> (f64, Option<usize>) {
        // the first half starts from the particles' velocities and net forces
        debug_assert!(
            !self.deferred,
            "a first half while the bodies hold the velocities"
        );
        self.refresh_ranges(state);
        let Particles {
            s,
            v,
            omega,
            force,
            torque,
            ..
        } = &mut state.particles;
        // the first half reads the stored net forces: no sums
        let combine = CombineInputs {
            recip: &self.reciprocals,
            sums: &[],
            layout: None,
            kick: None,
        };
        let shared = DriftInputs::new(&state.neighbors, l, cell, state.dt);
        let pass = FusedPass::new(&combine, &shared, self.loops_in_use());
        let starts = &self.ranges.1;
        let parts = fused_parts(starts, s, v, omega, force, torque, &mut self.bodies);
        let mut parts = with_drift_notes(parts);
        let range = |chunk: usize, ((s, v, omega, force, torque, r), out): &mut NotedPart<'_>| {
            *out = (0.0, None);
            pass.disks::<false, true>(starts[chunk], s, v, omega, force, torque, r, out);
        };
        for_each_part(&self.team, &mut parts, range);
        parts
            .into_iter()
            .map(|(_, out)| out)
            .fold((0.0, None), worst_drift)
    }

    /// Stage 4 of one step and stage 1 of the next (the cell already advanced to `cell`) in
    /// one pass: per disk, exactly the operations of [`Engine::combine_and_kick`] followed by
    /// those of [`Engine::first_half`].
    fn combine_kick_and_drift(
        &mut self,
        state: &mut SimState,
        l: &Mat2,
        kick: (f64, Mat2),
        cell: CellStep,
    ) -> (f64, Option<usize>) {
        self.refresh_ranges(state);
        let Particles {
            s,
            v,
            omega,
            force,
            torque,
            ..
        } = &mut state.particles;
        let combine = CombineInputs {
            recip: &self.reciprocals,
            sums: &self.acc,
            layout: state.neighbors.force_blocks(),
            kick: Some(kick),
        };
        let shared = DriftInputs::new(&state.neighbors, l, cell, state.dt);
        let pass = FusedPass::new(&combine, &shared, self.loops_in_use());
        let threads = self.team_threads().max(1);
        let starts = &self.ranges.1;
        let parts = fused_parts(starts, s, v, omega, force, torque, &mut self.bodies);
        let mut parts = with_drift_notes(parts);
        let ranges = parts.len();
        let (plan, sums) = (&self.plan, &self.acc);
        let fused = |chunk: usize, ((s, v, omega, force, torque, r), out): &mut NotedPart<'_>| {
            if let Some(t) = first_of_a_share(chunk, ranges, threads) {
                plan.prefetch_entries(t, sums);
            }
            *out = (0.0, None);
            pass.disks::<true, true>(starts[chunk], s, v, omega, force, torque, r, out);
        };
        for_each_part(&self.team, &mut parts, fused);
        // the velocities, spins and net forces are now in the bodies and the block sums alone
        self.deferred = true;
        parts
            .into_iter()
            .map(|(_, out)| out)
            .fold((0.0, None), worst_drift)
    }

    fn check_kinetic_jump(&mut self, state: &SimState) -> SimResult<()> {
        let ke = crate::diagnostics::kinetic_energy(&state.particles, None);
        let el = crate::diagnostics::elastic_energy(state);
        if let Some((_, prev)) = self.last_kinetic {
            let floor = self.limits.energy_floor.unwrap_or_else(|| {
                let d = 1e-5 * state.particles.mean_diameter();
                state.particles.len() as f64 * state.law.kn * d * d
            });
            let reference = prev.max(floor);
            if ke > self.limits.kinetic_jump * reference && !ke.is_nan() || ke.is_nan() {
                self.last_kinetic = None;
                return Err(SimError::BlowUp {
                    step: state.step,
                    quantity: "kinetic energy growth factor",
                    subject: format!("the whole packing (kinetic {ke:e}, elastic {el:e})"),
                    value: ke / reference,
                    limit: self.limits.kinetic_jump,
                    cause: "numerical instability: time step above the stability limit (lower `time_step.c`) or a servo gain that makes the cell oscillate (raise `servo.relax_periods`)",
                });
            }
        }
        self.last_kinetic = Some((state.step, ke.max(el)));
        Ok(())
    }
}

/// One block of the force pass: its buffer, pairs, entries of the pairs' disks in the
/// buffer, tangential displacements, normal and tangential forces (if stored).
type BlockParts<'a> = (
    &'a mut [Accumulated],
    &'a [crate::neighbors::Pair],
    &'a [[u32; 2]],
    &'a mut [f64],
    Option<(&'a mut [f64], &'a mut [f64])>,
);

/// The thread whose (non-empty) share of `parts` parts starts at part `k` in a team of
/// `threads`, if any (none for one thread). Empty shares start where the next one does, so
/// the last thread starting at `k` is the one that owns it.
fn first_of_a_share(k: usize, parts: usize, threads: usize) -> Option<usize> {
    if threads < 2 {
        return None;
    }
    (0..threads)
        .rev()
        .find(|&t| crate::team::share_start(t, parts, threads) == k)
}

/// Runs `work(k, &mut parts[k])` for every part, on the engine's team if it has one, else on
/// the current rayon pool.
fn for_each_part<P: Send>(
    team: &Option<Arc<Team>>,
    parts: &mut [P],
    work: impl Fn(usize, &mut P) + Sync,
) {
    match team {
        Some(team) => team.for_each_part(parts, work),
        None => parts
            .par_iter_mut()
            .enumerate()
            .for_each(|(k, part)| work(k, part)),
    }
}

/// A range of disks of the per-disk passes: positions, velocities, spins, net forces,
/// torques, bodies.
type FusedParts<'a> = (
    &'a mut [Vec2],
    &'a mut [Vec2],
    &'a mut [f64],
    &'a mut [Vec2],
    &'a mut [f64],
    &'a mut [Body],
);

/// Disks at which the per-disk passes' ranges start, then `disks`: ranges that follow the
/// force blocks of `layout`, so that a thread's share of the ranges holds the disks whose
/// pairs its share of the blocks computed (a [`Team`] cuts every pass at the same fraction of
/// its parts, [`crate::team::share_start`]). Each block's disks, from its first pair's `i`
/// rounded down to a multiple of 8 (so that two ranges never write one cache line), are cut
/// into the same number of ranges of at most about [`KICK_CHUNK`] disks. Without a layout:
/// ranges of [`KICK_CHUNK`] disks. The ranges change no bit: every disk's arithmetic is its
/// own.
pub fn disk_range_starts(
    disks: usize,
    layout: Option<&crate::force_blocks::ForceBlocks>,
) -> Vec<usize> {
    let Some(layout) = layout.filter(|l| l.blocks() > 0) else {
        return (0..disks.div_ceil(KICK_CHUNK))
            .map(|c| c * KICK_CHUNK)
            .chain(std::iter::once(disks))
            .collect();
    };
    let blocks = layout.blocks();
    let per_block = disks.div_ceil(blocks * KICK_CHUNK).max(1);
    let mut block_starts: Vec<usize> = layout
        .first_disks()
        .iter()
        .map(|&i| (i as usize / 8 * 8).min(disks))
        .collect();
    block_starts[0] = 0;
    block_starts.push(disks);
    let mut starts = Vec::with_capacity(blocks * per_block + 1);
    for w in block_starts.windows(2) {
        let (a, b) = (w[0], w[1].max(w[0]));
        for k in 0..per_block {
            starts.push((a + (b - a) * k / per_block / 8 * 8).max(a));
        }
    }
    starts.push(disks);
    starts
}

/// The disks' arrays cut into the per-disk passes' ranges starting at `starts` (from
/// [`disk_range_starts`]).
fn fused_parts<'a>(
    starts: &[usize],
    mut s: &'a mut [Vec2],
    mut v: &'a mut [Vec2],
    mut omega: &'a mut [f64],
    mut force: &'a mut [Vec2],
    mut torque: &'a mut [f64],
    mut bodies: &'a mut [Body],
) -> Vec<FusedParts<'a>> {
    let mut parts = Vec::with_capacity(starts.len().saturating_sub(1));
    for w in starts.windows(2) {
        let k = w[1] - w[0];
        let (s0, s1) = std::mem::take(&mut s).split_at_mut(k);
        let (v0, v1) = std::mem::take(&mut v).split_at_mut(k);
        let (o0, o1) = std::mem::take(&mut omega).split_at_mut(k);
        let (f0, f1) = std::mem::take(&mut force).split_at_mut(k);
        let (t0, t1) = std::mem::take(&mut torque).split_at_mut(k);
        let (b0, b1) = std::mem::take(&mut bodies).split_at_mut(k);
        parts.push((s0, v0, o0, f0, t0, b0));
        (s, v, omega, force, torque, bodies) = (s1, v1, o1, f1, t1, b1);
    }
    parts
}

/// A range of disks with its `(largest squared displacement, first non-finite disk)`.
type NotedPart<'a> = (FusedParts<'a>, (f64, Option<usize>));

/// Each range with its `(largest squared displacement, first non-finite disk)`, to be filled.
fn with_drift_notes(parts: Vec<FusedParts<'_>>) -> Vec<NotedPart<'_>> {
    parts.into_iter().map(|part| (part, (0.0, None))).collect()
}

/// The per-disk passes over a range of disks: the force combination and second half kick of
/// one step, the first half kick and drift of the next, or both (the fused pass).
struct FusedPass<'a> {
    /// The combination's inputs (its sums and layout unused by a first half alone).
    combine: &'a CombineInputs<'a>,
    /// The first half's inputs (unused by a combination alone).
    shared: &'a DriftInputs<'a>,
    loops: PairLoop,
    #[cfg(target_arch = "x86_64")]
    constants: crate::fused_avx2::FusedConstants,
}

impl<'a> FusedPass<'a> {
    /// The passes of `combine` (its kick, if any) and `shared`, with the code `loops`.
    fn new(combine: &'a CombineInputs<'a>, shared: &'a DriftInputs<'a>, loops: PairLoop) -> Self {
        FusedPass {
            combine,
            shared,
            loops,
            #[cfg(target_arch = "x86_64")]
            constants: shared.vector_constants(combine.kick.unwrap_or((0.0, Mat2::identity()))),
        }
    }

    /// The disks `base..base + s.len()` (every slice starts at disk `base` and is at least as
    /// long as `s`): with `COMBINE`, the combination and, with a kick, the second half kick
    /// ([`CombineInputs::combine_and_kick_with`]); with `DRIFT`, then the first half
    /// ([`DriftInputs::kick_and_drift`]), each disk's drift noted into `out`. Groups of four
    /// disks go through the vector code where the CPU has it (the same bits), the rest here.
    #[allow(clippy::too_many_arguments)]
    fn disks<const COMBINE: bool, const DRIFT: bool>(
        &self,
        base: usize,
        s: &mut [Vec2],
        v: &mut [Vec2],
        omega: &mut [f64],
        force: &mut [Vec2],
        torque: &mut [f64],
        r: &mut [Body],
        out: &mut (f64, Option<usize>),
    ) {
        let n = s.len();
        // every slice cut to the range's `n` disks, so that the loop checks no bounds
        let (v, omega, force, torque, r) = (
            &mut v[..n],
            &mut omega[..n],
            &mut force[..n],
            &mut torque[..n],
            &mut r[..n],
        );
        let recip = &self.combine.recip[base..base + n];
        let s_build = &self.shared.s_build[base..base + n];
        // the vector combination always kicks: the combination alone stays scalar
        #[cfg(target_arch = "x86_64")]
        let done = if COMBINE && self.combine.kick.is_none() {
            0
        } else {
            let (done, largest) = crate::fused_avx2::run::<COMBINE, DRIFT>(
                self.loops,
                &self.constants,
                crate::fused_avx2::FusedRange {
                    layout: self.combine.layout,
                    base,
                    sums: self.combine.sums,
                    recip,
                    s_build,
                    s: &mut s[..],
                    v: &mut v[..],
                    omega: &mut omega[..],
                    force: &mut force[..],
                    torque: &mut torque[..],
                    bodies: &mut r[..],
                },
                |k, d2, w| note_drift(out, base + k, d2, w),
            );
            // the groups' largest squared displacement, noted as the disk loop would
            if largest > out.0 {
                out.0 = largest;
            }
            done
        };
        #[cfg(not(target_arch = "x86_64"))]
        let done = 0;
        for k in done..n {
            let p = base + k;
            if COMBINE && DRIFT {
                // the fused pass: from the bodies into the bodies (see `Engine::run`)
                let (mut vk, mut wk) = (r[k].v, r[k].omega);
                let (mut fk, mut tk) = (Vec2::zeros(), 0.0);
                let net = self.combine.net(p);
                let c = self.combine;
                let radius = r[k].radius;
                c.combine_and_kick_with(net, radius, recip[k], &mut vk, &mut wk, &mut fk, &mut tk);
                let d2 = self.shared.kick_and_drift(
                    recip[k], s_build[k], fk, tk, &mut s[k], &mut vk, &mut wk, &mut r[k],
                );
                note_drift(out, p, d2, wk);
            } else if COMBINE {
                // the second half kick starts from the mid-step velocity and spin that the
                // first half left in the body
                if self.combine.kick.is_some() {
                    (v[k], omega[k]) = (r[k].v, r[k].omega);
                }
                self.combine.combine_and_kick_with(
                    self.combine.net(p),
                    r[k].radius,
                    recip[k],
                    &mut v[k],
                    &mut omega[k],
                    &mut force[k],
                    &mut torque[k],
                );
            } else if DRIFT {
                let d2 = self.shared.kick_and_drift(
                    recip[k],
                    s_build[k],
                    force[k],
                    torque[k],
                    &mut s[k],
                    &mut v[k],
                    &mut omega[k],
                    &mut r[k],
                );
                note_drift(out, p, d2, omega[k]);
            }
        }
    }
}

/// The cell of a step after its advance: `H(t + dt)` and the inverse of the mid-step `H`.
#[derive(Clone, Copy)]
struct CellStep {
    h1: Mat2,
    h_mid_inv: Mat2,
}

/// Advances the cell by one step under `l` (stage 1, cell part).
fn advance_cell(state: &mut SimState, l: &Mat2) -> SimResult<CellStep> {
    advance_cell_of(&mut state.cell, l, state.dt, state.step)
}

/// Advances `cell` by `dt` under `l` at step `step` (named in the error).
fn advance_cell_of(cell: &mut Cell, l: &Mat2, dt: f64, step: u64) -> SimResult<CellStep> {
    let h0 = cell.h;
    cell.advance(l, dt);
    let h1 = cell.h;
    let h_mid_inv = ((h0 + h1) * 0.5).try_inverse().ok_or_else(|| {
        SimError::InvalidPacking(format!("cell matrix became singular at step {step}"))
    })?;
    Ok(CellStep { h1, h_mid_inv })
}

/// The cell advanced by one step under `l`, and its step, without advancing the state's: the
/// bits of [`advance_cell`], and its error for a singular mid-step matrix.
fn cell_ahead(state: &SimState, l: &Mat2) -> SimResult<(Cell, CellStep)> {
    let mut next = state.cell.clone();
    let step = advance_cell_of(&mut next, l, state.dt, state.step)?;
    Ok((next, step))
}

/// `M = (I + dt/2 L)^-1` of the second half kick (identity if singular).
fn second_kick_matrix(l: &Mat2, dt: f64) -> Mat2 {
    (Mat2::identity() + l * (0.5 * dt))
        .try_inverse()
        .unwrap_or_else(Mat2::identity)
}

/// What every disk of the first half of the step reads besides its own state.
struct DriftInputs<'a> {
    s_build: &'a [Vec2],
    l: Mat2,
    h1: Mat2,
    h_mid_inv: Mat2,
    dt: f64,
}

impl<'a> DriftInputs<'a> {
    /// The inputs of a step under `l` whose cell advanced to `cell`.
    fn new(neighbors: &'a NeighborList, l: &Mat2, cell: CellStep, dt: f64) -> Self {
        DriftInputs {
            s_build: &neighbors.s_build,
            l: *l,
            h1: cell.h1,
            h_mid_inv: cell.h_mid_inv,
            dt,
        }
    }

    /// The constants of the vector per-disk passes: these drift inputs, after the second half
    /// kick `(dt, M)` of the ending step (unused by a first half alone).
    #[cfg(target_arch = "x86_64")]
    fn vector_constants(&self, (kick_dt, m): (f64, Mat2)) -> crate::fused_avx2::FusedConstants {
        crate::fused_avx2::FusedConstants {
            kick_dt,
            m,
            l: self.l,
            h_mid_inv: self.h_mid_inv,
            h1: self.h1,
            dt: self.dt,
        }
    }

    /// First half kick, drift and body refresh of a disk of reciprocal mass and moment of
    /// inertia `[1/m, 1/I]`, position `s_build` at the last rebuild, net force `f` and torque
    /// `t`, written on components (the operations of the matrix and vector products, in their
    /// order). Returns its squared displacement since the neighbour list was built.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn kick_and_drift(
        &self,
        [inv_m, inv_i]: [f64; 2],
        s_build: Vec2,
        f: Vec2,
        t: f64,
        s: &mut Vec2,
        v: &mut Vec2,
        omega: &mut f64,
        body: &mut Body,
    ) -> f64 {
        let (l, h, h1, half_dt) = (&self.l, &self.h_mid_inv, &self.h1, 0.5 * self.dt);
        let (vx, vy) = (v.x, v.y);
        let lvx = l[(0, 0)] * vx + l[(0, 1)] * vy;
        let lvy = l[(1, 0)] * vx + l[(1, 1)] * vy;
        let vkx = vx + (f.x * inv_m - lvx) * half_dt;
        let vky = vy + (f.y * inv_m - lvy) * half_dt;
        *v = Vec2::new(vkx, vky);
        *omega += half_dt * t * inv_i;
        let sx = s.x + (h[(0, 0)] * vkx + h[(0, 1)] * vky) * self.dt;
        let sy = s.y + (h[(1, 0)] * vkx + h[(1, 1)] * vky) * self.dt;
        *s = Vec2::new(sx, sy);
        body.r = Vec2::new(
            h1[(0, 0)] * sx + h1[(0, 1)] * sy,
            h1[(1, 0)] * sx + h1[(1, 1)] * sy,
        );
        body.v = *v;
        body.omega = *omega;
        let (dx, dy) = (sx - s_build.x, sy - s_build.y);
        let ex = h1[(0, 0)] * dx + h1[(0, 1)] * dy;
        let ey = h1[(1, 0)] * dx + h1[(1, 1)] * dy;
        ex * ex + ey * ey
    }
}

/// Folds disk `p`'s squared displacement `d2` and spin into a range's
/// `(largest squared displacement, first non-finite disk)`.
#[inline(always)]
fn note_drift(out: &mut (f64, Option<usize>), p: usize, d2: f64, omega: f64) {
    if d2.is_nan() || !omega.is_finite() {
        out.1.get_or_insert(p);
    } else if d2 > out.0 {
        out.0 = d2;
    }
}

/// Combines two ranges' `(largest squared displacement, first non-finite disk)` exactly.
fn worst_drift(a: (f64, Option<usize>), b: (f64, Option<usize>)) -> (f64, Option<usize>) {
    (
        a.0.max(b.0),
        match (a.1, b.1) {
            (Some(x), Some(y)) => Some(x.min(y)),
            (x, y) => x.or(y),
        },
    )
}

/// What every disk of the force combination reads besides its own state.
struct CombineInputs<'a> {
    recip: &'a [[f64; 2]],
    /// The blocks' force sums ([`Engine::contact_forces`]).
    sums: &'a [Accumulated],
    /// Their layout; `None` only before any force pass (then there are no sums).
    layout: Option<&'a crate::force_blocks::ForceBlocks>,
    kick: Option<(f64, Mat2)>,
}

impl CombineInputs<'_> {
    /// Disk `p`'s net sums from the blocks' buffers (zero before any force pass).
    #[inline(always)]
    fn net(&self, p: usize) -> Accumulated {
        match self.layout {
            Some(layout) => layout.disk_sum(self.sums, p),
            None => Accumulated::default(),
        }
    }

    /// Net force and torque of a disk of net sums `sum` (its entries in the blocks' sums,
    /// added in block order), radius `radius` and `[1/m, 1/I]`, and, with a kick `(dt, M)`,
    /// its second half kick `v' <- M (v' + dt/2 F/m)`, `omega += dt/2 T/I`, written on
    /// components (the operations of the matrix and vector products, in their order).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn combine_and_kick_with(
        &self,
        sum: Accumulated,
        radius: f64,
        [inv_m, inv_i]: [f64; 2],
        v: &mut Vec2,
        omega: &mut f64,
        force: &mut Vec2,
        torque: &mut f64,
    ) {
        let t = -radius * sum.ft_sum;
        *force = sum.force;
        *torque = t;
        if let Some((dt, m)) = self.kick {
            let c = 0.5 * dt * inv_m;
            let (wx, wy) = (v.x + sum.force.x * c, v.y + sum.force.y * c);
            *v = Vec2::new(
                m[(0, 0)] * wx + m[(0, 1)] * wy,
                m[(1, 0)] * wx + m[(1, 1)] * wy,
            );
            *omega += 0.5 * dt * t * inv_i;
        }
    }
}

/// The cell-independent part of a state used by tests: physical positions `H s`.
pub fn positions(state: &SimState) -> Vec<Vec2> {
    state.particles.s.iter().map(|s| state.cell.h * s).collect()
}

/// `L` that leaves the cell unchanged.
pub fn no_deformation() -> Mat2 {
    Mat2::zeros()
}
