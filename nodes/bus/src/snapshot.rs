//! Particle and contact-network snapshots of a run on shared memory: slices of
//! [`ParticleRecord`] on `/dem/<run>/particles` and of [`ContactRecord`] on
//! `/dem/<run>/contacts`, each with a [`SnapshotHeader`] as iceoryx2 user header.
//!
//! The record building is pure ([`particle_records`], [`contact_records`]); the services are
//! opened through [`slice_pubsub`] by both ends, so their settings always match.

use anyhow::{Context, Result};
use dem_msgs::{ContactRecord, Header, ParticleRecord, SnapshotHeader, SnapshotKind};
use dem_sim::cell::{Mat2, Vec2};
use dem_sim::engine::SimState;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use crate::ports::Svc;

/// Relative tolerance of the Coulomb bound when classifying a contact as sliding.
pub const SLIDING_TOLERANCE: f64 = 1e-12;

/// The slice services' opener lives with the other ports (one place owns the QoS).
pub use crate::ports::slice_pubsub;

/// The cell matrix H, row-major `[H11, H12, H21, H22]`.
pub fn cell_matrix(h: &Mat2) -> [f64; 4] {
    [h[(0, 0)], h[(0, 1)], h[(1, 0)], h[(1, 1)]]
}

/// Every disk of `state`, in the engine's order: physical position `H s`, fluctuating
/// velocity, angular velocity, radius, mass, net force and torque.
pub fn particle_records(state: &SimState) -> Vec<ParticleRecord> {
    let p = &state.particles;
    let h = state.cell.h;
    (0..p.s.len())
        .map(|k| {
            let r = h * p.s[k];
            ParticleRecord {
                x: r.x,
                y: r.y,
                vx: p.v[k].x,
                vy: p.v[k].y,
                omega: p.omega[k],
                radius: p.radius[k],
                mass: p.mass[k],
                fx: p.force[k].x,
                fy: p.force[k].y,
                torque: p.torque[k],
            }
        })
        .collect()
}

/// The force-carrying contacts of `state` (pairs with `fnorm > 0`), in the engine's pair
/// order: branch `l = H (s_j + n - s_i)`, normal and tangential force of the last force
/// evaluation, overlap `R_i + R_j - |l|` (clamped at 0 against round-off) and the sliding flag
/// (`|F_T| >= mu F_N (1 - 1e-12)`).
pub fn contact_records(state: &SimState) -> Vec<ContactRecord> {
    let p = &state.particles;
    let nl = &state.neighbors;
    let h = state.cell.h;
    let mu = state.law.mu;
    nl.pairs
        .iter()
        .zip(nl.fnorm.iter().zip(nl.ftan.iter()))
        .filter(|(_, (fnorm, _))| **fnorm > 0.0)
        .map(|(pr, (&fnorm, &ftan))| {
            let (i, j) = (pr.i as usize, pr.j as usize);
            let shift = Vec2::new(f64::from(pr.n1), f64::from(pr.n2));
            let l = h * (p.s[j] + shift - p.s[i]);
            let overlap = (p.radius[i] + p.radius[j] - l.norm()).max(0.0);
            let sliding = ftan.abs() >= mu * fnorm * (1.0 - SLIDING_TOLERANCE);
            ContactRecord {
                i: pr.i,
                j: pr.j,
                shift: [i32::from(pr.n1), i32::from(pr.n2)],
                branch: [l.x, l.y],
                normal_force: fnorm,
                tangential_force: ftan,
                overlap,
                sliding: u8::from(sliding),
                _reserved: [0; 7],
            }
        })
        .collect()
}

/// The force `F_ij` on `j` of a contact record: `F_N n + F_T t`, `t = (-n_y, n_x)`.
pub fn contact_force(c: &ContactRecord) -> [f64; 2] {
    let [lx, ly] = c.branch;
    let norm = lx.hypot(ly);
    let (nx, ny) = (lx / norm, ly / norm);
    [
        nx * c.normal_force - ny * c.tangential_force,
        ny * c.normal_force + nx * c.tangential_force,
    ]
}

/// The contact stress `(1/area) sum_c F_c (x) l_c` of a contact network, row-major
/// `[s11, s12, s21, s22]` (row index: force component), compression positive.
pub fn contact_stress(contacts: &[ContactRecord], area: f64) -> [f64; 4] {
    let mut s = [0.0; 4];
    for c in contacts {
        let f = contact_force(c);
        let l = c.branch;
        s[0] += f[0] * l[0];
        s[1] += f[0] * l[1];
        s[2] += f[1] * l[0];
        s[3] += f[1] * l[1];
    }
    s.map(|v| v / area)
}

/// What one snapshot publication sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Published {
    /// Particle records sent.
    pub particles: usize,
    /// Contact records sent.
    pub contacts: usize,
}

/// The two snapshot publishers of a run, with their services (to see who subscribes).
pub struct SnapshotPublishers {
    particles: Publisher<Svc, [ParticleRecord], SnapshotHeader>,
    contacts: Publisher<Svc, [ContactRecord], SnapshotHeader>,
    particle_service: PortFactory<Svc, [ParticleRecord], SnapshotHeader>,
    contact_service: PortFactory<Svc, [ContactRecord], SnapshotHeader>,
}

impl std::fmt::Debug for SnapshotPublishers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SnapshotPublishers").finish_non_exhaustive()
    }
}

type SlicePort<T> = (
    Publisher<Svc, [T], SnapshotHeader>,
    PortFactory<Svc, [T], SnapshotHeader>,
);

fn slice_publisher<T>(
    node: &Node<Svc>,
    run: &str,
    topic: &str,
    initial: usize,
) -> Result<SlicePort<T>>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let service = slice_pubsub::<T>(node, run, topic)?;
    let publisher = service
        .publisher_builder()
        .initial_max_slice_len(initial.max(1))
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .with_context(|| format!("creating the {topic} publisher"))?;
    Ok((publisher, service))
}

fn send_slice<T>(
    publisher: &Publisher<Svc, [T], SnapshotHeader>,
    header: SnapshotHeader,
    records: &[T],
    topic: &str,
) -> Result<()>
where
    T: std::fmt::Debug + Copy + ZeroCopySend + 'static,
{
    let mut sample = publisher
        .loan_slice_uninit(records.len())
        .with_context(|| format!("loaning a {topic} slice of {} records", records.len()))?;
    *sample.user_header_mut() = header;
    let sample = sample.write_from_fn(|k| records[k]);
    sample
        .send()
        .with_context(|| format!("publishing the {topic} snapshot"))?;
    Ok(())
}

impl SnapshotPublishers {
    /// Creates both publishers, sized for `particles` and `contacts` records (they grow by
    /// powers of two when a snapshot is larger).
    pub fn new(node: &Node<Svc>, run: &str, particles: usize, contacts: usize) -> Result<Self> {
        let (particles, particle_service) =
            slice_publisher(node, run, dem_msgs::topics::PARTICLES, particles)?;
        let (contacts, contact_service) =
            slice_publisher(node, run, dem_msgs::topics::CONTACTS, contacts)?;
        Ok(SnapshotPublishers {
            particles,
            contacts,
            particle_service,
            contact_service,
        })
    }

    /// Whether any subscriber is connected to either snapshot topic now. The services keep no
    /// history, so a snapshot published while this is false reaches nobody.
    pub fn has_subscribers(&self) -> bool {
        self.particle_service
            .dynamic_config()
            .number_of_subscribers()
            > 0
            || self
                .contact_service
                .dynamic_config()
                .number_of_subscribers()
                > 0
    }

    /// [`SnapshotPublishers::publish`] if anyone subscribes ([`Self::has_subscribers`]);
    /// otherwise builds nothing and returns `None`.
    pub fn publish_if_subscribed(&self, state: &SimState) -> Result<Option<Published>> {
        if !self.has_subscribers() {
            return Ok(None);
        }
        self.publish(state).map(Some)
    }

    /// Builds, validates and publishes the particle and contact snapshots of `state`.
    pub fn publish(&self, state: &SimState) -> Result<Published> {
        let particles = particle_records(state);
        let contacts = contact_records(state);
        let header = Header::now(state.step, state.time);
        let h = cell_matrix(&state.cell.h);
        let count = |n: usize| u32::try_from(n).context("more than u32::MAX records");
        let ph = SnapshotHeader::new(header, h, SnapshotKind::Particles, count(particles.len())?);
        ph.validate_particles(&particles)
            .context("invalid particle snapshot")?;
        let ch = SnapshotHeader::new(header, h, SnapshotKind::Contacts, count(contacts.len())?);
        ch.validate_contacts(&contacts)
            .context("invalid contact snapshot")?;
        send_slice(&self.particles, ph, &particles, dem_msgs::topics::PARTICLES)?;
        send_slice(&self.contacts, ch, &contacts, dem_msgs::topics::CONTACTS)?;
        Ok(Published {
            particles: particles.len(),
            contacts: contacts.len(),
        })
    }
}

/// The contact-network snapshot of `state` for the analysis: every disk and every
/// force-carrying contact, with the contact stiffnesses and friction of the law.
pub fn network_snapshot(state: &SimState) -> dem_analysis::network::NetworkSnapshot {
    dem_analysis::network::NetworkSnapshot::from_records(
        state.step,
        cell_matrix(&state.cell.h),
        state.law.kn,
        state.law.kt,
        state.law.mu,
        &particle_records(state),
        &contact_records(state),
    )
}

/// Writes [`network_snapshot`] of `state` as JSON to `path` atomically (temporary file, fsync,
/// rename).
pub fn write_network(path: &std::path::Path, state: &SimState) -> Result<()> {
    use std::io::Write;
    let text = serde_json::to_string(&network_snapshot(state)).context("serialising a network")?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let tmp = path.with_extension("tmp");
    let mut f =
        std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    f.write_all(text.as_bytes())
        .and_then(|_| f.sync_all())
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use dem_sim::checkpoint;
    use dem_sim::programme::{LAB_CHECKPOINT, Lab};
    use dem_sim::stress::{StressKind, kinetic_sum, stress_tensor};

    fn fixture() -> Lab {
        let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../sim/tests/fixtures/a4_400.lab.json");
        checkpoint::load(&path, LAB_CHECKPOINT).expect("fixture")
    }

    #[test]
    fn records_validate_and_reproduce_the_contact_stress() {
        let lab = fixture();
        let s = &lab.sim;
        let particles = particle_records(s);
        let contacts = contact_records(s);
        let header = Header::now(s.step, s.time);
        let h = cell_matrix(&s.cell.h);
        SnapshotHeader::new(header, h, SnapshotKind::Particles, particles.len() as u32)
            .validate_particles(&particles)
            .expect("particles");
        SnapshotHeader::new(header, h, SnapshotKind::Contacts, contacts.len() as u32)
            .validate_contacts(&contacts)
            .expect("contacts");
        assert_eq!(particles.len(), s.particles.s.len());
        assert_eq!(contacts.len(), s.neighbors.contacts());
        assert!(!contacts.is_empty());
        let r0 = s.cell.h * s.particles.s[0];
        assert_eq!([particles[0].x, particles[0].y], [r0.x, r0.y]);
        for c in &contacts {
            let sum = s.particles.radius[c.i as usize] + s.particles.radius[c.j as usize];
            assert!(c.overlap > 0.0 && c.overlap < sum);
            assert!(c.tangential_force.abs() <= s.law.mu * c.normal_force * (1.0 + 1e-9));
        }
        let area = s.cell.area();
        let got = contact_stress(&contacts, area);
        let want = stress_tensor(s, StressKind::LoveWeber) - kinetic_sum(s) / area;
        let want = [want[(0, 0)], want[(0, 1)], want[(1, 0)], want[(1, 1)]];
        let scale = want.iter().map(|v| v.abs()).fold(0.0, f64::max);
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() <= 1e-12 * scale, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn snapshots_are_built_only_for_subscribers() {
        let lab = fixture();
        let run = format!("snapshot_subscribers_{}", std::process::id());
        let node = crate::ports::node(&run).expect("node");
        let publishers = SnapshotPublishers::new(&node, &run, 400, 800).expect("publishers");
        assert!(!publishers.has_subscribers());
        assert_eq!(
            publishers.publish_if_subscribed(&lab.sim).expect("skip"),
            None
        );
        let sub = slice_pubsub::<ContactRecord>(&node, &run, dem_msgs::topics::CONTACTS)
            .expect("service")
            .subscriber_builder()
            .create()
            .expect("subscriber");
        assert!(publishers.has_subscribers());
        let sent = publishers
            .publish_if_subscribed(&lab.sim)
            .expect("publish")
            .expect("a subscriber exists");
        assert_eq!(sent.contacts, lab.sim.neighbors.contacts());
        let sample = sub.receive().expect("receive").expect("a contact slice");
        assert_eq!(sample.payload().len(), sent.contacts);
        drop(sample);
        drop(sub);
        assert!(!publishers.has_subscribers());
    }

    #[test]
    fn sliding_flag_follows_the_coulomb_bound() {
        let mut lab = fixture();
        let s = &mut lab.sim;
        s.law.mu = 0.5;
        let k = s
            .neighbors
            .fnorm
            .iter()
            .position(|f| *f > 0.0)
            .expect("a contact");
        let bound = s.law.mu * s.neighbors.fnorm[k];
        s.neighbors.ftan[k] = -bound;
        assert_eq!(contact_records(s)[0].sliding, 1);
        s.neighbors.ftan[k] = 0.5 * bound;
        assert_eq!(contact_records(s)[0].sliding, 0);
    }
}
