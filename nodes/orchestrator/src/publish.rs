//! The campaign's results on its own namespace `/dem/<name>/`, for a live analysis and the
//! campaign's MCAP log: result documents on `campaign_results` (one `JobResult` each, see
//! `dem_analysis::live` for their fields) and the network of every equilibrated point as
//! slices on `points/particles` and `points/contacts`.
//!
//! Everything is read from the run directory, with the functions that write `campaign.json`
//! and `probes.json` ([`crate::outputs::point_entry`], [`crate::outputs::probe_entry`]) and
//! that the analysis reads it with (`read_loading_curve`, `read_network`), so a subscriber
//! builds the input that `dem-analysis --run` builds from the files. [`Results::sync`]
//! publishes what is new on disk: at start (a resumed campaign's finished work), after each
//! finished job, and [`Results::end`] the rest and the `end` document.
//!
//! The services have the loss-free quality of service of `dem_ports` (no overflow, publishers
//! that wait for a full subscriber), and the first publication waits (bounded) for the
//! subscribers asked for: the campaign's recorder, the live analysis.

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Child;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use dem_analysis::live::{self as docs, DOC_CAMPAIGN, DOC_END, DOC_POINT, DOC_PROBE};
use dem_bus::jobs::{HOLD_KIND, PROBE_KIND, ProbeRecord};
use dem_bus::ports::{self, Svc};
use dem_msgs::{
    ContactRecord, Header, JobResult, JobStatus, ParticleRecord, SnapshotHeader, SnapshotKind,
};
use dem_sim::probe::HoldOutcome;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::{AllocationStrategy, Node};
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use serde_json::{Value, json};

use crate::campaign::Resolved;
use crate::journal::{Journal, Status};
use crate::outputs::{point_entry, probe_entry};
use crate::run::{Layout, forks_reached};

/// Topics the campaign's recorder records (relative to `/dem/<name>/`).
pub const RECORDED_TOPICS: &[&str] = &[
    ports::RESULTS_TOPIC,
    ports::POINT_PARTICLES_TOPIC,
    ports::POINT_CONTACTS_TOPIC,
    dem_msgs::topics::JOB_PROGRESS,
];

/// The publishers of a campaign's results and what they have published.
pub struct Results {
    name: String,
    _node: Node<Svc>,
    docs_service: PortFactory<Svc, JobResult, ()>,
    particles_service: PortFactory<Svc, [ParticleRecord], SnapshotHeader>,
    contacts_service: PortFactory<Svc, [ContactRecord], SnapshotHeader>,
    docs: Publisher<Svc, JobResult, ()>,
    particles: Publisher<Svc, [ParticleRecord], SnapshotHeader>,
    contacts: Publisher<Svc, [ContactRecord], SnapshotHeader>,
    recorder: Option<Child>,
    sent_campaign: bool,
    sent_curve: bool,
    points: BTreeSet<usize>,
    probes: BTreeSet<String>,
    next_id: u64,
    /// Documents published.
    pub documents: u64,
}

impl std::fmt::Debug for Results {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Results")
            .field("name", &self.name)
            .field("documents", &self.documents)
            .finish_non_exhaustive()
    }
}

impl Results {
    /// Opens the publishers on `/dem/<name>/`, starts the campaign's recorder (writing
    /// `mcap/<name>.mcap`) if `record`, and waits up to `wait` until `subscribers` more
    /// subscribers (the live analysis) and the recorder are attached to every result topic.
    pub fn start(
        r: &Resolved,
        layout: &Layout,
        bin_dir: &Path,
        subscribers: usize,
        wait: Duration,
    ) -> Result<Results> {
        let name = r.name.clone();
        let node = ports::node(&format!("results_{name}"))?;
        let docs_service = ports::results_pubsub::<JobResult>(&node, &name, ports::RESULTS_TOPIC)?;
        let particles_service = ports::results_slice_pubsub::<ParticleRecord>(
            &node,
            &name,
            ports::POINT_PARTICLES_TOPIC,
        )?;
        let contacts_service = ports::results_slice_pubsub::<ContactRecord>(
            &node,
            &name,
            ports::POINT_CONTACTS_TOPIC,
        )?;
        let docs = ports::results_publisher(&docs_service)
            .create()
            .context("creating the campaign results publisher")?;
        let slice = |n: usize| n.max(1);
        let particles = ports::results_publisher(&particles_service)
            .initial_max_slice_len(slice(r.preparation.gas.particles))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .context("creating the point particles publisher")?;
        let contacts = ports::results_publisher(&contacts_service)
            .initial_max_slice_len(slice(2 * r.preparation.gas.particles))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .context("creating the point contacts publisher")?;
        let recorder = if r.record {
            let path = layout.mcap(&name);
            let args = vec![
                "--run".to_string(),
                name.clone(),
                "--out".into(),
                path.display().to_string(),
                "--topics".into(),
                RECORDED_TOPICS.join(","),
                "--node-name".into(),
                format!("recorder_{name}"),
                "--exit-with-parent".into(),
            ];
            let log = layout.logs().join(format!("{name}.recorder.log"));
            Some(crate::worker::spawn_node(
                &bin_dir.join("dem-recorder"),
                &args,
                &log,
            )?)
        } else {
            None
        };
        let results = Results {
            name,
            _node: node,
            docs_service,
            particles_service,
            contacts_service,
            docs,
            particles,
            contacts,
            recorder,
            sent_campaign: false,
            sent_curve: false,
            points: BTreeSet::new(),
            probes: BTreeSet::new(),
            next_id: 1,
            documents: 0,
        };
        let want = subscribers + usize::from(results.recorder.is_some());
        if want > 0 && !wait.is_zero() && !results.wait_for(want, wait) {
            eprintln!(
                "dem-orchestrator: {} of {want} subscriber(s) of /dem/{}/{} after {:.0} s: \
                 publishing anyway",
                results.attached(),
                results.name,
                ports::RESULTS_TOPIC,
                wait.as_secs_f64()
            );
        }
        Ok(results)
    }

    /// Subscribers attached to every result topic (the least over the three).
    pub fn attached(&self) -> usize {
        self.docs_service
            .dynamic_config()
            .number_of_subscribers()
            .min(
                self.particles_service
                    .dynamic_config()
                    .number_of_subscribers(),
            )
            .min(
                self.contacts_service
                    .dynamic_config()
                    .number_of_subscribers(),
            )
    }

    /// Waits until `n` subscribers are attached to every result topic, at most `timeout`.
    pub fn wait_for(&self, n: usize, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while self.attached() < n {
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        true
    }

    fn send_doc(&mut self, doc: &Value) -> Result<()> {
        let text = doc.to_string();
        if text.len() > docs::MAX_DOCUMENT {
            bail!(
                "a `{}` document of {} bytes (at most {})",
                doc["type"],
                text.len(),
                docs::MAX_DOCUMENT
            );
        }
        let m = JobResult::new(self.next_id, Header::now(0, 0.0), JobStatus::Ok, &text)
            .context("building a result document")?;
        self.next_id += 1;
        self.docs.send_copy(m).with_context(|| {
            format!("publishing on /dem/{}/{}", self.name, ports::RESULTS_TOPIC)
        })?;
        self.documents += 1;
        Ok(())
    }

    fn campaign_doc(r: &Resolved) -> Value {
        let p = r.preparation.scale.pressure;
        json!({
            "type": DOC_CAMPAIGN,
            "name": r.name,
            "family": r.family,
            "pressure": p,
            "kn": r.preparation.kappa * p,
            "kt": r.preparation.kappa * r.preparation.kt_over_kn * p,
            "mu": r.preparation.mu,
            "stress_ratios": r.stress_ratios,
            "large_levels": r.large_levels,
            "complete": false,
            "campaign": {
                "preparation": { "kappa": r.preparation.kappa },
                "probes": { "directions": r.probes.directions, "levels": r.probes.levels },
            },
        })
    }

    fn publish_point(
        &mut self,
        r: &Resolved,
        layout: &Layout,
        journal: &Journal,
        i: usize,
    ) -> Result<()> {
        let forks = forks_reached(journal);
        let fork = forks.iter().find(|f| f.0 == i);
        let hold: Option<HoldOutcome> = dem_sim::checkpoint::load(&layout.hold(i), HOLD_KIND).ok();
        let full = point_entry(layout, i, r.stress_ratios[i], fork, hold.as_ref());
        // the fields the analysis reads (the rest of the manifest entry stays on disk)
        let mut doc = json!({
            "type": DOC_POINT,
            "index": full["index"],
            "target_stress_ratio": full["target_stress_ratio"],
            "reached": full["reached"],
            "fork_step": full["fork_step"],
            "stress_ratio": full["stress_ratio"],
            "network": full["network"],
            "hold": full["hold"].get("converged").map(|c| json!({ "converged": c })),
        });
        if hold.is_some() {
            match dem_analysis::input::read_network(&layout.network(i)) {
                Ok(net) => {
                    let stamp = self.publish_network(&net)?;
                    let extra = docs::network_fields(&net, stamp);
                    for (k, v) in extra.as_object().into_iter().flatten() {
                        doc[k] = v.clone();
                    }
                }
                Err(e) => doc["network_error"] = Value::from(e),
            }
        }
        self.send_doc(&doc)?;
        self.points.insert(i);
        Ok(())
    }

    /// Publishes a network's slices; returns their stamp.
    fn publish_network(&mut self, net: &dem_analysis::NetworkSnapshot) -> Result<u64> {
        let (particles, contacts) = docs::network_records(net);
        let header = Header::now(net.step, 0.0);
        let count = |n: usize| u32::try_from(n).context("more than u32::MAX records");
        let ph = SnapshotHeader::new(
            header,
            net.cell_matrix,
            SnapshotKind::Particles,
            count(particles.len())?,
        );
        ph.validate_particles(&particles)
            .context("the network's particles")?;
        let ch = SnapshotHeader::new(
            header,
            net.cell_matrix,
            SnapshotKind::Contacts,
            count(contacts.len())?,
        );
        ch.validate_contacts(&contacts)
            .context("the network's contacts")?;
        let mut s = self
            .particles
            .loan_slice_uninit(particles.len())
            .context("loaning a particle slice")?;
        *s.user_header_mut() = ph;
        s.write_from_fn(|k| particles[k])
            .send()
            .context("publishing the point particles")?;
        let mut s = self
            .contacts
            .loan_slice_uninit(contacts.len())
            .context("loaning a contact slice")?;
        *s.user_header_mut() = ch;
        s.write_from_fn(|k| contacts[k])
            .send()
            .context("publishing the point contacts")?;
        Ok(header.stamp_ns)
    }

    /// Publishes what is new in the run directory: the campaign document, the loading curve
    /// once the biaxial test is done, every point whose hold finished (or that was not
    /// reached), every probe of such a point whose job finished. With `all` (the end of the
    /// session), every point and every probe record present, as `campaign.json` and
    /// `probes.json` list them.
    pub fn sync(
        &mut self,
        r: &Resolved,
        layout: &Layout,
        journal: &Journal,
        all: bool,
    ) -> Result<()> {
        if !self.sent_campaign {
            self.send_doc(&Self::campaign_doc(r))?;
            self.sent_campaign = true;
        }
        let biaxial_done = journal.status("biaxial") == Some(Status::Done);
        let csv = layout.path("loading_curve.csv");
        if !self.sent_curve && (biaxial_done || all) && csv.exists() {
            let curve = dem_analysis::input::read_loading_curve(&csv)?;
            for d in docs::curve_documents(&curve) {
                let v: Value = serde_json::from_str(&d)?;
                self.send_doc(&v)?;
            }
            self.sent_curve = true;
        }
        let forks = forks_reached(journal);
        for i in 0..r.stress_ratios.len() {
            if self.points.contains(&i) {
                continue;
            }
            let reached = forks.iter().any(|f| f.0 == i);
            let ready = if reached {
                journal
                    .status(&format!("hold_p{i}"))
                    .is_some_and(Status::finished)
            } else {
                biaxial_done
            };
            if ready || all {
                self.publish_point(r, layout, journal, i)?;
            }
        }
        for i in self.points.clone() {
            for (seq, key) in r.rose(i).iter().enumerate() {
                let id = key.id();
                if self.probes.contains(&id) {
                    continue;
                }
                let finished = journal
                    .status(&format!("probe_{id}"))
                    .is_some_and(Status::finished);
                if !(finished || all) {
                    continue;
                }
                let Ok(rec) =
                    dem_sim::checkpoint::load::<ProbeRecord>(&layout.probe(key), PROBE_KIND)
                else {
                    continue;
                };
                let mut doc = probe_entry(layout, key, &rec);
                doc["type"] = DOC_PROBE.into();
                doc["seq"] = seq.into();
                self.send_doc(&doc)?;
                self.probes.insert(id);
            }
        }
        Ok(())
    }

    /// Publishes the rest ([`sync`](Self::sync) with `all`) and the `end` document, then stops
    /// the recorder (SIGTERM: it finishes the file).
    pub fn end(
        &mut self,
        r: &Resolved,
        layout: &Layout,
        journal: &Journal,
        complete: bool,
    ) -> Result<()> {
        let result = self
            .sync(r, layout, journal, true)
            .and_then(|_| self.send_doc(&json!({ "type": DOC_END, "complete": complete })));
        self.stop_recorder();
        result
    }

    fn stop_recorder(&mut self) {
        crate::worker::stop_node(&mut self.recorder);
    }
}

impl Drop for Results {
    fn drop(&mut self) {
        self.stop_recorder();
    }
}
