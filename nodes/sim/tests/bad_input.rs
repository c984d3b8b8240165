//! Bad input gets an error naming the field (or line) and the allowed range; nothing panics.

mod common;

use common::*;
use dem_sim::programme::{Family, PreparationSpec, prepare};
use dem_sim::scene::Scene;
use dem_sim::{Cell, ContactLaw, Engine, Mat2, Particles, SimState, TimeStep, Vec2};

fn message(r: Result<impl std::fmt::Debug, dem_sim::SimError>) -> String {
    r.expect_err("must be refused").to_string()
}

#[test]
fn contact_law_ranges() {
    assert!(message(ContactLaw::paper(0.0, 1.0, M1)).contains("`kappa` = 0"));
    assert!(message(ContactLaw::paper(-1e4, 1.0, M1)).contains("kappa"));
    let bad_mu = ContactLaw {
        mu: -0.1,
        ..law(1e4, 0.3, 0.9)
    };
    let m = message(bad_mu.validate());
    assert!(m.contains("`mu` = -0.1") && m.contains(">= 0"), "{m}");
    let bad_zeta = ContactLaw {
        zeta: -1.0,
        ..law(1e4, 0.3, 0.9)
    };
    assert!(message(bad_zeta.validate()).contains("`zeta`"));
    let nan_kn = ContactLaw {
        kn: f64::NAN,
        ..law(1e4, 0.3, 0.9)
    };
    assert!(message(nan_kn.validate()).contains("`kn`"));
    let mut l = law(1e4, 0.3, 0.9);
    assert!(message(l.set_friction(-0.3)).contains("`mu`"));
    assert_eq!(l.mu, 0.3, "a refused change leaves the law as it was");
}

#[test]
fn time_step_factor_ranges() {
    let l = law(1e4, 0.3, 0.9);
    let limit = dem_sim::stability::estimate(&l, M1).c_limit;
    for c in [0.0, -0.1, f64::NAN] {
        let m = message(
            TimeStep {
                c,
                allow_unstable: false,
            }
            .dt(&l, M1, limit),
        );
        assert!(m.contains("`c`"), "{m}");
    }
    let m = message(
        TimeStep {
            c: 1.2 * limit,
            allow_unstable: false,
        }
        .dt(&l, M1, limit),
    );
    assert!(
        m.contains("stability limit") && m.contains("allow_unstable"),
        "{m}"
    );
    assert!(
        TimeStep {
            c: 1.2 * limit,
            allow_unstable: true
        }
        .dt(&l, M1, limit)
        .is_ok()
    );
}

#[test]
fn stability_estimate_is_the_tangential_rotational_mode_without_damping() {
    let undamped = dem_sim::stability::estimate(&law(1e4, 0.3, 0.0), M1);
    assert!((undamped.c_tangential - 2.0 / 6f64.sqrt()).abs() < 1e-12);
    assert_eq!(undamped.c_limit, undamped.c_tangential);
    let damped = dem_sim::stability::estimate(&law(1e4, 0.3, 0.9), M1);
    assert!(damped.c_limit < undamped.c_limit && damped.c_limit == damped.c_normal);
}

#[test]
fn packings_with_nan_or_deep_overlaps_are_refused() {
    let m = message(Particles::new(
        vec![Vec2::new(f64::NAN, 0.5)],
        vec![0.5],
        1.0,
    ));
    assert!(m.contains("disk 0") && m.contains("not finite"), "{m}");
    let m = message(Particles::new(vec![Vec2::new(0.5, 0.5)], vec![-0.5], 1.0));
    assert!(m.contains("radius"), "{m}");
    let cell = Cell::rectangle(10.0, 10.0);
    let p = disks(
        &cell,
        &[Vec2::new(5.0, 5.0), Vec2::new(5.7, 5.0)],
        &[0.5, 0.5],
    );
    let mut s = state(p, cell, law(1e4, 0.3, 0.9), 1e-4);
    let m = message(Engine::new().ensure_ready(&mut s));
    assert!(
        m.contains("disks 0 and 1") && m.contains("allowed: <= 0.1"),
        "{m}"
    );
    let cell = Cell::rectangle(1.05, 10.0);
    let p = disks(&cell, &[Vec2::new(0.5, 5.0)], &[0.5]);
    let mut s = state(p, cell, law(1e4, 0.3, 0.9), 1e-4);
    assert!(message(Engine::new().ensure_ready(&mut s)).contains("too small"));
    let m = message(SimState::new(
        Particles::default(),
        Cell::rectangle(5.0, 5.0),
        law(1e4, 0.3, 0.9),
        -1.0,
        0.1,
    ));
    assert!(m.contains("`dt`"), "{m}");
}

#[test]
fn blow_up_names_step_quantity_and_cause() {
    // c far above the limit (explicitly allowed): the dense fixture explodes within steps
    let mut lab = a4_lab();
    lab.sim.dt *= 12.0; // c = 1.8, limit ~0.49
    let mut engine = Engine::new();
    let mut err = None;
    for _ in 0..2000 {
        if let Err(e) = engine.step(&mut lab.sim, &Mat2::zeros()) {
            err = Some(e);
            break;
        }
    }
    let m = err.expect("must blow up").to_string();
    assert!(
        m.contains("blow-up at step") && m.contains("likely cause"),
        "{m}"
    );
}

#[test]
fn preparation_and_scene_fields_are_checked() {
    let mut spec = PreparationSpec::family(Family::A4, 100, 1);
    spec.gas.solid_fraction = 0.9;
    let m = message(prepare(&spec, |_, _| {}).map(|_| ()));
    assert!(m.contains("solid_fraction") && m.contains("0.55"), "{m}");
    let mut spec = PreparationSpec::family(Family::A4, 100, 1);
    spec.servo.law = "bang_bang".into();
    let m = message(prepare(&spec, |_, _| {}).map(|_| ()));
    assert!(
        m.contains("servo.law") && m.contains("parrinello_rahman"),
        "{m}"
    );
    let m = message(Scene::parse(
        "name = \"x\"\nfamily = \"C7\"\nparticles = 10\n",
        "t.toml",
    ));
    assert!(m.contains("family") && m.contains("A3"), "{m}");
    let m = message(Scene::parse(
        "name = \"x\"\nfamily = \"A4\"\nparticles = 10\n[biaxial]\nspeed = 3\n",
        "t.toml",
    ));
    assert!(m.contains("speed"), "unknown keys are rejected: {m}");
    let m = message(Scene::parse(
        "name = \"x y\"\nfamily = \"A4\"\nparticles = 10\n",
        "t.toml",
    ));
    assert!(m.contains("`name`"), "{m}");
    let ok = Scene::parse("name = \"x\"\nfamily = \"B5\"\nparticles = 10\n[preparation]\nzeta = 0.5\n[preparation.time_step]\nc = 0.1\n", "t.toml").unwrap();
    assert_eq!(
        (
            ok.preparation.zeta,
            ok.preparation.time_step.c,
            ok.preparation.kappa
        ),
        (0.5, 0.1, 1e5)
    );
}

#[test]
fn force_block_counts_outside_1_to_4096_are_refused() {
    let mut list = dem_sim::neighbors::NeighborList::new(0.1);
    for bad in [0, 4097] {
        let m = message(list.set_force_blocks_count(bad));
        assert!(
            m.contains("`force_blocks`") && m.contains("from 1 to 4096"),
            "{m}"
        );
    }
    assert_eq!(
        list.force_blocks_count(),
        dem_sim::force_blocks::FORCE_BLOCKS,
        "a refused count leaves the list as it was"
    );
    list.set_force_blocks_count(4096)
        .expect("the largest count");
    let spec = PreparationSpec {
        force_blocks: 0,
        ..PreparationSpec::family(Family::A4, 16, 1)
    };
    assert!(message(spec.initial_lab()).contains("`force_blocks` = 0"));
}

#[test]
fn a_checkpointed_pair_list_that_does_not_fit_the_packing_is_refused() {
    // a list read back from a checkpoint is checked when an engine first sees the state: a
    // pair naming a disk beyond the packing, or a contact state of the wrong length, is an
    // error naming the field and the allowed range, not a panic in the force pass
    let n = a4_lab().sim.particles.len();
    let mut lab = a4_lab();
    lab.sim.neighbors.pairs[3].j = n as u32;
    let m = message(Engine::new().step(&mut lab.sim, &Mat2::zeros()));
    assert!(
        m.contains("neighbors.pairs[3]") && m.contains(&format!("i < j < {n}")),
        "{m}"
    );
    let mut lab = a4_lab();
    lab.sim.neighbors.ut.pop();
    let m = message(Engine::new().run(&mut lab.sim, &Mat2::zeros(), 5));
    assert!(
        m.contains("neighbors.ut") && m.contains("one entry per pair"),
        "{m}"
    );
    // the fixture itself passes
    let mut lab = a4_lab();
    Engine::new().step(&mut lab.sim, &Mat2::zeros()).unwrap();
}

#[test]
fn a_tiling_beyond_the_32_bit_disk_indices_is_refused() {
    // 4296 disks x 1000^2 copies is just above u32::MAX disks
    let n = 4296;
    let s = (0..n)
        .map(|k| Vec2::new((k % 66) as f64 / 66.0, (k / 66) as f64 / 66.0))
        .collect();
    let p = Particles::new(s, vec![0.001; n], 1.0).unwrap();
    let cell = Cell::from_matrix(Mat2::identity());
    let m = message(dem_sim::tiling::tile(&p, &cell, 1000));
    assert!(
        m.contains("replicate") && m.contains("at most 999 for 4296 disks"),
        "{m}"
    );
    // the largest allowed count is not refused by the check (only 2 x 2 is built here)
    assert!(dem_sim::tiling::tile(&p, &cell, 2).is_ok());
}
