//! The campaign file (TOML): what a user writes to describe the paper's experiment, with the
//! family presets of the paper's Table 1 that every field can override, resolved into the
//! specs of the sim jobs. Unknown keys are refused; every value is checked against its range
//! and an error names the field (`probes.ramp_rate`), the value and the allowed range.
//!
//! Units: the scene's pressure `P`, mean diameter `d` and time unit `t0 = sqrt(m/P)`; rates are
//! inertia numbers (`gamma = eps_dot t0`) or P per t0; compression positive; stress ratios are
//! `sigma22 / sigma11` (the paper's `Q/P`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use dem_sim::diagnostics::EquilibriumCriteria;
use dem_sim::gas::GasSpec;
use dem_sim::params::{DampingModel, TimeStep};
use dem_sim::probe::ProbeSpec;
use dem_sim::programme::{BiaxialSpec, Family, PreparationSpec, Scale, ServoSpec};
use serde::{Deserialize, Serialize};

/// A campaign field with a value outside its range.
#[derive(Debug, thiserror::Error)]
#[error("campaign field `{field}` = {value} is invalid: allowed {allowed}")]
pub struct FieldError {
    /// Dotted path of the field.
    pub field: String,
    /// The value given.
    pub value: String,
    /// The allowed range.
    pub allowed: String,
}

fn bad(field: &str, value: impl std::fmt::Display, allowed: impl Into<String>) -> anyhow::Error {
    FieldError {
        field: field.to_string(),
        value: value.to_string(),
        allowed: allowed.into(),
    }
    .into()
}

fn within(field: &str, v: f64, lo: f64, hi: f64, why: &str) -> Result<f64> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(v)
    } else {
        Err(bad(field, v, format!("[{lo:e}, {hi:e}] ({why})")))
    }
}

/// The specimen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SpecimenSection {
    /// Number of disks, 50..=200000.
    pub particles: usize,
    /// Seed of the gas.
    pub seed: u64,
    /// Smallest diameter / d, (0, 1].
    pub d_min: f64,
    /// Largest diameter / d, [d_min, 3].
    pub d_max: f64,
    /// Solid fraction of the initial gas, (0, 0.55].
    pub gas_solid_fraction: f64,
}

impl Default for SpecimenSection {
    fn default() -> Self {
        SpecimenSection {
            particles: 1000,
            seed: 1,
            d_min: 0.7,
            d_max: 1.3,
            gas_solid_fraction: 0.45,
        }
    }
}

/// The contact law; `None` takes the family preset.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MaterialSection {
    /// `kappa = K_N / P`, [10, 1e7].
    pub kappa: Option<f64>,
    /// `K_T / K_N`, (0, 10].
    pub kt_over_kn: Option<f64>,
    /// Friction coefficient, [0, 10].
    pub mu: Option<f64>,
    /// Damping ratio `zeta`, [0, 10].
    pub zeta: Option<f64>,
    /// `mu = 0` during the isotropic compression (family A).
    pub lubricated: Option<bool>,
}

/// Preparation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PreparationSection {
    /// Largest inertia number of the isotropic compression, (0, 0.1].
    pub compression_inertia: f64,
    /// Step budget of each preparation stage, >= 1000.
    pub max_steps: u64,
    /// Steps between equilibrium checks, >= 1.
    pub check_every: u64,
}

impl Default for PreparationSection {
    fn default() -> Self {
        PreparationSection {
            compression_inertia: 1e-2,
            max_steps: 5_000_000,
            check_every: 500,
        }
    }
}

/// Biaxial loading; `inertia` `None` takes the preset (1e-4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BiaxialSection {
    /// Inertia number of the axial strain rate `gamma`, (0, 1e-2] (paper: <= 1e-4).
    pub inertia: Option<f64>,
    /// Rate cap of the servo-controlled components (inertia number), (0, 0.1].
    pub servo_max_inertia: f64,
    /// End of the loading curve, axial strain, (0, 0.5].
    pub max_axial_strain: f64,
    /// Steps between loading-curve samples, >= 1.
    pub record_every: u64,
}

impl Default for BiaxialSection {
    fn default() -> Self {
        BiaxialSection {
            inertia: None,
            servo_max_inertia: 5e-4,
            max_axial_strain: 0.02,
            record_every: 2000,
        }
    }
}

/// Investigation points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InvestigationSection {
    /// Stress ratios `sigma22/sigma11`, increasing, each in (1, 20]; `None` takes the preset
    /// (Table 1: 1.2, 1.4, 1.6, 1.8; A5: 1.8, 1.9).
    pub stress_ratios: Option<Vec<f64>>,
    /// Tolerances of the fine equilibration are the `[equilibrium]` ones divided by this,
    /// [1, 1000] (DESIGN §5: 10).
    pub fine_factor: f64,
    /// Step budget of the fine equilibration, >= 1000.
    pub max_steps: u64,
    /// Steps between checks, >= 1.
    pub check_every: u64,
}

/// Stress probes (DESIGN §3.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProbesSection {
    /// Directions, 1..=64, uniformly from the +dsigma11 axis counter-clockwise (16: 22.5 deg).
    pub directions: u32,
    /// Levels `k` of the small set, norm `k 2 sqrt(2) P 1e-3`, each in 1..=100.
    pub levels: Vec<u32>,
    /// Levels of the large set, norm `k 2 sqrt(2) P 1e-2`, each in 1..=100; `None` takes the
    /// preset (B: 1..=4, A: none).
    pub large_levels: Option<Vec<u32>>,
    /// One zero-amplitude control probe per point (same ramp time as level 1, same hold).
    pub control: bool,
    /// Ramp rate of the stress norm, P per t0, (0, 100]; `None`: `0.25 kappa gamma`, so that
    /// the elastic strain rate of the ramp is about the loading inertia number.
    pub ramp_rate: Option<f64>,
    /// Step budget of a probe (ramp and hold), >= 100.
    pub max_steps: u64,
    /// Steps between checks of the hold, >= 1.
    pub check_every: u64,
    /// The control probe (which starts in equilibrium) lasts at least this many steps, so that
    /// it measures creep and noise over a probe's duration, 0..=max_steps.
    pub control_steps: u64,
    /// Factor on the servo's integral term during a probe, [0, 1] (1: the plain PI law; 0: a
    /// proportional servo that approaches the final target without overshooting it, see
    /// docs/speed_accuracy.md). Values below 1 need a servo law run in the probe's own process
    /// (`dem-study`); campaign workers (lock step or composed) refuse them at the first probe. Left
    /// out of the serialised form at 1, so a campaign without it keeps its identity digest.
    #[serde(skip_serializing_if = "is_one")]
    pub integral_factor: f64,
}

fn is_one(v: &f64) -> bool {
    *v == 1.0
}

impl Default for ProbesSection {
    fn default() -> Self {
        ProbesSection {
            directions: 16,
            levels: (1..=12).collect(),
            large_levels: None,
            control: true,
            ramp_rate: None,
            max_steps: 400_000,
            check_every: 200,
            control_steps: 3000,
            integral_factor: 1.0,
        }
    }
}

/// Workers and output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Sim workers (each a dem-sim with its dem-servo), 1..=64.
    pub workers: usize,
    /// Allow more workers than cores (each worker runs about one core; the orchestrator warns).
    pub oversubscribe: bool,
    /// Record each worker's topics to MCAP (`mcap/`).
    pub record: bool,
    /// Composition mode: each local worker's servo law runs inside its simulator's process
    /// (no `dem-servo` process, no lock-step round trip; results are bit-identical).
    pub compose_servo: bool,
    /// Publish (and, with `record`, record) the particle and contact snapshots every this
    /// many control periods of every stage and probe, 0..=1e9 (0: only at investigation
    /// points).
    pub snapshot_every: u64,
    /// Remote workers reached over DDS (`[[run.remote]]`), besides the `workers` local ones.
    pub remote: Vec<RemoteSection>,
}

impl Default for RunSection {
    fn default() -> Self {
        RunSection {
            workers: 2,
            oversubscribe: false,
            record: true,
            compose_servo: false,
            snapshot_every: 0,
            remote: Vec::new(),
        }
    }
}

/// One remote worker (`[[run.remote]]`): a `dem-bridge worker --name NAME` on another host
/// (beside its own `dem-sim --serve` and `dem-servo`), reached over DDS through a local
/// `dem-bridge link`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RemoteSection {
    /// The worker's name, a ROS 2 name token (`[a-z][a-z0-9_]*`): its DDS services are
    /// `rq/dem/<name>/jobsRequest` etc. Unique in the campaign.
    pub name: String,
    /// DDS domain id, 0..=232 (default: `ROS_DOMAIN_ID`, else 0).
    #[serde(default)]
    pub domain_id: Option<u16>,
    /// Seconds without a heartbeat after which the worker is declared lost, [0.5, 600]
    /// (default 3): its job is re-queued.
    #[serde(default = "default_deadline")]
    pub deadline_s: f64,
    /// Seconds to wait for the worker to answer when its link starts, [1, 3600] (default 30).
    #[serde(default = "default_connect")]
    pub connect_s: f64,
}

fn default_deadline() -> f64 {
    3.0
}

fn default_connect() -> f64 {
    30.0
}

/// A remote worker of a resolved campaign.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RemoteWorker {
    /// Its name.
    pub name: String,
    /// DDS domain id.
    pub domain_id: u16,
    /// Heartbeat deadline, seconds.
    pub deadline_s: f64,
    /// Wait for the worker at the start of its link, seconds.
    pub connect_s: f64,
}

/// The campaign file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignFile {
    /// Campaign name: the run id of its topics, a ROS 2 name token (`[a-z][a-z0-9_]*`).
    pub name: String,
    /// Family preset: A3, A4, A5, B3, B4, B5 (Table 1).
    pub family: String,
    /// Output directory (relative to the campaign file's directory unless absolute).
    pub output: PathBuf,
    /// The specimen.
    #[serde(default)]
    pub specimen: SpecimenSection,
    /// The contact law (overrides of the preset).
    #[serde(default)]
    pub material: MaterialSection,
    /// Equilibrium tolerances (DESIGN §5) of the preparation and of the probes.
    #[serde(default)]
    pub equilibrium: EquilibriumCriteria,
    /// Time-step factor and override.
    #[serde(default)]
    pub time_step: TimeStep,
    /// The servo of every worker.
    #[serde(default)]
    pub servo: ServoSpec,
    /// Preparation.
    #[serde(default)]
    pub preparation: PreparationSection,
    /// Biaxial loading.
    #[serde(default)]
    pub biaxial: BiaxialSection,
    /// Investigation points.
    #[serde(default)]
    pub investigation: InvestigationSection,
    /// Probes.
    #[serde(default)]
    pub probes: ProbesSection,
    /// Workers and output.
    #[serde(default)]
    pub run: RunSection,
}

impl Default for InvestigationSection {
    fn default() -> Self {
        InvestigationSection {
            stress_ratios: None,
            fine_factor: 10.0,
            max_steps: 2_000_000,
            check_every: 500,
        }
    }
}

/// One probe of a rose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProbeKey {
    /// Investigation point index (into the stress ratios).
    pub point: usize,
    /// Direction index `j` (angle `j * 360/directions` deg from +dsigma11).
    pub direction: u32,
    /// Level `k` (0: the zero-amplitude control probe).
    pub level: u32,
    /// Whether the level is of the large set (`k 2 sqrt(2) P 1e-2`).
    pub large: bool,
}

impl ProbeKey {
    /// A file-name-safe id: `p1_d03_k05`, `p1_d03_K02` (large set), `p1_control`.
    pub fn id(&self) -> String {
        if self.level == 0 {
            format!("p{}_control", self.point)
        } else if self.large {
            format!("p{}_d{:02}_K{:02}", self.point, self.direction, self.level)
        } else {
            format!("p{}_d{:02}_k{:02}", self.point, self.direction, self.level)
        }
    }
}

/// A campaign with every preset applied and every value checked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Resolved {
    /// Campaign name (run id).
    pub name: String,
    /// Family preset used.
    pub family: String,
    /// Output directory (absolute or relative to the working directory).
    pub output: PathBuf,
    /// The preparation job's spec.
    pub preparation: PreparationSpec,
    /// The biaxial job's spec.
    pub biaxial: BiaxialSpec,
    /// Investigation stress ratios.
    pub stress_ratios: Vec<f64>,
    /// Criteria of the fine equilibration.
    pub fine: EquilibriumCriteria,
    /// Budget and check interval of the fine equilibration.
    pub hold_max_steps: u64,
    /// Steps between checks of the fine equilibration.
    pub hold_check_every: u64,
    /// Probe settings as given (with presets applied).
    pub probes: ProbesSection,
    /// Large levels (preset applied).
    pub large_levels: Vec<u32>,
    /// Ramp rate, P per t0.
    pub ramp_rate: f64,
    /// Local workers.
    pub workers: usize,
    /// Remote workers (over DDS); they come after the local ones in the pool. Left out of the
    /// serialised form when empty, so a campaign without them keeps its identity digest.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub remote: Vec<RemoteWorker>,
    /// Record MCAP logs.
    pub record: bool,
    /// Local workers run their servo law in the simulator's process. Left out of the
    /// serialised form when false (it changes no result).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub compose_servo: bool,
    /// Snapshots every this many control periods (0: only at investigation points). Left out
    /// of the serialised form when 0 (it changes no result).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub snapshot_every: u64,
    /// Warnings (e.g. more workers than cores).
    pub warnings: Vec<String>,
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

/// Whether `name` is a ROS 2 name token `[a-z][a-z0-9_]*` without `__` or a trailing `_`.
fn is_token(name: &str) -> bool {
    let mut chars = name.chars();
    matches!(chars.next(), Some(c) if c.is_ascii_lowercase())
        && name
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        && !name.contains("__")
        && !name.ends_with('_')
}

impl CampaignFile {
    /// Reads a campaign file; its `output` is taken relative to the file's directory.
    pub fn load(path: &Path) -> Result<CampaignFile> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading campaign file {}", path.display()))?;
        let mut file: CampaignFile =
            toml::from_str(&text).with_context(|| format!("campaign file {}", path.display()))?;
        if file.output.is_relative()
            && let Some(dir) = path.parent()
        {
            file.output = dir.join(&file.output);
        }
        Ok(file)
    }

    /// Parses a campaign from TOML text (`output` as written).
    pub fn parse(text: &str) -> Result<CampaignFile> {
        Ok(toml::from_str(text)?)
    }

    /// Applies the presets and checks every field.
    pub fn resolve(&self) -> Result<Resolved> {
        if !is_token(&self.name) {
            return Err(bad(
                "name",
                &self.name,
                "a ROS 2 name token: [a-z][a-z0-9_]*, no `__`, no trailing `_`",
            ));
        }
        let family = Family::parse(&self.family)
            .map_err(|_| bad("family", &self.family, "one of A3, A4, A5, B3, B4, B5"))?;
        if self.output.as_os_str().is_empty() {
            return Err(bad("output", "\"\"", "a directory path"));
        }
        let sp = &self.specimen;
        if !(50..=200_000).contains(&sp.particles) {
            return Err(bad("specimen.particles", sp.particles, "50..=200000"));
        }
        within("specimen.d_min", sp.d_min, 1e-3, 1.0, "diameter / d")?;
        within("specimen.d_max", sp.d_max, sp.d_min, 3.0, ">= d_min")?;
        if !(sp.gas_solid_fraction > 0.0 && sp.gas_solid_fraction <= 0.55) {
            return Err(bad(
                "specimen.gas_solid_fraction",
                sp.gas_solid_fraction,
                "(0, 0.55]",
            ));
        }
        let m = &self.material;
        let kappa = within(
            "material.kappa",
            m.kappa.unwrap_or(family.kappa()),
            10.0,
            1e7,
            "K_N / P",
        )?;
        let kt = m.kt_over_kn.unwrap_or(1.0);
        if !(kt > 0.0 && kt <= 10.0) {
            return Err(bad("material.kt_over_kn", kt, "(0, 10]"));
        }
        let mu = within("material.mu", m.mu.unwrap_or(0.3), 0.0, 10.0, "friction")?;
        let zeta = within("material.zeta", m.zeta.unwrap_or(0.9), 0.0, 10.0, "damping")?;
        let lubricated = m.lubricated.unwrap_or(family.lubricated());
        let eq = self.equilibrium;
        for (field, v) in [
            ("equilibrium.force", eq.force),
            ("equilibrium.torque", eq.torque),
            ("equilibrium.stress", eq.stress),
            ("equilibrium.kinetic", eq.kinetic),
        ] {
            // below ~1e-13 relative, round-off of sums of O(1) forces dominates: unreachable
            within(
                field,
                v,
                1e-12,
                1.0,
                "relative tolerance above round-off (1e-12) and at most 1",
            )?;
        }
        within("time_step.c", self.time_step.c, 1e-4, 2.0, "dt factor")?;
        let sv = &self.servo;
        dem_servo::ServoLaw::by_name(&sv.law, 1.0, 1.0)
            .map_err(|_| bad("servo.law", &sv.law, "pi or parrinello_rahman"))?;
        within("servo.relax_periods", sv.relax_periods, 0.5, 1e6, "periods")?;
        within(
            "servo.modulus_over_kn",
            sv.modulus_over_kn,
            1e-4,
            100.0,
            "modulus / K_N",
        )?;
        if !(1..=100_000).contains(&sv.control_period) {
            return Err(bad(
                "servo.control_period",
                sv.control_period,
                "1..=100000 steps",
            ));
        }
        let pr = &self.preparation;
        within(
            "preparation.compression_inertia",
            pr.compression_inertia,
            1e-7,
            0.1,
            "inertia number",
        )?;
        if pr.max_steps < 1000 {
            return Err(bad("preparation.max_steps", pr.max_steps, ">= 1000"));
        }
        if pr.check_every == 0 {
            return Err(bad("preparation.check_every", 0, ">= 1"));
        }
        let bx = &self.biaxial;
        let gamma = within(
            "biaxial.inertia",
            bx.inertia.unwrap_or(1e-4),
            1e-8,
            1e-2,
            "inertia number, paper <= 1e-4",
        )?;
        within(
            "biaxial.servo_max_inertia",
            bx.servo_max_inertia,
            1e-8,
            0.1,
            "inertia number",
        )?;
        within(
            "biaxial.max_axial_strain",
            bx.max_axial_strain,
            1e-6,
            0.5,
            "axial strain",
        )?;
        if bx.record_every == 0 {
            return Err(bad("biaxial.record_every", 0, ">= 1 step"));
        }
        let inv = &self.investigation;
        let ratios = inv.stress_ratios.clone().unwrap_or_else(|| match family {
            Family::A5 => vec![1.8, 1.9],
            _ => vec![1.2, 1.4, 1.6, 1.8],
        });
        if ratios.is_empty() {
            return Err(bad(
                "investigation.stress_ratios",
                "[]",
                "at least one ratio",
            ));
        }
        for (k, r) in ratios.iter().enumerate() {
            let field = format!("investigation.stress_ratios[{k}]");
            if !(r.is_finite() && *r > 1.0 && *r <= 20.0) {
                return Err(bad(&field, r, "(1, 20] (sigma22/sigma11)"));
            }
            if k > 0 && *r <= ratios[k - 1] {
                return Err(bad(
                    &field,
                    r,
                    format!("> the previous ratio {}", ratios[k - 1]),
                ));
            }
        }
        within(
            "investigation.fine_factor",
            inv.fine_factor,
            1.0,
            1000.0,
            "divisor",
        )?;
        let fine = EquilibriumCriteria {
            force: eq.force / inv.fine_factor,
            torque: eq.torque / inv.fine_factor,
            stress: eq.stress / inv.fine_factor,
            kinetic: eq.kinetic / inv.fine_factor,
        };
        for (field, v) in [
            ("force", fine.force),
            ("torque", fine.torque),
            ("stress", fine.stress),
            ("kinetic", fine.kinetic),
        ] {
            if v < 1e-12 {
                return Err(bad(
                    &format!("investigation.fine_factor (fine equilibrium.{field})"),
                    v,
                    ">= 1e-12: tighter is below round-off and never met",
                ));
            }
        }
        if inv.max_steps < 1000 {
            return Err(bad("investigation.max_steps", inv.max_steps, ">= 1000"));
        }
        if inv.check_every == 0 {
            return Err(bad("investigation.check_every", 0, ">= 1"));
        }
        let pb = &self.probes;
        if !(1..=64).contains(&pb.directions) {
            return Err(bad("probes.directions", pb.directions, "1..=64"));
        }
        let large = pb.large_levels.clone().unwrap_or_else(|| {
            if lubricated {
                Vec::new()
            } else {
                (1..=4).collect()
            }
        });
        for (name, levels) in [
            ("probes.levels", &pb.levels),
            ("probes.large_levels", &large),
        ] {
            for (k, l) in levels.iter().enumerate() {
                if !(1..=100).contains(l) {
                    return Err(bad(&format!("{name}[{k}]"), l, "1..=100"));
                }
                if levels[..k].contains(l) {
                    return Err(bad(&format!("{name}[{k}]"), l, "each level once"));
                }
            }
        }
        if pb.levels.is_empty() && large.is_empty() && !pb.control {
            return Err(bad("probes.levels", "[]", "at least one probe"));
        }
        let ramp_rate = within(
            "probes.ramp_rate",
            pb.ramp_rate.unwrap_or(0.25 * kappa * gamma),
            1e-9,
            100.0,
            "P per t0",
        )?;
        if pb.max_steps < 100 {
            return Err(bad("probes.max_steps", pb.max_steps, ">= 100"));
        }
        if pb.check_every == 0 {
            return Err(bad("probes.check_every", 0, ">= 1"));
        }
        if !(0.0..=1.0).contains(&pb.integral_factor) {
            return Err(bad("probes.integral_factor", pb.integral_factor, "[0, 1]"));
        }
        if pb.integral_factor != 1.0 && !self.run.compose_servo {
            return Err(bad(
                "probes.integral_factor",
                pb.integral_factor,
                "1 unless run.compose_servo = true (a servo process keeps its own gains; the \
                 composed servo law can drop its integral term during a probe)",
            ));
        }
        if pb.control_steps > pb.max_steps {
            return Err(bad(
                "probes.control_steps",
                pb.control_steps,
                format!("0..=probes.max_steps ({})", pb.max_steps),
            ));
        }
        let run = &self.run;
        if run.snapshot_every > 1_000_000_000 {
            return Err(bad("run.snapshot_every", run.snapshot_every, "0..=1e9"));
        }
        let remote = resolve_remote(&run.remote)?;
        let least = if remote.is_empty() { 1 } else { 0 };
        if !(least..=64).contains(&run.workers) {
            return Err(bad(
                "run.workers",
                run.workers,
                if remote.is_empty() {
                    "1..=64"
                } else {
                    "0..=64 (with remote workers)"
                },
            ));
        }
        let mut warnings = Vec::new();
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        if run.workers > cores {
            let text = format!(
                "run.workers = {} exceeds the {cores} cores of this machine: workers will share \
                 cores and each probe will run slower",
                run.workers
            );
            if !run.oversubscribe {
                return Err(bad(
                    "run.workers",
                    run.workers,
                    format!("<= {cores} cores (set run.oversubscribe = true to allow more)"),
                ));
            }
            warnings.push(text);
        }
        let preparation = PreparationSpec {
            gas: GasSpec {
                particles: sp.particles,
                d_min: sp.d_min,
                d_max: sp.d_max,
                solid_fraction: sp.gas_solid_fraction,
                density: 1.0,
                seed: sp.seed,
            },
            kappa,
            kt_over_kn: kt,
            mu,
            lubricated,
            zeta,
            damping: DampingModel::Global,
            scale: Scale::default(),
            time_step: self.time_step,
            skin: 0.1,
            servo: self.servo.clone(),
            compression_inertia: pr.compression_inertia,
            equilibrium: eq,
            max_steps: pr.max_steps,
            check_every: pr.check_every,
            force_blocks: dem_sim::force_blocks::FORCE_BLOCKS,
        };
        preparation
            .contact_law()
            .map_err(|e| bad("material", e, "a valid contact law"))?;
        Ok(Resolved {
            name: self.name.clone(),
            family: self.family.clone(),
            output: self.output.clone(),
            preparation,
            biaxial: BiaxialSpec {
                inertia: gamma,
                servo_max_inertia: bx.servo_max_inertia,
                max_axial_strain: bx.max_axial_strain,
                stop_stress_ratio: None,
                record_every: bx.record_every,
            },
            stress_ratios: ratios,
            fine,
            hold_max_steps: inv.max_steps,
            hold_check_every: inv.check_every,
            probes: pb.clone(),
            large_levels: large,
            ramp_rate,
            workers: run.workers,
            remote,
            record: run.record,
            compose_servo: run.compose_servo,
            snapshot_every: run.snapshot_every,
            warnings,
        })
    }
}

/// Checks the `[[run.remote]]` entries; errors name the field (`run.remote[1].name`).
fn resolve_remote(entries: &[RemoteSection]) -> Result<Vec<RemoteWorker>> {
    let env_domain = std::env::var("ROS_DOMAIN_ID")
        .ok()
        .and_then(|v| v.trim().parse::<u16>().ok())
        .unwrap_or(0);
    let mut out: Vec<RemoteWorker> = Vec::new();
    for (k, e) in entries.iter().enumerate() {
        let field = |f: &str| format!("run.remote[{k}].{f}");
        if !is_token(&e.name) {
            return Err(bad(
                &field("name"),
                format!("{:?}", e.name),
                "a ROS 2 name token: [a-z][a-z0-9_]*, no `__`, no trailing `_`",
            ));
        }
        if out.iter().any(|o| o.name == e.name) {
            return Err(bad(
                &field("name"),
                format!("{:?}", e.name),
                "a name not used by another remote worker",
            ));
        }
        let domain_id = e.domain_id.unwrap_or(env_domain);
        if domain_id > 232 {
            return Err(bad(
                &field("domain_id"),
                domain_id,
                "0..=232 (DDS domain ids)",
            ));
        }
        let deadline_s = within(&field("deadline_s"), e.deadline_s, 0.5, 600.0, "seconds")?;
        let connect_s = within(&field("connect_s"), e.connect_s, 1.0, 3600.0, "seconds")?;
        out.push(RemoteWorker {
            name: e.name.clone(),
            domain_id,
            deadline_s,
            connect_s,
        });
    }
    Ok(out)
}

impl Resolved {
    /// Every probe of the rose of point `point`, in a fixed order: the control probe, then the
    /// small set level by level and direction by direction, then the large set.
    pub fn rose(&self, point: usize) -> Vec<ProbeKey> {
        let mut keys = Vec::new();
        if self.probes.control {
            keys.push(ProbeKey {
                point,
                direction: 0,
                level: 0,
                large: false,
            });
        }
        for (set, large) in [(&self.probes.levels, false), (&self.large_levels, true)] {
            for &level in set {
                for direction in 0..self.probes.directions {
                    keys.push(ProbeKey {
                        point,
                        direction,
                        level,
                        large,
                    });
                }
            }
        }
        keys
    }

    /// The stress increment of a probe, force/length: norm `k 2 sqrt(2) P 1e-3` (`1e-2` for
    /// the large set) along `j * 360/directions` deg from +dsigma11; `dsigma12 = 0`.
    pub fn dsigma(&self, key: &ProbeKey) -> [f64; 3] {
        let p = self.preparation.scale.pressure;
        let unit = if key.large { 1e-2 } else { 1e-3 };
        let norm = f64::from(key.level) * 2.0 * std::f64::consts::SQRT_2 * p * unit;
        let angle = f64::from(key.direction) * 2.0 * std::f64::consts::PI
            / f64::from(self.probes.directions);
        [norm * angle.cos(), norm * angle.sin(), 0.0]
    }

    /// The probe job's spec: the ramp lasts `|dsigma| / ramp_rate` (the control probe: as long
    /// as a level-1 probe).
    pub fn probe_spec(&self, key: &ProbeKey) -> ProbeSpec {
        let p = self.preparation.scale.pressure;
        let dsigma = self.dsigma(key);
        let norm = if key.level == 0 {
            2.0 * std::f64::consts::SQRT_2 * p * 1e-3
        } else {
            dsigma[0].hypot(dsigma[1])
        };
        ProbeSpec {
            dsigma,
            ramp_time: norm / (self.ramp_rate * p),
            criteria: self.preparation.equilibrium,
            max_steps: self.probes.max_steps,
            check_every: self.probes.check_every,
            min_steps: if key.level == 0 {
                self.probes.control_steps
            } else {
                0
            },
            integral_factor: self.probes.integral_factor,
        }
    }
}
