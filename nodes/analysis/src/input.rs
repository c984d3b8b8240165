//! The input of the analysis of a campaign: what [`crate::run::analyse`] needs, independent of
//! where it comes from.
//!
//! [`RunInput::from_dir`] reads it from a run directory of the orchestrator (`campaign.json`,
//! `probes.json`, `loading_curve.csv`, `points/point_p{i}.network.json`). Another source (a
//! live subscriber, an MCAP replay) builds the same [`RunInput`] from its messages: a
//! [`NetworkSnapshot`] per investigation point (e.g. [`NetworkSnapshot::from_records`]) and
//! the list of probes.
//!
//! Reading is lenient where the analysis can still say something: a point whose network is
//! missing or unreadable keeps the error in [`PointInput::network`], a probe record with a
//! missing number keeps `NaN` (excluded later, named), a probe record without `point` or
//! `level` is dropped with a warning. Only a manifest without what every point needs (the
//! pressure, the list of points with their indices) is an error of the whole run.
//!
//! Units and signs as in the rest of the crate: stresses in force/length, strains
//! dimensionless, both compression positive, components `[11, 22, 12]`, tensor shear.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use serde_json::Value;

use crate::network::NetworkSnapshot;

/// What the analysis needs from the campaign manifest.
#[derive(Debug, Clone, PartialEq)]
pub struct RunMeta {
    /// Campaign name (`name`), e.g. `small_a4`.
    pub name: String,
    /// Specimen family (`family`), e.g. `A4`.
    pub family: String,
    /// Confining pressure P (`pressure`), force/length, > 0: the unit of the stress figures
    /// and of `E_P / P`.
    pub pressure: f64,
    /// Stiffness parameter `kappa = K_N / P` (`campaign.preparation.kappa`), if given.
    pub kappa: Option<f64>,
    /// Normal contact stiffness `K_N` (`kn`), force/length per length, if given.
    pub kn: Option<f64>,
    /// Tangential contact stiffness `K_T` (`kt`), if given.
    pub kt: Option<f64>,
    /// Number of probe directions (`campaign.probes.directions`), if given.
    pub directions: Option<u32>,
    /// Amplitude levels of the small set (`campaign.probes.levels`), if given.
    pub levels: Option<Vec<u32>>,
    /// Whether the campaign finished (`complete`), if given.
    pub complete: Option<bool>,
}

/// One investigation point and its finely equilibrated contact network.
#[derive(Debug, Clone, PartialEq)]
pub struct PointInput {
    /// Index of the point (`index`), the `point` of its probes.
    pub index: u32,
    /// Target stress ratio `sigma22/sigma11` (`target_stress_ratio`).
    pub target_ratio: f64,
    /// Reached stress ratio (`stress_ratio`), if given.
    pub ratio: Option<f64>,
    /// Whether the biaxial test reached the point (`reached`; true if absent).
    pub reached: bool,
    /// Engine step of the fork from the biaxial test (`fork_step`): marks the point on the
    /// loading curve.
    pub fork_step: Option<u64>,
    /// Whether the hold at constant stress converged (`hold.converged`), if given.
    pub hold_converged: Option<bool>,
    /// Where the network came from (path relative to the run directory, or a topic), for
    /// messages and the report.
    pub network_source: Option<String>,
    /// The network, or why there is none (missing key or file, unreadable, NaN ...).
    pub network: Result<NetworkSnapshot, String>,
}

/// One stress probe.
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeInput {
    /// Probe identifier (`id`), e.g. `p0_d03_k08`.
    pub id: String,
    /// Index of its investigation point (`point`).
    pub point: u32,
    /// Direction index j: angle `j 360/directions` degrees from `+dsigma11` (`direction`).
    pub direction: u32,
    /// Amplitude level k (`level`); 0 = zero-amplitude control probe.
    pub level: u32,
    /// Whether the level is a multiple of `2 sqrt(2) P 1e-2` (large set) instead of
    /// `2 sqrt(2) P 1e-3` (`large_set`; false if absent).
    pub large_set: bool,
    /// Stress increment `[11, 22, 12]`, force/length, compression positive (`dsigma`);
    /// NaN where the record has no number.
    pub dsigma: [f64; 3],
    /// Strain increment `[11, 22, 12]`, compression positive, tensor (`deps`); NaN where the
    /// record has no number.
    pub deps: [f64; 3],
    /// Whether the probe reached equilibrium (`converged`; false if absent).
    pub converged: bool,
    /// Engine steps of the probe (`steps`), if given.
    pub steps: Option<u64>,
    /// Measured stress at the start of the probe `[11, 22, 12]` (`stress_start`), if given.
    pub stress_start: Option<[f64; 3]>,
    /// Measured stress at its end (`stress_end`), if given.
    pub stress_end: Option<[f64; 3]>,
}

impl ProbeInput {
    /// The measured stress increment `stress_end - stress_start`, force/length, if both are
    /// given and finite. The servo reaches the imposed `dsigma` only within its stress
    /// tolerance, and `deps` is the response to the measured increment.
    pub fn measured_dsigma(&self) -> Option<[f64; 3]> {
        let (a, b) = (self.stress_start?, self.stress_end?);
        let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        d.iter().all(|x| x.is_finite()).then_some(d)
    }
}

/// The loading curve of the biaxial test (columns of `loading_curve.csv`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LoadingCurve {
    /// Engine step.
    pub step: Vec<u64>,
    /// Axial strain eps22, compression positive.
    pub eps22: Vec<f64>,
    /// Volumetric strain eps11 + eps22, compression positive (contraction).
    pub eps_v: Vec<f64>,
    /// `q/p = (sigma22 - sigma11)/(sigma22 + sigma11)`.
    pub q_over_p: Vec<f64>,
}

/// Everything the analysis of a campaign needs.
#[derive(Debug, Clone, PartialEq)]
pub struct RunInput {
    /// Manifest fields.
    pub meta: RunMeta,
    /// Investigation points, in the manifest's order.
    pub points: Vec<PointInput>,
    /// Probes, in the order of the probe list.
    pub probes: Vec<ProbeInput>,
    /// The loading curve, if available.
    pub loading_curve: Option<LoadingCurve>,
    /// Problems found while reading that do not stop the analysis (reported in the summary).
    pub warnings: Vec<String>,
}

fn key<'a>(v: &'a Value, path: &str) -> Option<&'a Value> {
    let mut cur = v;
    for k in path.split('.') {
        cur = cur.get(k)?;
    }
    Some(cur)
}

fn opt_f64(v: &Value, path: &str) -> Option<f64> {
    key(v, path).and_then(Value::as_f64)
}

fn opt_u64(v: &Value, path: &str) -> Option<u64> {
    key(v, path).and_then(Value::as_u64)
}

fn opt_str(v: &Value, path: &str) -> Option<String> {
    key(v, path).and_then(Value::as_str).map(str::to_string)
}

fn f64x3(v: Option<&Value>) -> [f64; 3] {
    let mut out = [f64::NAN; 3];
    if let Some(a) = v.and_then(Value::as_array) {
        for (k, x) in a.iter().take(3).enumerate() {
            out[k] = x.as_f64().unwrap_or(f64::NAN);
        }
    }
    out
}

/// Reads a JSON file, naming the file in the error.
fn read_json(path: &Path) -> Result<Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {} as JSON", path.display()))
}

/// The first value of a network JSON that is not what [`NetworkSnapshot`] allows, as a path
/// (`particles[3].x is null`): `serde_json` writes NaN and infinities as `null`.
fn find_null(v: &Value, path: &str) -> Option<String> {
    match v {
        Value::Null => Some(format!(
            "{path} is null (a NaN or infinite number written as JSON null?)"
        )),
        Value::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(k, x)| find_null(x, &format!("{path}[{k}]"))),
        Value::Object(m) => m.iter().find_map(|(k, x)| {
            let p = if path.is_empty() {
                k.clone()
            } else {
                format!("{path}.{k}")
            };
            find_null(x, &p)
        }),
        _ => None,
    }
}

/// Reads and validates a network snapshot file. The error names the file and the field.
pub fn read_network(path: &Path) -> Result<NetworkSnapshot, String> {
    let value = read_json(path).map_err(|e| format!("{e:#}"))?;
    let net: NetworkSnapshot = match serde_json::from_value(value.clone()) {
        Ok(n) => n,
        Err(e) => {
            let detail = find_null(&value, "").unwrap_or_else(|| e.to_string());
            return Err(format!(
                "{}: not a network snapshot: {detail}",
                path.display()
            ));
        }
    };
    net.validate()
        .map_err(|e| format!("{}: invalid network: {e}", path.display()))?;
    Ok(net)
}

impl RunMeta {
    /// The manifest fields from `campaign.json` (already parsed). Errors name the missing key.
    pub fn from_manifest(m: &Value, warnings: &mut Vec<String>) -> Result<Self> {
        let pressure = match key(m, "pressure") {
            None => bail!("campaign.json: missing key `pressure` (the confining pressure P, force/length)"),
            Some(v) => v.as_f64().filter(|p| p.is_finite() && *p > 0.0).ok_or_else(|| {
                anyhow!("campaign.json: `pressure` = {v}: must be a number > 0 (the confining pressure P, force/length)")
            })?,
        };
        let name = opt_str(m, "name").unwrap_or_else(|| {
            warnings.push("campaign.json: no `name`".into());
            "unnamed".into()
        });
        let family = opt_str(m, "family")
            .or_else(|| opt_str(m, "campaign.family"))
            .unwrap_or_else(|| {
                warnings.push("campaign.json: no `family`".into());
                "?".into()
            });
        let kappa = opt_f64(m, "campaign.preparation.kappa");
        if kappa.is_none() {
            warnings.push("campaign.json: no `campaign.preparation.kappa`".into());
        }
        let levels = key(m, "campaign.probes.levels")
            .and_then(Value::as_array)
            .map(|a| {
                a.iter()
                    .filter_map(|x| x.as_u64().map(|l| l as u32))
                    .collect()
            });
        Ok(RunMeta {
            name,
            family,
            pressure,
            kappa,
            kn: opt_f64(m, "kn"),
            kt: opt_f64(m, "kt"),
            directions: opt_u64(m, "campaign.probes.directions").map(|d| d as u32),
            levels,
            complete: key(m, "complete").and_then(Value::as_bool),
        })
    }
}

impl RunInput {
    /// Reads a run directory: `campaign.json` (required: `pressure` and `points`, each point
    /// with `index` and `target_stress_ratio`), the network of every reached point
    /// (`points[i].network`, relative to `dir`), `probes.json` and `loading_curve.csv`
    /// (both optional: their absence is a warning). Errors name the file and the key.
    pub fn from_dir(dir: &Path) -> Result<Self> {
        let manifest_path = dir.join("campaign.json");
        let m = read_json(&manifest_path)?;
        let mut warnings = Vec::new();
        let meta = RunMeta::from_manifest(&m, &mut warnings)?;
        let raw_points = key(&m, "points")
            .ok_or_else(|| {
                anyhow!("campaign.json: missing key `points` (the investigation points)")
            })?
            .as_array()
            .ok_or_else(|| anyhow!("campaign.json: `points` is not an array"))?;
        let mut points = Vec::new();
        let mut seen = BTreeSet::new();
        for (k, p) in raw_points.iter().enumerate() {
            let point = parse_point(k, p, |index, rel| {
                let path: PathBuf = dir.join(rel);
                if path.exists() {
                    read_network(&path)
                } else {
                    Err(format!(
                        "network file {} of point {index} is missing",
                        path.display()
                    ))
                }
            })?;
            if !seen.insert(point.index) {
                bail!(
                    "campaign.json: points[{k}].index = {} appears twice",
                    point.index
                );
            }
            points.push(point);
        }
        let probes_path = dir.join("probes.json");
        let probes = if probes_path.exists() {
            parse_probes(&read_json(&probes_path)?, &mut warnings)?
        } else {
            warnings.push(format!(
                "{} is missing: no probe analysis",
                probes_path.display()
            ));
            Vec::new()
        };
        let curve_path = dir.join("loading_curve.csv");
        let loading_curve = if curve_path.exists() {
            match read_loading_curve(&curve_path) {
                Ok(c) => Some(c),
                Err(e) => {
                    warnings.push(format!("{e:#}"));
                    None
                }
            }
        } else {
            warnings.push(format!(
                "{} is missing: no loading-curve figure",
                curve_path.display()
            ));
            None
        };
        Ok(RunInput {
            meta,
            points,
            probes,
            loading_curve,
            warnings,
        })
    }
}

/// One entry `p` (number `k`) of the manifest's `points`: `index` and `target_stress_ratio`
/// are required (the error names them); the network of a reached point with a `network` path
/// comes from `network(index, path)`.
pub fn parse_point(
    k: usize,
    p: &Value,
    network: impl FnOnce(u32, &str) -> Result<NetworkSnapshot, String>,
) -> Result<PointInput> {
    let index = opt_u64(p, "index")
        .ok_or_else(|| anyhow!("campaign.json: points[{k}] has no `index`"))?
        as u32;
    let target_ratio = opt_f64(p, "target_stress_ratio").ok_or_else(|| {
        anyhow!("campaign.json: points[{k}] (index {index}) has no `target_stress_ratio`")
    })?;
    let reached = key(p, "reached").and_then(Value::as_bool).unwrap_or(true);
    let network_source = opt_str(p, "network");
    let network = match (&network_source, reached) {
        (_, false) => Err(format!(
            "point {index} (target ratio {target_ratio}) was not reached by the biaxial test"
        )),
        (None, true) => Err(format!(
            "campaign.json: points[{k}] (index {index}) has no `network` (path of its contact network)"
        )),
        (Some(rel), true) => network(index, rel),
    };
    Ok(PointInput {
        index,
        target_ratio,
        ratio: opt_f64(p, "stress_ratio"),
        reached,
        fork_step: opt_u64(p, "fork_step"),
        hold_converged: key(p, "hold.converged").and_then(Value::as_bool),
        network_source,
        network,
    })
}

/// The probe records of `probes.json` (an array). A record without `point` or `level` is
/// dropped with a warning; missing numbers are NaN.
pub fn parse_probes(v: &Value, warnings: &mut Vec<String>) -> Result<Vec<ProbeInput>> {
    let arr = v
        .as_array()
        .ok_or_else(|| anyhow!("probes.json: not an array of probe records"))?;
    let mut out = Vec::new();
    for (k, p) in arr.iter().enumerate() {
        let id = opt_str(p, "id").unwrap_or_else(|| format!("probes[{k}]"));
        let (Some(point), Some(level)) = (opt_u64(p, "point"), opt_u64(p, "level")) else {
            warnings.push(format!(
                "probes.json: probes[{k}] ({id}) has no `point` or no `level`: ignored"
            ));
            continue;
        };
        out.push(ProbeInput {
            id,
            point: point as u32,
            direction: opt_u64(p, "direction").unwrap_or(0) as u32,
            level: level as u32,
            large_set: key(p, "large_set")
                .and_then(Value::as_bool)
                .unwrap_or(false),
            dsigma: f64x3(key(p, "dsigma")),
            deps: f64x3(key(p, "deps")),
            converged: key(p, "converged")
                .and_then(Value::as_bool)
                .unwrap_or(false),
            steps: opt_u64(p, "steps"),
            stress_start: key(p, "stress_start").map(|v| f64x3(Some(v))),
            stress_end: key(p, "stress_end").map(|v| f64x3(Some(v))),
        });
    }
    Ok(out)
}

/// Reads `loading_curve.csv` by column name (`step`, `eps22`, `eps_v`, `q_over_p`).
pub fn read_loading_curve(path: &Path) -> Result<LoadingCurve> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or_else(|| anyhow!("{}: empty", path.display()))?
        .split(',')
        .map(str::trim)
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| anyhow!("{}: no column `{name}`", path.display()))
    };
    let (cs, ce, cv, cq) = (col("step")?, col("eps22")?, col("eps_v")?, col("q_over_p")?);
    let mut c = LoadingCurve::default();
    for (n, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        let get = |k: usize| -> Result<f64> {
            f.get(k)
                .and_then(|s| s.trim().parse::<f64>().ok())
                .ok_or_else(|| {
                    anyhow!(
                        "{}: line {}: bad number in column {k}",
                        path.display(),
                        n + 2
                    )
                })
        };
        c.step.push(get(cs)? as u64);
        c.eps22.push(get(ce)?);
        c.eps_v.push(get(cv)?);
        c.q_over_p.push(get(cq)?);
    }
    Ok(c)
}
