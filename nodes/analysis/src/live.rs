//! The analysis of a campaign from its topics: the result documents the orchestrator publishes
//! on `/dem/<campaign>/campaign_results` and the contact network of every equilibrated point
//! on `/dem/<campaign>/points/particles` and `.../points/contacts`, live or from an MCAP log.
//!
//! **Documents.** Each `JobResult` on `campaign_results` carries one UTF-8 JSON document
//! (at most [`dem_msgs::JobResult::DETAIL_CAPACITY`] bytes) whose field `type` is:
//! * `campaign`: the manifest fields the analysis reads, in the shape of `campaign.json`
//!   (`name`, `family`, `pressure`, `kn`, `kt`, `mu`, `stress_ratios`, `large_levels`,
//!   `complete: false`, `campaign.preparation.kappa`, `campaign.probes.directions|levels`);
//! * `curve`: samples `offset .. offset + len` of the `total` samples of the loading curve
//!   (columns `step`, `eps22`, `eps_v`, `q_over_p`, as `loading_curve.csv`; NaN as `null`);
//! * `point`: the manifest entry of one investigation point (`index`, `target_stress_ratio`,
//!   `reached`, `fork_step`, `stress_ratio`, `network`, `hold.converged`, ...) plus, when its
//!   network was published, `network_step`, `network_stamp_ns` and `network_law`
//!   (`kn`, `kt`, `mu`), or `network_error` when it could not be read;
//! * `probe`: the `probes.json` entry of one probe plus `seq`, its place in the point's rose
//!   (the order of `probes.json`);
//! * `end`: `complete` (whether the campaign finished).
//!
//! A network travels as a `[ParticleRecord]` and a `[ContactRecord]` slice whose
//! `SnapshotHeader` has `header.step = network_step` and `header.stamp_ns = network_stamp_ns`
//! of its `point` document ([`network_records`]; the analysis uses positions, radii and the
//! contacts, which survive exactly).
//!
//! [`Assembler`] collects documents and networks in any order and builds the [`RunInput`]
//! that [`RunInput::from_dir`] builds from the run directory of the same campaign.

use std::collections::BTreeMap;

use anyhow::{Result, anyhow};
use dem_msgs::{ContactRecord, ContactSnapshot, ParticleRecord, ParticleSnapshot};
use serde_json::{Value, json};

use crate::input::{LoadingCurve, RunInput, RunMeta, parse_point, parse_probes};
use crate::network::NetworkSnapshot;

/// `type` of the campaign document.
pub const DOC_CAMPAIGN: &str = "campaign";
/// `type` of a loading-curve chunk.
pub const DOC_CURVE: &str = "curve";
/// `type` of a point document.
pub const DOC_POINT: &str = "point";
/// `type` of a probe document.
pub const DOC_PROBE: &str = "probe";
/// `type` of the last document.
pub const DOC_END: &str = "end";
/// Largest document, bytes.
pub const MAX_DOCUMENT: usize = dem_msgs::JobResult::DETAIL_CAPACITY;

fn num(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

/// The loading curve as `curve` documents of at most [`MAX_DOCUMENT`] bytes each.
pub fn curve_documents(c: &LoadingCurve) -> Vec<String> {
    let n = c.step.len();
    let doc = |a: usize, b: usize| {
        json!({
            "type": DOC_CURVE,
            "offset": a,
            "total": n,
            "step": c.step[a..b],
            "eps22": c.eps22[a..b].iter().map(|&x| num(x)).collect::<Vec<_>>(),
            "eps_v": c.eps_v[a..b].iter().map(|&x| num(x)).collect::<Vec<_>>(),
            "q_over_p": c.q_over_p[a..b].iter().map(|&x| num(x)).collect::<Vec<_>>(),
        })
        .to_string()
    };
    let mut out = Vec::new();
    let mut a = 0;
    while a < n {
        // size of the chunk grows by each sample's numbers and 4 commas
        let base = doc(a, a).len();
        let mut size = base;
        let mut b = a;
        while b < n {
            let add = c.step[b].to_string().len()
                + num(c.eps22[b]).to_string().len()
                + num(c.eps_v[b]).to_string().len()
                + num(c.q_over_p[b]).to_string().len()
                + if b > a { 4 } else { 0 };
            if size + add > MAX_DOCUMENT && b > a {
                break;
            }
            size += add;
            b += 1;
        }
        let text = doc(a, b);
        debug_assert!(
            text.len() <= MAX_DOCUMENT,
            "curve chunk of {} bytes",
            text.len()
        );
        out.push(text);
        a = b;
    }
    if n == 0 {
        out.push(doc(0, 0));
    }
    out
}

/// The particle and contact records of a network (for its slices): positions, radii and the
/// contacts exactly; `mass = pi r^2` (areal density 1), velocities and forces 0 and the
/// overlap `r_i + r_j - |l|` (clamped at 0), which the network does not keep.
pub fn network_records(net: &NetworkSnapshot) -> (Vec<ParticleRecord>, Vec<ContactRecord>) {
    let particles: Vec<ParticleRecord> = net
        .particles
        .iter()
        .map(|p| ParticleRecord {
            x: p.x,
            y: p.y,
            radius: p.radius,
            mass: std::f64::consts::PI * p.radius * p.radius,
            ..ParticleRecord::default()
        })
        .collect();
    let contacts = net
        .contacts
        .iter()
        .map(|c| {
            let r = |k: u32| net.particles.get(k as usize).map_or(0.0, |p| p.radius);
            let l = c.branch[0].hypot(c.branch[1]);
            ContactRecord {
                i: c.i,
                j: c.j,
                shift: c.shift,
                branch: c.branch,
                normal_force: c.normal_force,
                tangential_force: c.tangential_force,
                overlap: (r(c.i) + r(c.j) - l).max(0.0),
                sliding: u8::from(c.sliding),
                _reserved: [0; 7],
            }
        })
        .collect();
    (particles, contacts)
}

/// The fields a `point` document adds for its network published at `stamp_ns`.
pub fn network_fields(net: &NetworkSnapshot, stamp_ns: u64) -> Value {
    json!({
        "network_step": net.step,
        "network_stamp_ns": stamp_ns,
        "network_law": { "kn": net.kn, "kt": net.kt, "mu": net.mu },
    })
}

/// Full topic names of a campaign's result topics (for messages).
#[derive(Debug, Clone, PartialEq)]
pub struct Topics {
    /// `/dem/<campaign>/campaign_results`.
    pub results: String,
    /// `/dem/<campaign>/points/particles`.
    pub particles: String,
    /// `/dem/<campaign>/points/contacts`.
    pub contacts: String,
}

impl Topics {
    /// The topics of campaign `name`.
    pub fn of(name: &str) -> Topics {
        let t = |rel: &str| format!("{}/{name}/{rel}", dem_msgs::NAMESPACE);
        Topics {
            results: t(dem_ports::RESULTS_TOPIC),
            particles: t(dem_ports::POINT_PARTICLES_TOPIC),
            contacts: t(dem_ports::POINT_CONTACTS_TOPIC),
        }
    }
}

/// Collects the documents and networks of a campaign (in any order; a later document of the
/// same point or probe replaces the earlier one) and builds its [`RunInput`].
#[derive(Debug, Clone)]
pub struct Assembler {
    topics: Topics,
    campaign: Option<Value>,
    points: BTreeMap<u64, Value>,
    probes: BTreeMap<(u64, u64, String), Value>,
    curve: BTreeMap<usize, (usize, LoadingCurve)>,
    particles: BTreeMap<(u64, u64), ParticleSnapshot>,
    contacts: BTreeMap<(u64, u64), ContactSnapshot>,
    end: Option<bool>,
    problems: Vec<String>,
    /// Documents taken.
    pub documents: usize,
}

fn f64s(v: &Value, key: &str) -> Result<Vec<f64>, String> {
    v[key]
        .as_array()
        .ok_or_else(|| format!("curve document without `{key}`"))
        .map(|a| a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect())
}

impl Assembler {
    /// An empty assembler; `topics` name the sources in messages.
    pub fn new(topics: Topics) -> Self {
        Assembler {
            topics,
            campaign: None,
            points: BTreeMap::new(),
            probes: BTreeMap::new(),
            curve: BTreeMap::new(),
            particles: BTreeMap::new(),
            contacts: BTreeMap::new(),
            end: None,
            problems: Vec::new(),
            documents: 0,
        }
    }

    /// The topics.
    pub fn topics(&self) -> &Topics {
        &self.topics
    }

    /// Takes one document. A document that is not one is kept as a problem (reported in the
    /// warnings) and returned as the error.
    pub fn document(&mut self, text: &str) -> Result<(), String> {
        let r = self.take(text);
        if let Err(e) = &r {
            self.problems
                .push(format!("{}: bad document: {e}", self.topics.results));
        }
        r
    }

    fn take(&mut self, text: &str) -> Result<(), String> {
        let v: Value = serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
        let u = |k: &str| v[k].as_u64().ok_or_else(|| format!("no integer `{k}`"));
        match v["type"].as_str() {
            Some(DOC_CAMPAIGN) => self.campaign = Some(v),
            Some(DOC_POINT) => {
                self.points.insert(u("index")?, v);
            }
            Some(DOC_PROBE) => {
                let id = v["id"].as_str().unwrap_or_default().to_string();
                self.probes.insert((u("point")?, u("seq")?, id), v);
            }
            Some(DOC_CURVE) => {
                let (offset, total) = (u("offset")? as usize, u("total")? as usize);
                let step = v["step"]
                    .as_array()
                    .ok_or("curve document without `step`")?
                    .iter()
                    .map(|x| x.as_u64().ok_or("curve `step` not an integer"))
                    .collect::<Result<Vec<_>, _>>()?;
                let chunk = LoadingCurve {
                    step,
                    eps22: f64s(&v, "eps22")?,
                    eps_v: f64s(&v, "eps_v")?,
                    q_over_p: f64s(&v, "q_over_p")?,
                };
                self.curve.insert(offset, (total, chunk));
            }
            Some(DOC_END) => {
                self.end = Some(v["complete"].as_bool().ok_or("no boolean `complete`")?);
            }
            Some(other) => return Err(format!("unknown type `{other}`")),
            None => return Err("no `type`".into()),
        }
        self.documents += 1;
        Ok(())
    }

    /// Takes a particle slice.
    pub fn particles(&mut self, s: ParticleSnapshot) {
        let h = s.header.header;
        self.particles.insert((h.step, h.stamp_ns), s);
    }

    /// Takes a contact slice.
    pub fn contacts(&mut self, s: ContactSnapshot) {
        let h = s.header.header;
        self.contacts.insert((h.step, h.stamp_ns), s);
    }

    /// Whether the campaign document arrived.
    pub fn has_campaign(&self) -> bool {
        self.campaign.is_some()
    }

    /// `Some(complete)` once the `end` document arrived.
    pub fn ended(&self) -> Option<bool> {
        self.end
    }

    /// Adds a problem of the source (a missing topic, a log that stops early), reported in the
    /// warnings of the input.
    pub fn problem(&mut self, text: String) {
        self.problems.push(text);
    }

    fn network_of(&self, p: &Value, index: u32) -> Result<NetworkSnapshot, String> {
        if let Some(e) = p["network_error"].as_str() {
            return Err(e.to_string());
        }
        let (Some(step), Some(stamp)) =
            (p["network_step"].as_u64(), p["network_stamp_ns"].as_u64())
        else {
            return Err(format!(
                "point {index}: its document on {} names no published network",
                self.topics.results
            ));
        };
        let missing = |topic: &str| {
            format!("point {index}: its network (step {step}) was not received on {topic}")
        };
        let ps = self
            .particles
            .get(&(step, stamp))
            .ok_or_else(|| missing(&self.topics.particles))?;
        let cs = self
            .contacts
            .get(&(step, stamp))
            .ok_or_else(|| missing(&self.topics.contacts))?;
        let law = &p["network_law"];
        let f = |k: &str| law[k].as_f64().unwrap_or(f64::NAN);
        let net = NetworkSnapshot::from_records(
            step,
            ps.header.cell_matrix,
            f("kn"),
            f("kt"),
            f("mu"),
            &ps.particles,
            &cs.contacts,
        );
        net.validate()
            .map_err(|e| format!("point {index}: invalid network: {e}"))?;
        Ok(net)
    }

    /// The input so far: an error only without the `campaign` document (or with one that
    /// lacks what every point needs, as [`RunMeta::from_manifest`]).
    pub fn input(&self) -> Result<RunInput> {
        let campaign = self.campaign.as_ref().ok_or_else(|| {
            anyhow!(
                "no `campaign` document received on {}: nothing to analyse",
                self.topics.results
            )
        })?;
        let mut warnings = Vec::new();
        let mut meta = RunMeta::from_manifest(campaign, &mut warnings)?;
        if let Some(c) = self.end {
            meta.complete = Some(c);
        }
        let mut points = Vec::new();
        for (k, p) in self.points.values().enumerate() {
            points.push(parse_point(k, p, |index, _| self.network_of(p, index))?);
        }
        let records: Vec<Value> = self.probes.values().cloned().collect();
        let probes = parse_probes(&Value::Array(records), &mut warnings)?;
        let loading_curve = self.loading_curve(&mut warnings);
        if self.end.is_none() {
            warnings.push(format!(
                "no `end` document on {}: the campaign has not ended (or the log stops \
                 before it did); the results are partial",
                self.topics.results
            ));
        }
        warnings.extend(self.problems.iter().cloned());
        Ok(RunInput {
            meta,
            points,
            probes,
            loading_curve,
            warnings,
        })
    }

    fn loading_curve(&self, warnings: &mut Vec<String>) -> Option<LoadingCurve> {
        let Some((&_, &(total, _))) = self.curve.iter().next() else {
            warnings.push(format!(
                "no loading curve received on {}: no loading-curve figure",
                self.topics.results
            ));
            return None;
        };
        let mut c = LoadingCurve::default();
        for (&offset, (_, chunk)) in &self.curve {
            if offset != c.step.len() {
                break;
            }
            c.step.extend_from_slice(&chunk.step);
            c.eps22.extend_from_slice(&chunk.eps22);
            c.eps_v.extend_from_slice(&chunk.eps_v);
            c.q_over_p.extend_from_slice(&chunk.q_over_p);
        }
        if c.step.len() != total {
            warnings.push(format!(
                "loading curve on {}: {} of {total} samples received: no loading-curve figure",
                self.topics.results,
                c.step.len()
            ));
            return None;
        }
        Some(c)
    }
}
