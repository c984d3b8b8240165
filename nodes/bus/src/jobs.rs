//! Jobs of a serving `dem-sim` (`--serve`): the JSON documents carried in the `spec` of a
//! [`JobRequest`] on the request-response service `/dem/<run>/jobs`, answered by a
//! [`JobResult`]. Shared by the sim node and any orchestrator.
//!
//! ```json
//! {"job":"load_checkpoint","path":"lab.json"}
//! {"job":"set_friction","mu":0.3}
//! {"job":"run_stage","targets":[["stress",1.0],["rate",1e-4],["stress",0.0]],"periods":200,
//!  "stop_stress_ratio":0.5}
//! {"job":"write_checkpoint","path":"out.json"}
//! {"job":"publish_snapshot"}
//! {"job":"shutdown"}
//! ```

use std::path::PathBuf;

use anyhow::{Context, Result};
use dem_msgs::{Header, JobKind, JobRequest, JobResult, JobStatus};
use dem_servo::{ComponentMode, Targets};
use dem_sim::diagnostics::EquilibriumCriteria;
use dem_sim::probe::{ProbeOutcome, ProbeSpec};
use dem_sim::programme::{BiaxialSpec, PreparationSpec};
use serde::{Deserialize, Serialize};

/// Name of the job service topic: `/dem/<run>/jobs`.
pub const JOBS: &str = "jobs";
/// The event service `/dem/<run>/jobs/answered` ([`answered`]): a job server notifies it
/// after each answer it sends, so that a client blocks on a listener instead of polling for
/// the response. A wake-up only says "look": the response itself comes on [`JOBS`], and a
/// client still looks at least every [`ANSWER_CHECK`] (a server that does not notify).
pub const JOBS_ANSWERED: &str = "jobs/answered";
/// Longest wait of a job client on [`JOBS_ANSWERED`] before it looks for the response
/// anyway (and checks its stop flag and its server's process).
pub const ANSWER_CHECK: std::time::Duration = std::time::Duration::from_millis(100);

/// Mode of one target component in a `run_stage` job.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetMode {
    /// Prescribed stress (force/length).
    Stress,
    /// Prescribed strain rate (1/time, compression positive).
    Rate,
}

/// A job for a serving sim node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "job", rename_all = "snake_case", deny_unknown_fields)]
pub enum Job {
    /// Load a lab checkpoint, replacing the current lab.
    LoadCheckpoint {
        /// Checkpoint file.
        path: PathBuf,
    },
    /// Set the friction coefficient of the contacts.
    SetFriction {
        /// Friction coefficient, finite and >= 0.
        mu: f64,
    },
    /// Run a loading stage in lock step with the servo.
    RunStage {
        /// Targets for components 11, 22, 12.
        targets: [(TargetMode, f64); 3],
        /// Control periods to run.
        periods: u64,
        /// Stop early once `s22 >= ratio * s11`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        stop_stress_ratio: Option<f64>,
    },
    /// Write the current lab as a checkpoint (atomically).
    WriteCheckpoint {
        /// Checkpoint file.
        path: PathBuf,
    },
    /// Publish the current particle and contact-network snapshots on `/dem/<run>/particles`
    /// and `/dem/<run>/contacts` ([`crate::snapshot`]).
    PublishSnapshot,
    /// Answer, then stop the node.
    Shutdown,
    /// Prepare a specimen (seeded gas, stress-controlled isotropic compression to `P`,
    /// equilibrium; friction restored and re-equilibrated for a lubricated one) in lock step with
    /// the servo; it becomes the node's lab and is written to `checkpoint`. The result detail is
    /// the [`dem_sim::programme::PreparationReport`].
    Prepare {
        /// The specimen and its preparation.
        spec: Box<PreparationSpec>,
        /// Where the prepared lab is written.
        checkpoint: PathBuf,
    },
    /// Biaxial loading of the node's lab: at each of `fork_ratios` (increasing, > 1) a fork is
    /// checkpointed to the matching path of `forks` and loading continues; the loading curve
    /// (a `loading_curve` envelope of [`dem_sim::programme::Sample`]s) is written to `curve`
    /// and the final lab to `checkpoint`. Ratios not reached are named in the result.
    Biaxial {
        /// The loading.
        spec: BiaxialSpec,
        /// Investigation stress ratios `s22/s11`.
        fork_ratios: Vec<f64>,
        /// One checkpoint path per ratio.
        forks: Vec<PathBuf>,
        /// The loading curve file.
        curve: PathBuf,
        /// The final lab.
        checkpoint: PathBuf,
    },
    /// Fine equilibration of the node's lab at its present stress (an investigation point):
    /// the [`dem_sim::probe::HoldOutcome`] goes to `result` (a `hold_result` envelope), the
    /// equilibrated lab to `checkpoint`.
    HoldPoint {
        /// Criteria ("finely equilibrated": DESIGN §5).
        criteria: EquilibriumCriteria,
        /// Step budget.
        max_steps: u64,
        /// Steps between checks.
        check_every: u64,
        /// The outcome file.
        result: PathBuf,
        /// The equilibrated lab.
        checkpoint: PathBuf,
        /// The contact-network snapshot of the equilibrated lab (a
        /// `dem_analysis::network::NetworkSnapshot` as JSON), also published on the snapshot
        /// topics.
        network: PathBuf,
    },
    /// One stress probe from the node's lab (load the investigation point first): the
    /// [`ProbeRecord`] goes to `result` (a `probe_result` envelope). A probe out of budget is
    /// answered `not_converged`, its record still written.
    Probe {
        /// The probe.
        spec: ProbeSpec,
        /// The result file.
        result: PathBuf,
    },
}

/// Checkpoint kind of a loading curve file.
pub const CURVE_KIND: &str = "loading_curve";
/// Checkpoint kind of a hold result file.
pub const HOLD_KIND: &str = "hold_result";
/// Checkpoint kind of a probe result file.
pub const PROBE_KIND: &str = "probe_result";

/// What a probe job writes: the outcome and what it cost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeRecord {
    /// The probe as asked.
    pub spec: ProbeSpec,
    /// What it measured.
    pub outcome: ProbeOutcome,
    /// Digest of the lab the probe started from.
    pub start_digest: String,
    /// Wall time of the probe, seconds.
    pub wall_seconds: f64,
}

/// Why a job spec was refused: the field at fault and the reason.
#[derive(Debug, Clone, PartialEq)]
pub struct SpecError {
    /// The field (or `spec` / `kind` for the whole document).
    pub field: String,
    /// What is wrong.
    pub reason: String,
}

impl std::fmt::Display for SpecError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "field `{}`: {}", self.field, self.reason)
    }
}

impl std::error::Error for SpecError {}

fn spec_err(field: &str, reason: impl Into<String>) -> SpecError {
    SpecError {
        field: field.to_string(),
        reason: reason.into(),
    }
}

/// The field a serde error message names (`unknown field `x``, `missing field `x``), if any.
fn field_of(message: &str) -> Option<String> {
    for prefix in ["unknown field `", "missing field `", "unknown variant `"] {
        if let Some(rest) = message.split(prefix).nth(1) {
            let name = rest.split('`').next().unwrap_or_default();
            return Some(if prefix == "unknown variant `" {
                "job".to_string()
            } else {
                name.to_string()
            });
        }
    }
    None
}

impl Job {
    /// The [`JobKind`] code of the job.
    pub fn kind(&self) -> JobKind {
        match self {
            Job::LoadCheckpoint { .. } => JobKind::LoadCheckpoint,
            Job::SetFriction { .. } => JobKind::SetFriction,
            Job::RunStage { .. } => JobKind::RunStage,
            Job::WriteCheckpoint { .. } => JobKind::WriteCheckpoint,
            Job::PublishSnapshot => JobKind::PublishSnapshot,
            Job::Shutdown => JobKind::Shutdown,
            Job::Prepare { .. } => JobKind::Prepare,
            Job::Biaxial { .. } => JobKind::Biaxial,
            Job::HoldPoint { .. } => JobKind::HoldPoint,
            Job::Probe { .. } => JobKind::Probe,
        }
    }

    /// Parses and validates a spec document.
    pub fn parse(spec: &str) -> Result<Job, SpecError> {
        let job: Job = serde_json::from_str(spec).map_err(|e| {
            let text = e.to_string();
            let field = field_of(&text).unwrap_or_else(|| "spec".to_string());
            spec_err(&field, text)
        })?;
        job.validate()?;
        Ok(job)
    }

    /// Parses the spec of `request`, checking its `kind` agrees with the document.
    pub fn from_request(request: &JobRequest) -> Result<Job, SpecError> {
        let kind = request
            .kind()
            .map_err(|e| spec_err("kind", e.to_string()))?;
        let spec = request
            .spec()
            .map_err(|e| spec_err("spec", e.to_string()))?;
        let job = Job::parse(spec)?;
        if job.kind() != kind {
            return Err(spec_err(
                "kind",
                format!("request kind {kind} but the spec is a {} job", job.kind()),
            ));
        }
        Ok(job)
    }

    /// Checks the values: `mu` finite and >= 0, targets finite, `periods` >= 1,
    /// `stop_stress_ratio` finite and > 0, paths not empty.
    pub fn validate(&self) -> Result<(), SpecError> {
        match self {
            Job::LoadCheckpoint { path } | Job::WriteCheckpoint { path } => {
                if path.as_os_str().is_empty() {
                    return Err(spec_err("path", "must not be empty"));
                }
            }
            Job::SetFriction { mu } => {
                if !mu.is_finite() || *mu < 0.0 {
                    return Err(spec_err("mu", format!("{mu}: must be finite and >= 0")));
                }
            }
            Job::RunStage {
                targets,
                periods,
                stop_stress_ratio,
            } => {
                for (k, (_, v)) in targets.iter().enumerate() {
                    if !v.is_finite() {
                        return Err(spec_err(
                            &format!("targets[{k}]"),
                            format!("{v}: must be finite"),
                        ));
                    }
                }
                if *periods == 0 {
                    return Err(spec_err("periods", "must be >= 1"));
                }
                if let Some(r) = stop_stress_ratio
                    && (!r.is_finite() || *r <= 0.0)
                {
                    return Err(spec_err(
                        "stop_stress_ratio",
                        format!("{r}: must be finite and > 0"),
                    ));
                }
            }
            Job::PublishSnapshot | Job::Shutdown => {}
            Job::Prepare { spec, checkpoint } => {
                nonempty("checkpoint", checkpoint)?;
                spec.gas
                    .validate()
                    .and_then(|_| spec.contact_law().map(|_| ()))
                    .and_then(|_| spec.equilibrium.validate())
                    .map_err(|e| sim_err("spec", e))?;
            }
            Job::Biaxial {
                spec,
                fork_ratios,
                forks,
                curve,
                checkpoint,
            } => {
                nonempty("curve", curve)?;
                nonempty("checkpoint", checkpoint)?;
                if forks.len() != fork_ratios.len() {
                    return Err(spec_err(
                        "forks",
                        format!(
                            "{} paths for {} fork_ratios: one path per ratio",
                            forks.len(),
                            fork_ratios.len()
                        ),
                    ));
                }
                for (k, r) in fork_ratios.iter().enumerate() {
                    if !(r.is_finite() && *r > 1.0) {
                        return Err(spec_err(
                            &format!("fork_ratios[{k}]"),
                            format!("{r}: must be finite and > 1"),
                        ));
                    }
                }
                if !(spec.inertia > 0.0 && spec.inertia <= 1e-2) {
                    return Err(spec_err(
                        "spec.inertia",
                        format!("{}: allowed (0, 1e-2]", spec.inertia),
                    ));
                }
            }
            Job::HoldPoint {
                criteria,
                max_steps,
                result,
                checkpoint,
                network,
                ..
            } => {
                nonempty("network", network)?;
                nonempty("result", result)?;
                nonempty("checkpoint", checkpoint)?;
                criteria.validate().map_err(|e| sim_err("criteria", e))?;
                if *max_steps == 0 {
                    return Err(spec_err("max_steps", "must be >= 1"));
                }
            }
            Job::Probe { spec, result } => {
                nonempty("result", result)?;
                spec.validate().map_err(|e| sim_err("spec", e))?;
            }
        }
        Ok(())
    }

    /// The spec document of the job.
    pub fn to_spec(&self) -> Result<String> {
        serde_json::to_string(self).context("serialising a job spec")
    }

    /// A request carrying this job.
    pub fn request(&self, job_id: u64) -> Result<JobRequest> {
        JobRequest::new(job_id, self.kind(), &self.to_spec()?).context("building a job request")
    }
}

fn nonempty(field: &str, path: &std::path::Path) -> Result<(), SpecError> {
    if path.as_os_str().is_empty() {
        return Err(spec_err(field, "must not be empty"));
    }
    Ok(())
}

fn sim_err(field: &str, e: dem_sim::SimError) -> SpecError {
    spec_err(field, e.to_string())
}

/// The servo targets of a `run_stage` job.
pub fn targets(spec: &[(TargetMode, f64); 3]) -> Targets {
    let mut t = Targets::default();
    for (k, (mode, v)) in spec.iter().enumerate() {
        t.modes[k] = match mode {
            TargetMode::Stress => ComponentMode::Stress(*v),
            TargetMode::Rate => ComponentMode::StrainRate(*v),
        };
    }
    t
}

/// A result; the detail is cut to the capacity if too long (NULs are replaced).
pub fn result(job_id: u64, header: Header, status: JobStatus, detail: &str) -> JobResult {
    let clean = detail.replace('\0', " ");
    let mut r = JobResult {
        job_id,
        header,
        status: status.code(),
        ..JobResult::default()
    };
    r.set_detail_truncated(&clean);
    r
}

/// The job service factory of a run.
pub type JobService = iceoryx2::service::port_factory::request_response::PortFactory<
    crate::ports::Svc,
    JobRequest,
    (),
    JobResult,
    (),
>;

/// Opens (or creates) the request-response service `/dem/<run>/jobs` (both ends call this).
pub fn service(node: &iceoryx2::prelude::Node<crate::ports::Svc>, run: &str) -> Result<JobService> {
    let name = dem_msgs::service_name(run, JOBS)?;
    node.service_builder(&name)
        .request_response::<JobRequest, JobResult>()
        .open_or_create()
        .with_context(|| format!("opening job service {name}"))
}

/// Opens (or creates) the event service [`JOBS_ANSWERED`] of `run` (both ends call this: the
/// server makes a notifier, the client a listener).
pub fn answered(
    node: &iceoryx2::prelude::Node<crate::ports::Svc>,
    run: &str,
) -> Result<crate::ports::EventFactory> {
    crate::ports::event(node, run, JOBS_ANSWERED)
}

/// Whether a path of a job is read or written by the job.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PathRole {
    /// The job reads the file (a checkpoint to load).
    Input,
    /// The job writes the file (a checkpoint, a result, a curve, a network).
    Output,
}

impl Job {
    /// Every file path of the job with its role, in a fixed order (the order of the fields).
    /// A transport that carries jobs to another file system rewrites them through this.
    pub fn paths_mut(&mut self) -> Vec<(PathRole, &mut PathBuf)> {
        use PathRole::{Input, Output};
        match self {
            Job::LoadCheckpoint { path } => vec![(Input, path)],
            Job::WriteCheckpoint { path } => vec![(Output, path)],
            Job::SetFriction { .. }
            | Job::RunStage { .. }
            | Job::PublishSnapshot
            | Job::Shutdown => Vec::new(),
            Job::Prepare { checkpoint, .. } => vec![(Output, checkpoint)],
            Job::Biaxial {
                forks,
                curve,
                checkpoint,
                ..
            } => {
                let mut v: Vec<(PathRole, &mut PathBuf)> =
                    forks.iter_mut().map(|p| (Output, p)).collect();
                v.push((Output, curve));
                v.push((Output, checkpoint));
                v
            }
            Job::HoldPoint {
                result,
                checkpoint,
                network,
                ..
            } => vec![(Output, result), (Output, checkpoint), (Output, network)],
            Job::Probe { result, .. } => vec![(Output, result)],
        }
    }

    /// The paths of the job with their roles (see [`Job::paths_mut`]).
    pub fn paths(&self) -> Vec<(PathRole, PathBuf)> {
        self.clone()
            .paths_mut()
            .into_iter()
            .map(|(r, p)| (r, p.clone()))
            .collect()
    }
}

#[cfg(test)]
mod path_tests {
    use super::*;

    #[test]
    fn paths_name_inputs_and_outputs_in_field_order() {
        let mut job = Job::Biaxial {
            spec: BiaxialSpec {
                inertia: 1e-4,
                servo_max_inertia: 5e-4,
                max_axial_strain: 0.02,
                stop_stress_ratio: None,
                record_every: 100,
            },
            fork_ratios: vec![1.2, 1.4],
            forks: vec!["f0".into(), "f1".into()],
            curve: "c".into(),
            checkpoint: "e".into(),
        };
        let names: Vec<_> = job
            .paths()
            .into_iter()
            .map(|(r, p)| (r, p.display().to_string()))
            .collect();
        assert_eq!(
            names,
            [
                (PathRole::Output, "f0".to_string()),
                (PathRole::Output, "f1".into()),
                (PathRole::Output, "c".into()),
                (PathRole::Output, "e".into())
            ]
        );
        for (_, p) in job.paths_mut() {
            *p = PathBuf::from("/x").join(&*p);
        }
        assert_eq!(job.paths()[3].1, PathBuf::from("/x/e"));
        let load = Job::LoadCheckpoint { path: "a".into() };
        assert_eq!(load.paths(), [(PathRole::Input, PathBuf::from("a"))]);
        assert!(Job::Shutdown.paths().is_empty());
    }
}
