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
//! (element-wise writes, maxima), so results are bit-identical for any number of threads.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::cell::{Cell, Mat2, Vec2};

use crate::error::{SimError, SimResult};
use crate::forces::{Accumulated, Body, ForceInputs, WorstOverlap, contact_forces_accumulate};
use crate::neighbors::NeighborList;
use crate::params::ContactLaw;
use crate::particles::Particles;

/// Particles per parallel task of the sums over particles (fixed, for thread-count
/// independence: the chunks fix the summation order of e.g. the kinetic stress).
pub const PARTICLE_CHUNK: usize = 1024;

/// Particles per parallel task of the time step's per-particle passes (kick, drift, the
/// combination of the force blocks). Their results are per particle, or exact maxima and
/// minima, so the chunk size changes no bit; small chunks balance two threads.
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

/// Pair blocks of the force stage: fixed, so that the summation order (and hence every bit
/// of the result) does not depend on the number of threads; at most this many threads work
/// on the pair loop at once.
pub const FORCE_BLOCKS: usize = 2;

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
    acc: Vec<Accumulated>,
    /// Blow-up limits (configurable).
    pub limits: BlowUpLimits,
    last_kinetic: Option<(u64, f64)>,
    /// Neighbour-list rebuilds done by this engine.
    pub rebuilds: u64,
}

impl Engine {
    /// An engine with default blow-up limits.
    pub fn new() -> Self {
        Self::default()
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

            self.forces_and_kick(state, None).map_err(|e| match e {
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

    /// Contact forces, net force and torque of every disk and, with `kick = Some((dt, M))`,
    /// the second half kick `v' <- M (v' + dt/2 F/m)`, `omega += dt/2 T/I`.
    ///
    /// The pair list is cut into [`FORCE_BLOCKS`] contiguous blocks, a number fixed
    /// independently of the thread count. Each block accumulates the net forces of its pairs
    /// into its own buffer, in pair order (blocks run in parallel when threads are available);
    /// each disk then adds the blocks' buffers in block order. The arithmetic is the same for
    /// any number of threads, so results are bit-identical.
    fn forces_and_kick(
        &mut self,
        state: &mut SimState,
        kick: Option<(f64, Mat2)>,
    ) -> SimResult<f64> {
        let SimState {
            particles,
            cell,
            law,
            neighbors,
            step,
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
        let n = particles.len();
        let m = neighbors.pairs.len();
        let block = m.div_ceil(FORCE_BLOCKS).max(1);
        self.acc.resize(FORCE_BLOCKS * n, Accumulated::default());
        let particles_ref: &Particles = particles;
        let worst = self
            .acc
            .par_chunks_mut(n.max(1))
            .zip(neighbors.pairs.par_chunks(block))
            .zip(neighbors.ut.par_chunks_mut(block))
            .zip(neighbors.fnorm.par_chunks_mut(block))
            .zip(neighbors.ftan.par_chunks_mut(block))
            .enumerate()
            .map(|(b, ((((acc, pairs), ut), fnorm), ftan))| {
                let mut w =
                    contact_forces_accumulate(&inputs, particles_ref, pairs, ut, fnorm, ftan, acc);
                w.pair += b * block;
                w
            })
            .reduce(WorstOverlap::default, crate::forces::worse);
        // blocks beyond the last non-empty one (fewer pairs than blocks) hold no pairs
        let used = m.div_ceil(block).min(FORCE_BLOCKS);
        for acc in self.acc.chunks_mut(n.max(1)).skip(used) {
            acc.iter_mut().for_each(|a| *a = Accumulated::default());
        }
        if worst.ratio.is_nan() || worst.ratio > self.limits.max_overlap {
            let p = neighbors.pairs[worst.pair];
            return Err(SimError::BlowUp {
                step: *step,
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
        self.combine_and_kick(state, kick);
        Ok(worst.ratio)
    }

    /// Net force and torque of every disk from the blocks' buffers (added in block order) and
    /// the second half kick.
    fn combine_and_kick(&mut self, state: &mut SimState, kick: Option<(f64, Mat2)>) {
        let Particles {
            radius,
            v,
            omega,
            force,
            torque,
            ..
        } = &mut state.particles;
        let n = radius.len();
        let (acc, recip) = (&self.acc, &self.reciprocals);
        v.par_chunks_mut(KICK_CHUNK)
            .zip(omega.par_chunks_mut(KICK_CHUNK))
            .zip(force.par_chunks_mut(KICK_CHUNK))
            .zip(torque.par_chunks_mut(KICK_CHUNK))
            .enumerate()
            .for_each(|(chunk, (((v, omega), force), torque))| {
                let base = chunk * KICK_CHUNK;
                for k in 0..v.len() {
                    let p = base + k;
                    let mut sum = acc[p];
                    for b in 1..FORCE_BLOCKS {
                        let a = acc[b * n + p];
                        sum.force += a.force;
                        sum.ft_sum += a.ft_sum;
                    }
                    let t = -radius[p] * sum.ft_sum;
                    force[k] = sum.force;
                    torque[k] = t;
                    if let Some((dt, m)) = kick {
                        let [inv_m, inv_i] = recip[p];
                        v[k] = m * (v[k] + sum.force * (0.5 * dt * inv_m));
                        omega[k] += 0.5 * dt * t * inv_i;
                    }
                }
            });
    }

    /// Advances `state` by one step under the velocity gradient `l` (1/time, compression
    /// negative on the diagonal: `L = -eps_dot`).
    pub fn step(&mut self, state: &mut SimState, l: &Mat2) -> SimResult<StepReport> {
        self.ensure_ready(state)?;
        let dt = state.dt;
        // 1. integration, first half: kick, cell, drift
        let h0 = state.cell.h;
        state.cell.advance(l, dt);
        let h1 = state.cell.h;
        let h_mid_inv = ((h0 + h1) * 0.5).try_inverse().ok_or_else(|| {
            SimError::InvalidPacking(format!(
                "cell matrix became singular at step {}",
                state.step
            ))
        })?;
        let l = *l;
        let r_max = self.r_max;
        let (max_disp2, nan_at) = {
            let Particles {
                s,
                v,
                omega,
                force,
                torque,
                ..
            } = &mut state.particles;
            let s_build = &state.neighbors.s_build;
            let recip = &self.reciprocals;
            let r = &mut self.bodies;
            s.par_chunks_mut(KICK_CHUNK)
                .zip(v.par_chunks_mut(KICK_CHUNK))
                .zip(omega.par_chunks_mut(KICK_CHUNK))
                .zip(r.par_chunks_mut(KICK_CHUNK))
                .enumerate()
                .map(|(chunk, (((s, v), omega), r))| {
                    let base = chunk * KICK_CHUNK;
                    let mut worst = 0.0f64;
                    let mut nan_at: Option<usize> = None;
                    for k in 0..s.len() {
                        let p = base + k;
                        let [inv_m, inv_i] = recip[p];
                        let vk = v[k] + (force[p] * inv_m - l * v[k]) * (0.5 * dt);
                        v[k] = vk;
                        omega[k] += 0.5 * dt * torque[p] * inv_i;
                        s[k] += h_mid_inv * vk * dt;
                        let body = &mut r[k];
                        body.r = h1 * s[k];
                        body.v = vk;
                        body.omega = omega[k];
                        let d2 = (h1 * (s[k] - s_build[p])).norm_squared();
                        if d2.is_nan() || !omega[k].is_finite() {
                            nan_at.get_or_insert(p);
                        } else if d2 > worst {
                            worst = d2;
                        }
                    }
                    (worst, nan_at)
                })
                .reduce(
                    || (0.0, None),
                    |a, b| {
                        (
                            a.0.max(b.0),
                            match (a.1, b.1) {
                                (Some(x), Some(y)) => Some(x.min(y)),
                                (x, y) => x.or(y),
                            },
                        )
                    },
                )
        };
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
        // 2. neighbour search
        let mut report = StepReport::default();
        if state.neighbors.needs_rebuild(&state.cell, max_disp2, r_max) {
            state.neighbors.rebuild(&mut state.particles, &state.cell)?;
            self.update_positions(state);
            self.rebuilds += 1;
            report.rebuilt = true;
        }
        // 3. contact detection and forces
        // 4. integration, second half (fused with the force stage)
        let m = (Mat2::identity() + l * (0.5 * dt))
            .try_inverse()
            .unwrap_or_else(Mat2::identity);
        report.worst_overlap = self.forces_and_kick(state, Some((dt, m)))?;
        state.step += 1;
        state.time += dt;
        // 5. kinetic-energy jump check
        if self.limits.check_every > 0 && state.step.is_multiple_of(self.limits.check_every) {
            self.check_kinetic_jump(state)?;
        }
        Ok(report)
    }

    /// Runs `steps` steps at a constant velocity gradient.
    pub fn run(&mut self, state: &mut SimState, l: &Mat2, steps: u64) -> SimResult<()> {
        for _ in 0..steps {
            self.step(state, l)?;
        }
        Ok(())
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

/// The cell-independent part of a state used by tests: physical positions `H s`.
pub fn positions(state: &SimState) -> Vec<Vec2> {
    state.particles.s.iter().map(|s| state.cell.h * s).collect()
}

/// `L` that leaves the cell unchanged.
pub fn no_deformation() -> Mat2 {
    Mat2::zeros()
}
