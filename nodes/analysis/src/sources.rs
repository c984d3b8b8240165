//! Where the documents of [`crate::live`] come from: the iceoryx2 topics of a running
//! campaign ([`LiveSubscriber`]) or an MCAP log of them ([`assemble_mcap`]).

use std::path::Path;

use anyhow::{Context, Result, bail};
use dem_msgs::{
    ContactRecord, ContactSnapshot, JobResult, ParticleRecord, ParticleSnapshot, SnapshotHeader,
};
use dem_ports::Svc;
use dem_recorder::{AnyMessage, McapReader, Recording};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::Node;

use crate::live::{Assembler, Topics};

/// The subscribers of one campaign's result topics, feeding an [`Assembler`]. Not `Send`
/// (iceoryx2 ports).
pub struct LiveSubscriber {
    _node: Node<Svc>,
    results: Subscriber<Svc, JobResult, ()>,
    particles: Subscriber<Svc, [ParticleRecord], SnapshotHeader>,
    contacts: Subscriber<Svc, [ContactRecord], SnapshotHeader>,
    /// What arrived so far.
    pub assembler: Assembler,
}

impl std::fmt::Debug for LiveSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveSubscriber").finish_non_exhaustive()
    }
}

impl LiveSubscriber {
    /// Subscribes to `/dem/<name>/campaign_results`, `.../points/particles` and
    /// `.../points/contacts` (creating the services if the campaign has not yet), with the
    /// loss-free quality of service of `dem_ports`.
    pub fn new(name: &str, node_name: &str) -> Result<Self> {
        dem_msgs::validate_token("campaign name", name)?;
        let node = dem_ports::node(node_name)?;
        let results =
            dem_ports::results_pubsub::<JobResult>(&node, name, dem_ports::RESULTS_TOPIC)?
                .subscriber_builder()
                .create()
                .context("subscribing to the campaign results")?;
        let particles = dem_ports::results_slice_pubsub::<ParticleRecord>(
            &node,
            name,
            dem_ports::POINT_PARTICLES_TOPIC,
        )?
        .subscriber_builder()
        .create()
        .context("subscribing to the point particles")?;
        let contacts = dem_ports::results_slice_pubsub::<ContactRecord>(
            &node,
            name,
            dem_ports::POINT_CONTACTS_TOPIC,
        )?
        .subscriber_builder()
        .create()
        .context("subscribing to the point contacts")?;
        Ok(LiveSubscriber {
            _node: node,
            results,
            particles,
            contacts,
            assembler: Assembler::new(Topics::of(name)),
        })
    }

    /// Takes everything pending; returns how many samples arrived. A bad document is kept
    /// as a warning of the input, a sample that fails validation too.
    pub fn poll(&mut self) -> Result<usize> {
        let mut n = 0;
        while let Some(s) = self.particles.receive().context("receiving particles")? {
            let snap = ParticleSnapshot {
                header: *s.user_header(),
                particles: s.payload().to_vec(),
            };
            drop(s);
            n += 1;
            match snap.validate() {
                Ok(()) => self.assembler.particles(snap),
                Err(e) => self.assembler.problem(format!(
                    "{}: invalid snapshot: {e}",
                    self.assembler.topics().particles
                )),
            }
        }
        while let Some(s) = self.contacts.receive().context("receiving contacts")? {
            let snap = ContactSnapshot {
                header: *s.user_header(),
                contacts: s.payload().to_vec(),
            };
            drop(s);
            n += 1;
            match snap.validate() {
                Ok(()) => self.assembler.contacts(snap),
                Err(e) => self.assembler.problem(format!(
                    "{}: invalid snapshot: {e}",
                    self.assembler.topics().contacts
                )),
            }
        }
        // documents last: a network published before its point's `end` is already here
        while let Some(s) = self.results.receive().context("receiving results")? {
            let m: JobResult = *s;
            drop(s);
            n += 1;
            match m.detail() {
                Ok(text) => {
                    let _ = self.assembler.document(text);
                }
                Err(e) => self.assembler.problem(format!(
                    "{}: unreadable result: {e}",
                    self.assembler.topics().results
                )),
            }
        }
        Ok(n)
    }
}

/// The campaign names of a recording: every `/dem/<name>/campaign_results` topic.
pub fn campaigns_in(rec: &Recording) -> Vec<String> {
    rec.topics
        .keys()
        .filter_map(|t| {
            let rest = t.strip_prefix(dem_msgs::NAMESPACE)?.strip_prefix('/')?;
            let name = rest.strip_suffix(&format!("/{}", dem_ports::RESULTS_TOPIC))?;
            (!name.contains('/')).then(|| name.to_string())
        })
        .collect()
}

/// Feeds a recording's messages of campaign `name` (default: the only campaign it has) to an
/// [`Assembler`], in log order. Errors: no `campaign_results` topic (the message names it),
/// or several campaigns without `name`. Missing network topics, a truncated file and
/// invalid messages become warnings of the input (the rest is analysed).
pub fn assemble_recording(rec: &Recording, name: Option<&str>) -> Result<Assembler> {
    let names = campaigns_in(rec);
    let name = match (name, names.as_slice()) {
        (Some(n), _) => n.to_string(),
        (None, [one]) => one.clone(),
        (None, []) => bail!(
            "{}: no topic /dem/<campaign>/{} (the campaign's result documents): record it \
             with `dem-recorder --topics {},{},{}` (dem-orchestrator does when run.record \
             is true); topics present: {}",
            rec.path.display(),
            dem_ports::RESULTS_TOPIC,
            dem_ports::RESULTS_TOPIC,
            dem_ports::POINT_PARTICLES_TOPIC,
            dem_ports::POINT_CONTACTS_TOPIC,
            rec.topics.keys().cloned().collect::<Vec<_>>().join(", ")
        ),
        (None, many) => bail!(
            "{}: several campaigns ({}): choose one with --name",
            rec.path.display(),
            many.join(", ")
        ),
    };
    let topics = Topics::of(&name);
    if !rec.topics.contains_key(&topics.results) {
        bail!(
            "{}: no topic {} (the campaign's result documents)",
            rec.path.display(),
            topics.results
        );
    }
    let mut a = Assembler::new(topics.clone());
    for t in [&topics.particles, &topics.contacts] {
        if !rec.topics.contains_key(t) {
            a.problem(format!(
                "{}: no topic {t}: the points have no network",
                rec.path.display()
            ));
        }
    }
    if let Some(t) = &rec.truncation {
        a.problem(format!(
            "{}: truncated at offset {} ({}): the messages before it are analysed",
            rec.path.display(),
            t.offset,
            t.reason
        ));
    }
    for m in &rec.messages {
        let topic = &*m.topic;
        match &m.message {
            AnyMessage::JobResult(r) if topic == topics.results => match r.detail() {
                Ok(text) => {
                    let _ = a.document(text);
                }
                Err(e) => a.problem(format!("{topic}: unreadable result: {e}")),
            },
            AnyMessage::ParticleSnapshot(s) if topic == topics.particles => a.particles(s.clone()),
            AnyMessage::ContactSnapshot(s) if topic == topics.contacts => a.contacts(s.clone()),
            _ => {}
        }
    }
    Ok(a)
}

/// [`assemble_recording`] of an MCAP file (read through its summary, or linearly up to the
/// last complete chunk of a truncated file).
pub fn assemble_mcap(path: &Path, name: Option<&str>) -> Result<Assembler> {
    let rec = McapReader::open(path)?.read()?;
    assemble_recording(&rec, name)
}
