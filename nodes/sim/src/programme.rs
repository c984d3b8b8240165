//! The loading programme in-process (DESIGN §3, steps 1-2): preparation of a specimen by
//! stress-controlled isotropic compression of a random gas (lubricated "A" or frictional "B"),
//! equilibration, and biaxial compression, each driven by a servo law of `dem-servo` in lock
//! step with the engine (one command per control period).
//!
//! Units: the scene's pressure `P`, mean diameter `d` and the time unit `t0 = sqrt(m/P)`
//! (`m` the mass of a disk of diameter `d`); every rate is given as an inertia number
//! `gamma = eps_dot t0`. Compression positive.

use dem_servo::{ComponentMode, Observation, ServoLaw, Targets, velocity_gradient};
use serde::{Deserialize, Serialize};

use crate::cell::mat_from_rows;
use crate::diagnostics::{self, EquilibriumCriteria, EquilibriumReport};
use crate::engine::{Engine, SimState};
use crate::error::{SimError, SimResult, require_positive};
use crate::gas::GasSpec;
use crate::oscillation::{OscillationState, OscillationWatch};
use crate::params::{ContactLaw, DampingModel, TimeStep};
use crate::stress::stress_components;

/// Scales of a scene: pressure `P` (force/length), mean diameter `d`, areal density `rho`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Scale {
    /// Confining pressure `P`, force/length (2D).
    pub pressure: f64,
    /// Mean diameter `d` (length).
    pub diameter: f64,
    /// Areal density `rho`.
    pub density: f64,
}

impl Default for Scale {
    fn default() -> Self {
        Scale {
            pressure: 1.0,
            diameter: 1.0,
            density: 1.0,
        }
    }
}

impl Scale {
    /// Mass of a disk of diameter `d`: `rho pi d^2 / 4`.
    pub fn typical_mass(&self) -> f64 {
        self.density * std::f64::consts::PI * self.diameter * self.diameter / 4.0
    }

    /// Time unit `t0 = sqrt(m / P)`.
    pub fn time_unit(&self) -> f64 {
        (self.typical_mass() / self.pressure).sqrt()
    }
}

/// One of the paper's specimen families (Table 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Family {
    /// Lubricated preparation, kappa = 1e3.
    A3,
    /// Lubricated preparation, kappa = 1e4.
    A4,
    /// Lubricated preparation, kappa = 1e5.
    A5,
    /// Frictional preparation, kappa = 1e3.
    B3,
    /// Frictional preparation, kappa = 1e4.
    B4,
    /// Frictional preparation, kappa = 1e5.
    B5,
}

impl Family {
    /// `kappa = K_N / P`.
    pub fn kappa(self) -> f64 {
        match self {
            Family::A3 | Family::B3 => 1e3,
            Family::A4 | Family::B4 => 1e4,
            Family::A5 | Family::B5 => 1e5,
        }
    }

    /// Whether the isotropic compression is run with `mu = 0` ("numerically lubricated").
    pub fn lubricated(self) -> bool {
        matches!(self, Family::A3 | Family::A4 | Family::A5)
    }

    /// Parses `A3` ... `B5`.
    pub fn parse(name: &str) -> SimResult<Self> {
        Ok(match name {
            "A3" => Family::A3,
            "A4" => Family::A4,
            "A5" => Family::A5,
            "B3" => Family::B3,
            "B4" => Family::B4,
            "B5" => Family::B5,
            other => {
                return Err(SimError::invalid(
                    "family",
                    other,
                    "one of A3, A4, A5, B3, B4, B5",
                ));
            }
        })
    }
}

/// Servo settings: law by registry name, relaxation time, control period, rate cap.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoSpec {
    /// Law name in the `dem-servo` registry (`pi`, `parrinello_rahman`).
    pub law: String,
    /// Closed-loop time constant, in control periods (the affine response of the packing to a
    /// cell strain is instantaneous, so the loop may be fast; below ~2 periods it oscillates).
    pub relax_periods: f64,
    /// Modulus used to scale the gains, in units of `K_N`.
    pub modulus_over_kn: f64,
    /// Steps per control period (the servo is consulted once per period).
    pub control_period: u64,
}

impl Default for ServoSpec {
    fn default() -> Self {
        ServoSpec {
            law: "pi".into(),
            relax_periods: 20.0,
            modulus_over_kn: 0.5,
            control_period: 10,
        }
    }
}

impl ServoSpec {
    /// Builds the law with gains for the given law/scale and a rate cap (inertia number).
    pub fn build(
        &self,
        law: &ContactLaw,
        scale: &Scale,
        dt: f64,
        max_inertia: f64,
    ) -> SimResult<ServoLaw> {
        require_positive("servo.relax_periods", self.relax_periods)?;
        require_positive("servo.modulus_over_kn", self.modulus_over_kn)?;
        require_positive("servo.max_inertia", max_inertia)?;
        if self.control_period == 0 {
            return Err(SimError::invalid("servo.control_period", 0, ">= 1 step"));
        }
        let t0 = scale.time_unit();
        let tau = self.relax_periods * self.control_period as f64 * dt;
        let mut servo = ServoLaw::by_name(&self.law, self.modulus_over_kn * law.kn, tau)
            .map_err(|e| SimError::invalid("servo.law", &self.law, e.to_string()))?;
        servo.set_max_rate(max_inertia / t0);
        Ok(servo)
    }
}

/// A fork of a biaxial test: the index of the stress ratio reached and the sample there.
pub type Fork = (usize, Sample);

/// One point of a loading curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Step number.
    pub step: u64,
    /// Time, in units of `t0`.
    pub time: f64,
    /// Small strain of the stage `[e11, e22, e12]`, compression positive.
    pub strain: [f64; 3],
    /// Volumetric strain `e11 + e22`, compression positive.
    pub volumetric_strain: f64,
    /// Stress `[s11, s22, s12]` / P, compression positive.
    pub stress: [f64; 3],
    /// `q/p = (s22 - s11) / (s22 + s11)`.
    pub q_over_p: f64,
    /// Coordination number over all disks.
    pub z: f64,
    /// Coordination number of the non-rattlers.
    pub z_star: f64,
    /// Solid fraction.
    pub solid_fraction: f64,
}

/// A specimen under servo control: engine state, servo law and targets. Serialisable as a
/// whole, so a checkpoint of a `Lab` continues bit-identically, servo state included.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Lab {
    /// The engine state.
    pub sim: SimState,
    /// The servo law with its internal state.
    pub servo: ServoLaw,
    /// Control targets.
    pub targets: Targets,
    /// Steps per control period.
    pub control_period: u64,
    /// Scales of the scene.
    pub scale: Scale,
    /// Servo commands issued so far.
    pub commands: u64,
    /// Settings of the servo-oscillation detector run at every control boundary
    /// ([`crate::oscillation`]); `oscillation.enabled = false` turns it off. Serde default:
    /// checkpoints written before it existed load with the defaults.
    #[serde(default)]
    pub oscillation: OscillationWatch,
    /// Running state of the detector (not serialised: it only reads the trajectory).
    #[serde(skip)]
    oscillation_state: OscillationState,
    #[serde(skip)]
    engine: Engine,
    /// Stress of the last measured state, keyed by step, time and list build (a pass over the
    /// contacts is not repeated for the same state).
    #[serde(skip)]
    stress_cache: Option<([u64; 3], [f64; 3])>,
}

/// Kind name of a `Lab` checkpoint.
pub const LAB_CHECKPOINT: &str = "lab";

/// What answers the control boundaries of a stage: `command(targets, observation)` returns the
/// strain rate `[e11, e22, e12]` (1/time, compression positive) for the coming period. The lab's
/// own servo law ([`InProcess`]) or a servo in another process over the lock step; the
/// arithmetic of a stage is the same either way, so both give bit-identical trajectories.
pub trait Controller {
    /// The strain rate for the period starting at `obs`.
    fn command(&mut self, targets: &Targets, obs: &Observation) -> SimResult<[f64; 3]>;

    /// Scales the integral term of the servo law by `factor` in [0, 1] from the next command
    /// on (1: the plain law): what a probe with `integral_factor` < 1 asks of its controller.
    /// A controller that cannot do it refuses any factor but 1, naming the field.
    fn set_integral_factor(&mut self, factor: f64) -> SimResult<()> {
        if factor == 1.0 {
            Ok(())
        } else {
            Err(SimError::invalid(
                "probes.integral_factor",
                factor,
                "1 with this controller (it cannot change the servo law's gains): run the \
                 probes with the servo law in process (dem-study)",
            ))
        }
    }

    /// Called at the control boundary that ends each period (to publish the state, report
    /// progress or stop); an error ends the stage. Does nothing by default.
    fn after_period(&mut self, _lab: &mut Lab) -> SimResult<()> {
        Ok(())
    }
}

/// The lab's own servo law, run in this process (a copy taken at the start of a stage and put
/// back at its end by the `Lab` methods that use it).
pub struct InProcess(pub ServoLaw);

impl Controller for InProcess {
    fn command(&mut self, targets: &Targets, obs: &Observation) -> SimResult<[f64; 3]> {
        Ok(self.0.command(targets, obs))
    }

    fn set_integral_factor(&mut self, factor: f64) -> SimResult<()> {
        self.0
            .set_integral_factor(factor)
            .map_err(|e| SimError::invalid("probes.integral_factor", factor, e.to_string()))
    }
}

impl Lab {
    /// A lab around `sim`.
    pub fn new(
        sim: SimState,
        servo: ServoLaw,
        targets: Targets,
        control_period: u64,
        scale: Scale,
    ) -> Self {
        Lab {
            sim,
            servo,
            targets,
            control_period: control_period.max(1),
            scale,
            commands: 0,
            oscillation: OscillationWatch::default(),
            oscillation_state: OscillationState::default(),
            engine: Engine::new(),
            stress_cache: None,
        }
    }

    /// The engine (for its blow-up limits and counters).
    pub fn engine_mut(&mut self) -> &mut Engine {
        &mut self.engine
    }

    /// Current Love-Weber stress `[s11, s22, s12]` (force/length, compression positive).
    pub fn stress(&mut self) -> SimResult<[f64; 3]> {
        self.engine.ensure_ready(&mut self.sim)?;
        let key = [
            self.sim.step,
            self.sim.time.to_bits(),
            self.sim.neighbors.builds,
        ];
        if let Some((k, stress)) = self.stress_cache
            && k == key
        {
            return Ok(stress);
        }
        let stress = stress_components(&self.sim);
        self.stress_cache = Some((key, stress));
        Ok(stress)
    }

    /// One control period: measure, ask the servo, take `control_period` steps.
    pub fn control_step(&mut self) -> SimResult<[f64; 3]> {
        self.with_own_servo(|lab, ctl| lab.control_step_with(|t, o| ctl.command(t, o)))
    }

    /// Runs `stage` with the lab's own servo law as the controller, and keeps the law's state.
    fn with_own_servo<T>(
        &mut self,
        stage: impl FnOnce(&mut Lab, &mut InProcess) -> SimResult<T>,
    ) -> SimResult<T> {
        let mut ctl = InProcess(self.servo.clone());
        let out = stage(self, &mut ctl);
        self.servo = ctl.0;
        out
    }

    /// One control period with `ctl`: [`Lab::control_step_with`], then
    /// [`Controller::after_period`]. Returns the stress measured at the start of the period.
    pub fn period(&mut self, ctl: &mut dyn Controller) -> SimResult<[f64; 3]> {
        let stress = self.control_step_with(|t, o| ctl.command(t, o))?;
        ctl.after_period(self)?;
        Ok(stress)
    }

    /// What the servo is told at the current control boundary.
    pub fn observation(&mut self) -> SimResult<Observation> {
        let stress = self.stress()?;
        Ok(Observation {
            step: self.sim.step,
            time: self.sim.time,
            stress,
            period: self.control_period as f64 * self.sim.dt,
        })
    }

    /// One control period with an external controller: `controller(targets, observation)`
    /// returns the strain rate `[e11, e22, e12]` (1/time, compression positive) for the coming
    /// period — a servo law in this process or one in another process over the lock step. The
    /// arithmetic is the same either way, so both give bit-identical trajectories.
    ///
    /// Every stage passes through here, so this is where the servo-oscillation detector
    /// ([`Lab::oscillation`], [`crate::oscillation`]) watches the stress error of each
    /// stress-controlled component. When it fires, [`SimError::ServoOscillation`] (or, when
    /// the packing goes on oscillating with the cell held still, [`SimError::BlowUp`] naming
    /// `time_step.c`) is returned before the controller is asked: the lab stays at that
    /// control boundary, in a consistent state. The detector only reads, so it changes no
    /// trajectory.
    pub fn control_step_with(
        &mut self,
        controller: impl FnOnce(&Targets, &Observation) -> SimResult<[f64; 3]>,
    ) -> SimResult<[f64; 3]> {
        let obs = self.observation()?;
        if let Some(found) = self.oscillation_state.observe(
            &self.oscillation,
            &self.targets,
            &obs,
            self.control_period,
            self.scale.pressure,
        )? {
            return Err(crate::oscillation::error(
                &found,
                &self.oscillation,
                &self.servo,
                &self.sim,
                &self.engine,
                obs.period,
                self.control_period,
                self.scale.pressure,
            ));
        }
        let rate = controller(&self.targets, &obs)?;
        self.oscillation_state.commanded(rate, obs.period);
        self.commands += 1;
        let l = mat_from_rows(velocity_gradient(rate));
        self.engine.run(&mut self.sim, &l, self.control_period)?;
        Ok(obs.stress)
    }

    /// Equilibrium measures of the current state against the current targets.
    pub fn equilibrium(&mut self) -> SimResult<EquilibriumReport> {
        let stress = self.stress()?;
        let err = self.targets.max_stress_error(&stress);
        Ok(EquilibriumReport::measure(
            &self.sim,
            err,
            self.scale.pressure,
            self.scale.diameter,
        ))
    }

    /// A loading-curve sample of the current state.
    pub fn sample(&mut self) -> SimResult<Sample> {
        let stress = self.stress()?;
        let p = self.scale.pressure;
        let strain = self.sim.cell.strain();
        let coord = diagnostics::coordination(&self.sim);
        Ok(Sample {
            step: self.sim.step,
            time: self.sim.time / self.scale.time_unit(),
            strain,
            volumetric_strain: strain[0] + strain[1],
            stress: [stress[0] / p, stress[1] / p, stress[2] / p],
            q_over_p: (stress[1] - stress[0]) / (stress[1] + stress[0]),
            z: coord.z,
            z_star: coord.z_star,
            solid_fraction: diagnostics::solid_fraction(&self.sim),
        })
    }

    /// Runs control periods until the equilibrium criteria hold (checked every `check_every`
    /// steps) or `max_steps` are spent. The lab keeps its state either way.
    pub fn equilibrate(
        &mut self,
        criteria: &EquilibriumCriteria,
        max_steps: u64,
        check_every: u64,
    ) -> SimResult<EquilibriumReport> {
        self.with_own_servo(|lab, ctl| lab.equilibrate_with(ctl, criteria, max_steps, check_every))
    }

    /// [`Lab::equilibrate`] with an external controller.
    pub fn equilibrate_with(
        &mut self,
        ctl: &mut dyn Controller,
        criteria: &EquilibriumCriteria,
        max_steps: u64,
        check_every: u64,
    ) -> SimResult<EquilibriumReport> {
        criteria.validate()?;
        let start = self.sim.step;
        let check_every = check_every.max(self.control_period);
        let mut next_check = start;
        loop {
            if self.sim.step >= next_check {
                let report = self.equilibrium()?;
                if report.meets(criteria) {
                    return Ok(report);
                }
                if self.sim.step - start >= max_steps {
                    // a net force of the contact-force scale that never decays is the chatter
                    // of a time step above the packing's limit (crate::stability_probe)
                    let hint = if report.force > 0.1 {
                        "; a net force of the order of the contact forces that does not decay is the chatter of a time step above the packing's stability limit: lower `time_step.c` (stability_probe::measure_critical_c measures the limit)"
                    } else {
                        ""
                    };
                    return Err(SimError::NotConverged {
                        stage: "equilibration".into(),
                        steps: self.sim.step - start,
                        detail: format!(
                            "force {:.3e} (tol {:.1e}) torque {:.3e} (tol {:.1e}) stress {:.3e} (tol {:.1e}) kinetic {:.3e} (tol {:.1e}){hint}",
                            report.force,
                            criteria.force,
                            report.torque,
                            criteria.torque,
                            report.stress,
                            criteria.stress,
                            report.kinetic,
                            criteria.kinetic
                        ),
                    });
                }
                next_check = self.sim.step + check_every;
            }
            self.period(ctl)?;
        }
    }
}

/// Preparation of a specimen (DESIGN §3.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PreparationSpec {
    /// The gas.
    pub gas: GasSpec,
    /// `kappa = K_N / P`.
    pub kappa: f64,
    /// `K_T / K_N`.
    pub kt_over_kn: f64,
    /// Friction coefficient after preparation (and during it, unless lubricated).
    pub mu: f64,
    /// `mu = 0` during the isotropic compression (family A).
    pub lubricated: bool,
    /// Damping ratio `zeta`.
    pub zeta: f64,
    /// Global or per-pair dashpot.
    pub damping: DampingModel,
    /// Scales (pressure, diameter, density).
    pub scale: Scale,
    /// Time step factor.
    pub time_step: TimeStep,
    /// Verlet skin, in units of `d`.
    pub skin: f64,
    /// Servo settings.
    pub servo: ServoSpec,
    /// Largest inertia number of the compression (rate cap of the servo).
    pub compression_inertia: f64,
    /// Equilibrium criteria at the end of the preparation.
    pub equilibrium: EquilibriumCriteria,
    /// Step budget of each of the compression and equilibration stages.
    pub max_steps: u64,
    /// Steps between equilibrium checks.
    pub check_every: u64,
    /// Blocks of the force pass of the specimen's state
    /// ([`crate::neighbors::NeighborList::set_force_blocks_count`]): part of the arithmetic,
    /// so a recipe names it. Specs written before it existed read back as
    /// [`crate::force_blocks::LEGACY_FORCE_BLOCKS`], the count they ran with.
    #[serde(default = "legacy_force_blocks")]
    pub force_blocks: usize,
}

/// The block count of a spec written before it named one.
fn legacy_force_blocks() -> usize {
    crate::force_blocks::LEGACY_FORCE_BLOCKS
}

impl PreparationSpec {
    /// The paper's settings for a family, with `n` disks and a seed.
    pub fn family(family: Family, n: usize, seed: u64) -> Self {
        PreparationSpec {
            gas: GasSpec {
                particles: n,
                seed,
                ..GasSpec::default()
            },
            kappa: family.kappa(),
            kt_over_kn: 1.0,
            mu: 0.3,
            lubricated: family.lubricated(),
            zeta: 0.9,
            damping: DampingModel::Global,
            scale: Scale::default(),
            time_step: TimeStep::default(),
            skin: 0.1,
            servo: ServoSpec::default(),
            compression_inertia: 1e-2,
            equilibrium: EquilibriumCriteria::default(),
            max_steps: 5_000_000,
            check_every: 500,
            force_blocks: crate::force_blocks::FORCE_BLOCKS,
        }
    }

    /// The contact law of the specimen (with its final friction).
    pub fn contact_law(&self) -> SimResult<ContactLaw> {
        require_positive("kappa", self.kappa)?;
        require_positive("kt_over_kn", self.kt_over_kn)?;
        let kn = self.kappa * self.scale.pressure;
        let law = ContactLaw {
            kn,
            kt: self.kt_over_kn * kn,
            mu: self.mu,
            zeta: self.zeta,
            typical_mass: self.scale.typical_mass(),
            damping: self.damping,
        };
        law.validate()?;
        Ok(law)
    }
}

/// What the preparation produced.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PreparationReport {
    /// Steps of the isotropic compression (until the stress first reached `P`).
    pub compression_steps: u64,
    /// Steps of the equilibration(s).
    pub equilibration_steps: u64,
    /// Equilibrium measures at the end.
    pub equilibrium: EquilibriumReport,
    /// Coordination at the end.
    pub coordination: diagnostics::Coordination,
    /// Solid fraction at the end.
    pub solid_fraction: f64,
    /// Time step factor `c` and its estimated stability limit.
    pub c: f64,
    /// The estimated stability limit of `c`.
    pub c_limit: f64,
}

/// Builds the gas, compresses it isotropically to `P` under stress control and equilibrates
/// it; for a lubricated (A) specimen friction is restored afterwards and the specimen
/// re-equilibrated. `progress` is called with `(stage, step)` from time to time.
pub fn prepare(
    spec: &PreparationSpec,
    progress: impl FnMut(&str, u64),
) -> SimResult<(Lab, PreparationReport)> {
    let lab = spec.initial_lab()?;
    let mut ctl = InProcess(lab.servo.clone());
    let (mut lab, report) = prepare_with(lab, &mut ctl, spec, progress)?;
    lab.servo = ctl.0;
    Ok((lab, report))
}

impl PreparationSpec {
    /// The gas of the specimen in a lab under isotropic stress targets `P`, with the time step
    /// and the servo law (gains, compression rate cap) of the preparation: what
    /// [`prepare_with`] starts from, and what a servo in another process must be built like.
    pub fn initial_lab(&self) -> SimResult<Lab> {
        require_positive("skin", self.skin)?;
        require_positive("compression_inertia", self.compression_inertia)?;
        let final_law = self.contact_law()?;
        let mut law = final_law;
        if self.lubricated {
            law.mu = 0.0;
        }
        let (particles, cell) = self.gas.generate()?;
        let estimate = crate::stability::estimate(&final_law, particles.min_mass());
        let dt = self
            .time_step
            .dt(&final_law, particles.min_mass(), estimate.c_limit)?;
        let mut sim = SimState::new(particles, cell, law, dt, self.skin * self.scale.diameter)?;
        sim.neighbors.set_force_blocks_count(self.force_blocks)?;
        let servo = self
            .servo
            .build(&final_law, &self.scale, dt, self.compression_inertia)?;
        let p = self.scale.pressure;
        Ok(Lab::new(
            sim,
            servo,
            Targets::stress(p, p, 0.0),
            self.servo.control_period,
            self.scale,
        ))
    }
}

/// [`prepare`] from `lab` (made by [`PreparationSpec::initial_lab`]) with an external
/// controller.
pub fn prepare_with(
    mut lab: Lab,
    ctl: &mut dyn Controller,
    spec: &PreparationSpec,
    mut progress: impl FnMut(&str, u64),
) -> SimResult<(Lab, PreparationReport)> {
    let final_law = spec.contact_law()?;
    let estimate = crate::stability::estimate(&final_law, lab.sim.particles.min_mass());
    let p = spec.scale.pressure;
    // compression: until the mean stress first reaches P
    let start = lab.sim.step;
    loop {
        let s = lab.period(ctl)?;
        if 0.5 * (s[0] + s[1]) >= p {
            break;
        }
        if lab.sim.step - start > spec.max_steps {
            return Err(SimError::NotConverged {
                stage: "isotropic compression".into(),
                steps: lab.sim.step - start,
                detail: format!(
                    "mean stress {:.4e} P has not reached P",
                    0.5 * (s[0] + s[1]) / p
                ),
            });
        }
        if lab.commands.is_multiple_of(200) {
            progress("compression", lab.sim.step);
        }
    }
    let compression_steps = lab.sim.step - start;
    progress("equilibration", lab.sim.step);
    let eq_start = lab.sim.step;
    let mut equilibrium =
        lab.equilibrate_with(ctl, &spec.equilibrium, spec.max_steps, spec.check_every)?;
    if spec.lubricated {
        lab.sim.law.set_friction(final_law.mu)?;
        progress("equilibration with friction", lab.sim.step);
        equilibrium =
            lab.equilibrate_with(ctl, &spec.equilibrium, spec.max_steps, spec.check_every)?;
    }
    let report = PreparationReport {
        compression_steps,
        equilibration_steps: lab.sim.step - eq_start,
        equilibrium,
        coordination: diagnostics::coordination(&lab.sim),
        solid_fraction: diagnostics::solid_fraction(&lab.sim),
        c: spec.time_step.c,
        c_limit: estimate.c_limit,
    };
    Ok((lab, report))
}

/// Biaxial compression (DESIGN §3.2): `sigma11 = P` by the servo, `eps22` at a constant rate,
/// `sigma12 = 0`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BiaxialSpec {
    /// Inertia number of the axial strain rate, `gamma = eps_dot_22 t0` (paper: <= 1e-4).
    pub inertia: f64,
    /// Rate cap of the servo-controlled components, as an inertia number.
    pub servo_max_inertia: f64,
    /// Stop at this axial strain (compression positive).
    pub max_axial_strain: f64,
    /// Stop when `sigma22/sigma11` reaches this ratio (if given).
    pub stop_stress_ratio: Option<f64>,
    /// Steps between samples of the loading curve.
    pub record_every: u64,
}

impl Default for BiaxialSpec {
    fn default() -> Self {
        BiaxialSpec {
            inertia: 1e-4,
            servo_max_inertia: 5e-4,
            max_axial_strain: 0.02,
            stop_stress_ratio: None,
            record_every: 2000,
        }
    }
}

impl Lab {
    /// Runs biaxial compression from the current state (a new strain reference), calling
    /// `on_sample` with every recorded sample; returns the loading curve.
    pub fn biaxial(
        &mut self,
        spec: &BiaxialSpec,
        on_sample: impl FnMut(&Sample),
    ) -> SimResult<Vec<Sample>> {
        self.with_own_servo(|lab, ctl| {
            lab.biaxial_with(ctl, spec, on_sample, &[], |_, _| Ok(()))
                .map(|(curve, _)| curve)
        })
    }

    /// [`Lab::biaxial`] with an external controller and investigation points: each time the
    /// stress ratio `s22/s11` first reaches the next of `fork_ratios` (increasing, > 1),
    /// `on_fork(index, lab)` is called with the lab at that control boundary (to checkpoint a
    /// fork) and loading continues. Returns the curve and the forks reached, `(index, sample)`.
    /// The stage ends at `max_axial_strain` or `stop_stress_ratio`, whichever comes first.
    pub fn biaxial_with(
        &mut self,
        ctl: &mut dyn Controller,
        spec: &BiaxialSpec,
        mut on_sample: impl FnMut(&Sample),
        fork_ratios: &[f64],
        mut on_fork: impl FnMut(usize, &mut Lab) -> SimResult<()>,
    ) -> SimResult<(Vec<Sample>, Vec<Fork>)> {
        for (k, w) in fork_ratios.windows(2).enumerate() {
            if w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater) {
                return Err(SimError::invalid(
                    format!("fork_ratios[{}]", k + 1),
                    w[1],
                    format!("increasing: > fork_ratios[{k}] = {}", w[0]),
                ));
            }
        }
        if let Some(r) = fork_ratios.first()
            && !(*r > 1.0 && r.is_finite())
        {
            return Err(SimError::invalid("fork_ratios[0]", r, "finite and > 1"));
        }
        require_positive("inertia", spec.inertia)?;
        require_positive("max_axial_strain", spec.max_axial_strain)?;
        if spec.inertia > 1e-2 {
            return Err(SimError::invalid(
                "inertia",
                spec.inertia,
                "(0, 1e-2]: quasi-static loading (the paper uses <= 1e-4)",
            ));
        }
        if let Some(r) = spec.stop_stress_ratio
            && !(r > 1.0 && r.is_finite())
        {
            return Err(SimError::invalid("stop_stress_ratio", r, "finite and > 1"));
        }
        let t0 = self.scale.time_unit();
        let p = self.scale.pressure;
        self.servo.set_max_rate(spec.servo_max_inertia / t0);
        self.targets = Targets::biaxial(p, spec.inertia / t0);
        self.sim.cell.reset_reference();
        let record_every = spec.record_every.max(self.control_period);
        let mut curve = vec![self.sample()?];
        on_sample(&curve[0]);
        let mut forks = Vec::new();
        let mut next = self.sim.step + record_every;
        loop {
            let s = self.period(ctl)?;
            // forks test the stress of the boundary just reached (cached for the next command)
            let boundary = self.stress()?;
            if let Some(&ratio) = fork_ratios.get(forks.len())
                && boundary[1] >= ratio * boundary[0]
            {
                let index = forks.len();
                let sample = self.sample()?;
                on_fork(index, self)?;
                on_sample(&sample);
                curve.push(sample);
                forks.push((index, sample));
            }
            if self.sim.step >= next {
                let sample = self.sample()?;
                on_sample(&sample);
                curve.push(sample);
                next = self.sim.step + record_every;
            }
            let eps22 = self.sim.cell.strain()[1];
            let ratio_reached = spec.stop_stress_ratio.is_some_and(|r| s[1] >= r * s[0]);
            if eps22 >= spec.max_axial_strain || ratio_reached {
                let sample = self.sample()?;
                on_sample(&sample);
                curve.push(sample);
                return Ok((curve, forks));
            }
        }
    }

    /// Holds the current stress (`sigma11`, `sigma22` at their present values, `sigma12 = 0`)
    /// until equilibrated: the fork of an investigation point.
    pub fn hold_current_stress(&mut self) -> SimResult<()> {
        let s = self.stress()?;
        let target = |mode: ComponentMode, now: f64| match mode {
            ComponentMode::Stress(t) => t,
            ComponentMode::StrainRate(_) => now,
        };
        self.targets = Targets::stress(
            target(self.targets.modes[0], s[0]),
            target(self.targets.modes[1], s[1]),
            0.0,
        );
        Ok(())
    }
}
