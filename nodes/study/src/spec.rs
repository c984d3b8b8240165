//! The study file (TOML): which campaign's specimen and investigation point, which probes, the
//! tight reference, the knobs to sweep and the error bound the defaults must keep. Unknown keys
//! are refused; every value is checked and an error names the field and the allowed range.
//!
//! Units as in the campaign file: the scene's `P`, `d` and `t0 = sqrt(m/P)`; ramp rates in P
//! per t0; tolerances in the units of `EquilibriumCriteria`; compression positive.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

/// A study field outside its range.
#[derive(Debug, thiserror::Error)]
#[error("study field `{field}` = {value} is invalid: allowed {allowed}")]
pub struct StudyFieldError {
    /// Dotted path of the field (`sweep[2].values[0]`).
    pub field: String,
    /// The value given.
    pub value: String,
    /// The allowed range.
    pub allowed: String,
}

/// Shorthand for a [`StudyFieldError`].
pub fn bad(
    field: &str,
    value: impl std::fmt::Display,
    allowed: impl Into<String>,
) -> anyhow::Error {
    StudyFieldError {
        field: field.to_string(),
        value: value.to_string(),
        allowed: allowed.into(),
    }
    .into()
}

/// Every knob a study can sweep, by the name used in the study file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Knob {
    /// Time-step factor `c` of `dt = c sqrt(m_min/K_N)` (`time_step.c`). Values above the
    /// estimated stability limit are run with the override, to find where the method fails.
    #[serde(rename = "time_step.c")]
    TimeStep,
    /// Probe ramp rate, P per t0 (`probes.ramp_rate`); the inertia number of the ramp is about
    /// `4 rate / kappa`.
    #[serde(rename = "probes.ramp_rate")]
    RampRate,
    /// All four equilibrium tolerances at once (`equilibrium.all`).
    #[serde(rename = "equilibrium.all")]
    ToleranceAll,
    /// Force tolerance, P d (`equilibrium.force`).
    #[serde(rename = "equilibrium.force")]
    ToleranceForce,
    /// Torque tolerance, P d^2 (`equilibrium.torque`).
    #[serde(rename = "equilibrium.torque")]
    ToleranceTorque,
    /// Stress tolerance, P (`equilibrium.stress`).
    #[serde(rename = "equilibrium.stress")]
    ToleranceStress,
    /// Kinetic over elastic energy (`equilibrium.kinetic`).
    #[serde(rename = "equilibrium.kinetic")]
    ToleranceKinetic,
    /// Servo law by registry name (`servo.law`, string values).
    #[serde(rename = "servo.law")]
    ServoLaw,
    /// Servo closed-loop time constant in control periods (`servo.relax_periods`).
    #[serde(rename = "servo.relax_periods")]
    RelaxPeriods,
    /// Modulus the servo gains are scaled with, in K_N (`servo.modulus_over_kn`).
    #[serde(rename = "servo.modulus_over_kn")]
    ServoModulus,
    /// Steps per control period of the lock step (`servo.control_period`).
    #[serde(rename = "servo.control_period")]
    ControlPeriod,
    /// Damping ratio `zeta` (`material.zeta`).
    #[serde(rename = "material.zeta")]
    Zeta,
    /// Probe amplitude: norm of dsigma in units of P (`probes.amplitude`); the error is the
    /// departure of `deps` from the elastic `S dsigma`, and a probe whose elastic strain is
    /// under the noise of the zero-amplitude control probe is below the noise floor.
    #[serde(rename = "probes.amplitude")]
    Amplitude,
    /// Number of disks (`specimen.particles`): a specimen per value and seed; the finite-size
    /// effect on pi, xi and E_P, with error bars over the seeds.
    #[serde(rename = "specimen.particles")]
    Particles,
    /// Factor on the servo's integral term during a probe, [0, 1] (`probes.integral_factor`;
    /// 0: a proportional servo that does not overshoot the final target).
    #[serde(rename = "probes.integral_factor")]
    IntegralFactor,
}

impl Knob {
    /// The name used in the study file.
    pub fn name(self) -> &'static str {
        match self {
            Knob::TimeStep => "time_step.c",
            Knob::RampRate => "probes.ramp_rate",
            Knob::ToleranceAll => "equilibrium.all",
            Knob::ToleranceForce => "equilibrium.force",
            Knob::ToleranceTorque => "equilibrium.torque",
            Knob::ToleranceStress => "equilibrium.stress",
            Knob::ToleranceKinetic => "equilibrium.kinetic",
            Knob::ServoLaw => "servo.law",
            Knob::RelaxPeriods => "servo.relax_periods",
            Knob::ServoModulus => "servo.modulus_over_kn",
            Knob::ControlPeriod => "servo.control_period",
            Knob::Zeta => "material.zeta",
            Knob::Amplitude => "probes.amplitude",
            Knob::Particles => "specimen.particles",
            Knob::IntegralFactor => "probes.integral_factor",
        }
    }

    /// A file-name-safe form of the name (`time_step_c`).
    pub fn file_stem(self) -> String {
        self.name().replace('.', "_")
    }

    /// Whether the knob takes string values.
    pub fn is_textual(self) -> bool {
        matches!(self, Knob::ServoLaw)
    }
}

/// A value of a knob: a number or (for `servo.law`) a name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum KnobValue {
    /// A number.
    Number(f64),
    /// A name.
    Text(String),
}

impl std::fmt::Display for KnobValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            KnobValue::Number(v) => write!(f, "{v}"),
            KnobValue::Text(s) => write!(f, "{s}"),
        }
    }
}

impl KnobValue {
    /// The number, or an error naming `field`.
    pub fn number(&self, field: &str) -> Result<f64> {
        match self {
            KnobValue::Number(v) => Ok(*v),
            KnobValue::Text(s) => Err(bad(field, format!("\"{s}\""), "a number")),
        }
    }
}

/// One sweep: a knob and its settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    /// The knob.
    pub knob: Knob,
    /// Its settings, in the order they are run and charted.
    pub values: Vec<KnobValue>,
    /// Seeds of the specimens (only `specimen.particles`; default: the campaign's seed).
    #[serde(default)]
    pub seeds: Vec<u64>,
    /// What the other knobs are set to: the campaign's settings (`baseline`, default: the
    /// error then includes theirs) or the reference's (`reference`: the error is this knob's
    /// alone and tends to zero at the reference value, which shows its order of convergence).
    #[serde(default)]
    pub from: SweepBase,
}

/// The settings a sweep varies one knob of.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SweepBase {
    /// The campaign's settings.
    #[default]
    Baseline,
    /// The reference's settings.
    Reference,
}

/// The probes run at every setting: a sub-rose of the campaign's definitions (DESIGN §3.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StudyProbes {
    /// Directions, uniformly from the +dsigma11 axis, 1..=64.
    pub directions: u32,
    /// Levels `k` of norm `k 2 sqrt(2) P 1e-3`, each 1..=100.
    pub levels: Vec<u32>,
    /// Run the zero-amplitude control probe (its |deps| is the noise of a probe's duration).
    pub control: bool,
}

impl Default for StudyProbes {
    fn default() -> Self {
        StudyProbes {
            directions: 8,
            levels: vec![4],
            control: true,
        }
    }
}

/// The tight reference every setting is compared with, relative to the campaign's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Reference {
    /// Time-step factor of the reference, (0, 1].
    pub c: f64,
    /// Ramp rate of the reference as a fraction of the campaign's, (0, 1].
    pub ramp_rate_factor: f64,
    /// Equilibrium tolerances of the reference as a fraction of the campaign's, (0, 1].
    pub tolerance_factor: f64,
    /// Steps per control period of the reference, >= 1.
    pub control_period: u64,
}

impl Default for Reference {
    fn default() -> Self {
        Reference {
            c: 0.05,
            ramp_rate_factor: 0.25,
            tolerance_factor: 0.1,
            control_period: 1,
        }
    }
}

/// The modelled cost of a probe set in a campaign, in steps: the steps plus, per servo
/// command, the lock-step exchange with the servo process expressed in steps of the specimen.
/// Defaults: the blocking round trip and the engine's cost per particle-step measured in
/// BENCHMARKS.md.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CostModel {
    /// Cost of one servo command, microseconds, >= 0: the lock-step round trip with a servo
    /// process, or, for a servo composed into the simulator, the stress and the law it
    /// evaluates (0: commands free).
    pub round_trip_us: f64,
    /// Engine time per particle-step, nanoseconds, > 0.
    pub particle_step_ns: f64,
}

impl Default for CostModel {
    fn default() -> Self {
        CostModel {
            round_trip_us: 50.0,
            particle_step_ns: 35.0,
        }
    }
}

impl CostModel {
    /// The cost of one servo command in steps of a specimen of `particles` disks.
    pub fn command_steps(&self, particles: usize) -> f64 {
        self.round_trip_us * 1e3 / (self.particle_step_ns * particles.max(1) as f64)
    }
}

/// The study file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyFile {
    /// Study name (names the run directory's files), `[a-z][a-z0-9_]*`.
    pub name: String,
    /// Output directory (relative to the study file's directory unless absolute).
    pub output: PathBuf,
    /// The campaign file that defines the specimen, the contact law, the loading and the
    /// baseline settings (relative to the study file's directory unless absolute).
    pub campaign: PathBuf,
    /// Index of the investigation point (into the campaign's stress ratios).
    #[serde(default)]
    pub point: usize,
    /// Error bound of the defaults: the largest aggregate relative error of `deps` a default
    /// may have, (0, 1). Default 0.01 (1% of |deps|).
    #[serde(default = "default_bound")]
    pub bound: f64,
    /// Probes run in parallel (each on one engine thread), 1..=64. Default: the cores.
    #[serde(default)]
    pub workers: Option<usize>,
    /// Stop a setting at its first failed or unconverged probe (the rest are skipped): a
    /// setting past a method's limit then costs one probe, not a probe set.
    #[serde(default = "default_true")]
    pub stop_on_failure: bool,
    /// The cost model the defaults are chosen with.
    #[serde(default)]
    pub cost: CostModel,
    /// The probes.
    #[serde(default)]
    pub probes: StudyProbes,
    /// The reference.
    #[serde(default)]
    pub reference: Reference,
    /// The sweeps.
    #[serde(default)]
    pub sweep: Vec<Sweep>,
}

fn default_bound() -> f64 {
    0.01
}

fn default_true() -> bool {
    true
}

impl StudyFile {
    /// Reads a study file; `output` and `campaign` are taken relative to its directory.
    pub fn load(path: &Path) -> Result<StudyFile> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading study file {}", path.display()))?;
        let mut file: StudyFile =
            toml::from_str(&text).with_context(|| format!("study file {}", path.display()))?;
        if let Some(dir) = path.parent() {
            if file.output.is_relative() {
                file.output = dir.join(&file.output);
            }
            if file.campaign.is_relative() {
                file.campaign = dir.join(&file.campaign);
            }
        }
        file.validate()?;
        Ok(file)
    }

    /// Checks every field that does not need the campaign.
    pub fn validate(&self) -> Result<()> {
        let token = |s: &str| {
            let mut c = s.chars();
            matches!(c.next(), Some(x) if x.is_ascii_lowercase())
                && s.chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        };
        if !token(&self.name) {
            return Err(bad("name", &self.name, "[a-z][a-z0-9_]*"));
        }
        if !(self.bound > 0.0 && self.bound < 1.0) {
            return Err(bad("bound", self.bound, "(0, 1): a relative error of deps"));
        }
        if let Some(w) = self.workers
            && !(1..=64).contains(&w)
        {
            return Err(bad("workers", w, "1..=64"));
        }
        if !(self.cost.round_trip_us.is_finite() && self.cost.round_trip_us >= 0.0) {
            return Err(bad(
                "cost.round_trip_us",
                self.cost.round_trip_us,
                ">= 0 microseconds",
            ));
        }
        if !(self.cost.particle_step_ns.is_finite() && self.cost.particle_step_ns > 0.0) {
            return Err(bad(
                "cost.particle_step_ns",
                self.cost.particle_step_ns,
                "> 0 nanoseconds",
            ));
        }
        let p = &self.probes;
        if !(1..=64).contains(&p.directions) {
            return Err(bad("probes.directions", p.directions, "1..=64"));
        }
        for (k, l) in p.levels.iter().enumerate() {
            if !(1..=100).contains(l) {
                return Err(bad(&format!("probes.levels[{k}]"), l, "1..=100"));
            }
        }
        if p.levels.is_empty() {
            return Err(bad("probes.levels", "[]", "at least one level"));
        }
        let r = &self.reference;
        let unit = |field: &str, v: f64| -> Result<()> {
            if v > 0.0 && v <= 1.0 {
                Ok(())
            } else {
                Err(bad(field, v, "(0, 1]"))
            }
        };
        unit("reference.c", r.c)?;
        unit("reference.ramp_rate_factor", r.ramp_rate_factor)?;
        unit("reference.tolerance_factor", r.tolerance_factor)?;
        if r.control_period == 0 {
            return Err(bad("reference.control_period", 0, ">= 1 step"));
        }
        for (i, s) in self.sweep.iter().enumerate() {
            let field = format!("sweep[{i}].values");
            if s.values.is_empty() {
                return Err(bad(&field, "[]", "at least one setting"));
            }
            if !s.seeds.is_empty() && s.knob != Knob::Particles {
                return Err(bad(
                    &format!("sweep[{i}].seeds"),
                    format!("{:?}", s.seeds),
                    "only for knob specimen.particles",
                ));
            }
            for (k, v) in s.values.iter().enumerate() {
                check_value(s.knob, v, &format!("{field}[{k}]"))?;
            }
        }
        if self.sweep.is_empty() {
            bail!("study file has no [[sweep]]: nothing to run");
        }
        Ok(())
    }
}

/// Checks one setting of a knob against the knob's range.
pub fn check_value(knob: Knob, v: &KnobValue, field: &str) -> Result<()> {
    if knob.is_textual() {
        return match v {
            KnobValue::Text(name) => dem_servo::ServoLaw::by_name(name, 1.0, 1.0)
                .map(|_| ())
                .map_err(|_| bad(field, name, "a servo law: pi or parrinello_rahman")),
            KnobValue::Number(x) => Err(bad(field, x, "a servo law name")),
        };
    }
    let x = v.number(field)?;
    let (lo, hi, what) = match knob {
        Knob::TimeStep => (
            1e-4,
            2.0,
            "dt factor c (above the limit: run to find the blow-up)",
        ),
        Knob::RampRate => (1e-9, 100.0, "P per t0"),
        Knob::ToleranceAll
        | Knob::ToleranceForce
        | Knob::ToleranceTorque
        | Knob::ToleranceStress
        | Knob::ToleranceKinetic => (1e-16, 1.0, "relative tolerance"),
        Knob::RelaxPeriods => (0.05, 1e6, "control periods"),
        Knob::ServoModulus => (1e-6, 1e3, "modulus / K_N"),
        Knob::ControlPeriod => (1.0, 100_000.0, "steps (an integer)"),
        Knob::Zeta => (0.0, 10.0, "damping ratio"),
        Knob::Amplitude => (1e-12, 1.0, "norm of dsigma / P"),
        Knob::Particles => (50.0, 200_000.0, "disks (an integer)"),
        Knob::IntegralFactor => (0.0, 1.0, "factor on the servo's integral term"),
        Knob::ServoLaw => return Ok(()),
    };
    if !(x.is_finite() && x >= lo && x <= hi) {
        return Err(bad(field, x, format!("[{lo:e}, {hi:e}] ({what})")));
    }
    if matches!(knob, Knob::ControlPeriod | Knob::Particles) && x.fract() != 0.0 {
        return Err(bad(field, x, format!("an integer in [{lo}, {hi}]")));
    }
    Ok(())
}
