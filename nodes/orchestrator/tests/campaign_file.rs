//! The campaign file: presets of Table 1, the probe rose of DESIGN §3.4, and every field's
//! range checked with an error naming the field.

use dem_orchestrator::campaign::{CampaignFile, ProbeKey};

const BASE: &str = r#"
name = "t"
family = "A4"
output = "out"
"#;

fn resolve(extra: &str) -> anyhow::Result<dem_orchestrator::campaign::Resolved> {
    CampaignFile::parse(&format!("{BASE}{extra}"))?.resolve()
}

fn err(extra: &str) -> String {
    match resolve(extra) {
        Ok(_) => panic!("campaign with `{extra}` was accepted"),
        Err(e) => format!("{e:#}"),
    }
}

#[test]
fn presets_follow_table_1() {
    for (family, kappa, lubricated, ratios) in [
        ("A3", 1e3, true, vec![1.2, 1.4, 1.6, 1.8]),
        ("A4", 1e4, true, vec![1.2, 1.4, 1.6, 1.8]),
        ("A5", 1e5, true, vec![1.8, 1.9]),
        ("B3", 1e3, false, vec![1.2, 1.4, 1.6, 1.8]),
        ("B4", 1e4, false, vec![1.2, 1.4, 1.6, 1.8]),
        ("B5", 1e5, false, vec![1.2, 1.4, 1.6, 1.8]),
    ] {
        let text = format!("name = \"t\"\nfamily = \"{family}\"\noutput = \"o\"\n");
        let r = CampaignFile::parse(&text).unwrap().resolve().unwrap();
        let p = &r.preparation;
        assert_eq!(p.kappa, kappa, "{family}");
        assert_eq!(p.lubricated, lubricated, "{family}");
        assert_eq!(p.mu, 0.3, "{family}");
        assert_eq!(p.zeta, 0.9, "{family}");
        assert_eq!(p.kt_over_kn, 1.0, "{family}");
        assert_eq!(r.biaxial.inertia, 1e-4, "{family}");
        assert_eq!(r.stress_ratios, ratios, "{family}");
        // B families get the large set of 4 levels (paper Fig. 9)
        let large: Vec<u32> = if lubricated { vec![] } else { vec![1, 2, 3, 4] };
        assert_eq!(r.large_levels, large, "{family}");
    }
}

#[test]
fn any_preset_field_can_be_overridden() {
    let r = resolve(
        "[material]\nkappa = 2e4\nmu = 0.5\nzeta = 0.1\nlubricated = false\n\
         [biaxial]\ninertia = 5e-5\n[investigation]\nstress_ratios = [1.5]\n\
         [probes]\nlarge_levels = [2]\nramp_rate = 0.5\n",
    )
    .unwrap();
    assert_eq!(r.preparation.kappa, 2e4);
    assert_eq!(r.preparation.mu, 0.5);
    assert_eq!(r.preparation.zeta, 0.1);
    assert!(!r.preparation.lubricated);
    assert_eq!(r.biaxial.inertia, 5e-5);
    assert_eq!(r.stress_ratios, vec![1.5]);
    assert_eq!(r.large_levels, vec![2]);
    assert_eq!(r.ramp_rate, 0.5);
}

#[test]
fn the_rose_is_the_one_of_design_3_4() {
    let r = resolve("").unwrap();
    let rose = r.rose(0);
    // control + 16 directions x 12 levels
    assert_eq!(rose.len(), 1 + 16 * 12);
    assert_eq!(rose[0].level, 0);
    let p = r.preparation.scale.pressure;
    for key in &rose[1..] {
        let ds = r.dsigma(key);
        let norm = ds[0].hypot(ds[1]);
        let want = f64::from(key.level) * 2.0 * 2f64.sqrt() * p * 1e-3;
        assert!((norm - want).abs() < 1e-15, "{key:?}");
        let angle = ds[1].atan2(ds[0]).to_degrees().rem_euclid(360.0);
        let want_angle = f64::from(key.direction) * 22.5;
        let diff = (angle - want_angle + 180.0).rem_euclid(360.0) - 180.0;
        assert!(diff.abs() < 1e-9, "{key:?}: angle {angle}");
        assert_eq!(ds[2], 0.0);
    }
    // the 45 deg probe at k = 1 adds 2e-3 P to each component
    let k45 = ProbeKey {
        point: 0,
        direction: 2,
        level: 1,
        large: false,
    };
    let ds = r.dsigma(&k45);
    assert!((ds[0] - 2e-3 * p).abs() < 1e-15 && (ds[1] - 2e-3 * p).abs() < 1e-15);
    // the control probe ramps as long as a level-1 probe
    let spec0 = r.probe_spec(&rose[0]);
    let spec1 = r.probe_spec(&k45);
    assert_eq!(spec0.dsigma, [0.0; 3]);
    assert_eq!(spec0.ramp_time, spec1.ramp_time);
    // B: the large set, norm k 2 sqrt(2) P 1e-2
    let b = CampaignFile::parse("name = \"t\"\nfamily = \"B4\"\noutput = \"o\"\n")
        .unwrap()
        .resolve()
        .unwrap();
    let rose = b.rose(1);
    assert_eq!(rose.len(), 1 + 16 * 12 + 16 * 4);
    let last = rose.last().unwrap();
    assert!(last.large && last.level == 4 && last.point == 1);
    let ds = b.dsigma(last);
    assert!((ds[0].hypot(ds[1]) - 4.0 * 2.0 * 2f64.sqrt() * 1e-2).abs() < 1e-14);
    assert_eq!(last.id(), "p1_d15_K04");
}

#[test]
fn unknown_keys_are_refused() {
    let e = err("colour = \"red\"\n");
    assert!(e.contains("colour"), "{e}");
    let e = err("[probes]\ndirection = 8\n");
    assert!(e.contains("direction"), "{e}");
    let e = err(
        "[equilibrium]\nforce = 1e-4\ntorque = 1e-4\nstress = 1e-4\nkinetic = 1e-4\nenergy = 1\n",
    );
    assert!(e.contains("energy"), "{e}");
}

#[test]
fn every_field_is_range_checked() {
    // (fragment, field named in the error)
    let cases = [
        ("", ""),
        ("[specimen]\nparticles = 10\n", "specimen.particles"),
        ("[specimen]\nparticles = 10000000\n", "specimen.particles"),
        ("[specimen]\nd_min = 0\n", "specimen.d_min"),
        ("[specimen]\nd_max = 0.5\n", "specimen.d_max"),
        (
            "[specimen]\ngas_solid_fraction = 0.7\n",
            "specimen.gas_solid_fraction",
        ),
        ("[material]\nkappa = 1\n", "material.kappa"),
        ("[material]\nkt_over_kn = 0\n", "material.kt_over_kn"),
        ("[material]\nmu = -0.1\n", "material.mu"),
        ("[material]\nzeta = nan\n", "material.zeta"),
        (
            "[equilibrium]\nforce = 1e-16\ntorque = 1e-4\nstress = 1e-4\nkinetic = 1e-4\n",
            "equilibrium.force",
        ),
        (
            "[equilibrium]\nforce = 1e-4\ntorque = 0\nstress = 1e-4\nkinetic = 1e-4\n",
            "equilibrium.torque",
        ),
        (
            "[equilibrium]\nforce = 1e-4\ntorque = 1e-4\nstress = 2\nkinetic = 1e-4\n",
            "equilibrium.stress",
        ),
        (
            "[equilibrium]\nforce = 1e-4\ntorque = 1e-4\nstress = 1e-4\nkinetic = inf\n",
            "equilibrium.kinetic",
        ),
        (
            "[time_step]\nc = 0\nallow_unstable = false\n",
            "time_step.c",
        ),
        (
            "[servo]\nlaw = \"bang_bang\"\nrelax_periods = 20\nmodulus_over_kn = 0.5\ncontrol_period = 10\n",
            "servo.law",
        ),
        (
            "[servo]\nlaw = \"pi\"\nrelax_periods = 0.1\nmodulus_over_kn = 0.5\ncontrol_period = 10\n",
            "servo.relax_periods",
        ),
        (
            "[servo]\nlaw = \"pi\"\nrelax_periods = 20\nmodulus_over_kn = 0\ncontrol_period = 10\n",
            "servo.modulus_over_kn",
        ),
        (
            "[servo]\nlaw = \"pi\"\nrelax_periods = 20\nmodulus_over_kn = 0.5\ncontrol_period = 0\n",
            "servo.control_period",
        ),
        (
            "[preparation]\ncompression_inertia = 1\n",
            "preparation.compression_inertia",
        ),
        ("[preparation]\nmax_steps = 10\n", "preparation.max_steps"),
        (
            "[preparation]\ncheck_every = 0\n",
            "preparation.check_every",
        ),
        ("[biaxial]\ninertia = 0.5\n", "biaxial.inertia"),
        (
            "[biaxial]\nservo_max_inertia = 0\n",
            "biaxial.servo_max_inertia",
        ),
        (
            "[biaxial]\nmax_axial_strain = 0.9\n",
            "biaxial.max_axial_strain",
        ),
        ("[biaxial]\nrecord_every = 0\n", "biaxial.record_every"),
        (
            "[investigation]\nstress_ratios = []\n",
            "investigation.stress_ratios",
        ),
        (
            "[investigation]\nstress_ratios = [0.9]\n",
            "investigation.stress_ratios[0]",
        ),
        (
            "[investigation]\nstress_ratios = [1.4, 1.2]\n",
            "investigation.stress_ratios[1]",
        ),
        (
            "[investigation]\nfine_factor = 0.5\n",
            "investigation.fine_factor",
        ),
        (
            "[investigation]\nfine_factor = 1e9\n",
            "investigation.fine_factor",
        ),
        (
            "[investigation]\nmax_steps = 5\n",
            "investigation.max_steps",
        ),
        (
            "[investigation]\ncheck_every = 0\n",
            "investigation.check_every",
        ),
        ("[probes]\ndirections = 0\n", "probes.directions"),
        ("[probes]\nlevels = [0]\n", "probes.levels[0]"),
        ("[probes]\nlevels = [1, 1]\n", "probes.levels[1]"),
        ("[probes]\nlarge_levels = [200]\n", "probes.large_levels[0]"),
        ("[probes]\nramp_rate = -1\n", "probes.ramp_rate"),
        (
            "[probes]\nintegral_factor = 1.5\n",
            "probes.integral_factor",
        ),
        (
            "[probes]\nintegral_factor = -0.1\n",
            "probes.integral_factor",
        ),
        ("[probes]\nmax_steps = 3\n", "probes.max_steps"),
        ("[probes]\ncheck_every = 0\n", "probes.check_every"),
        (
            "[probes]\nmax_steps = 1000\ncontrol_steps = 2000\n",
            "probes.control_steps",
        ),
        ("[run]\nsnapshot_every = 2000000000\n", "run.snapshot_every"),
        (
            "[probes]\nintegral_factor = 0.5\n",
            "probes.integral_factor",
        ),
        ("[run]\nworkers = 0\n", "run.workers"),
        (
            "[run]\nworkers = 1000\noversubscribe = true\n",
            "run.workers",
        ),
    ];
    for (fragment, field) in cases {
        if field.is_empty() {
            resolve(fragment).expect("the base campaign is valid");
            continue;
        }
        let e = err(fragment);
        assert!(
            e.contains(&format!("`{field}`")) && e.contains("allowed"),
            "`{fragment}`: {e}"
        );
    }
    let e = CampaignFile::parse("name = \"Bad-Name\"\nfamily = \"A4\"\noutput = \"o\"\n")
        .unwrap()
        .resolve()
        .unwrap_err()
        .to_string();
    assert!(e.contains("`name`"), "{e}");
    let e = CampaignFile::parse("name = \"t\"\nfamily = \"C9\"\noutput = \"o\"\n")
        .unwrap()
        .resolve()
        .unwrap_err()
        .to_string();
    assert!(e.contains("`family`") && e.contains("A3"), "{e}");
}

#[test]
fn more_workers_than_cores_needs_consent_and_warns() {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let many = cores + 1;
    let e = err(&format!("[run]\nworkers = {many}\n"));
    assert!(
        e.contains("run.workers") && e.contains("oversubscribe"),
        "{e}"
    );
    let r = resolve(&format!("[run]\nworkers = {many}\noversubscribe = true\n")).unwrap();
    assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
    assert!(r.warnings[0].contains("cores"));
}

#[test]
fn launch_scripts_resolve() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch_scripts");
    for name in [
        "small_campaign.toml",
        "small_campaign_pi_servo.toml",
        "paper_campaign.toml",
        "bench_probes_5600.toml",
        "repro_a4.toml",
        "repro_b4.toml",
    ] {
        let path = dir.join(name);
        let file = CampaignFile::load(&path).unwrap_or_else(|e| panic!("{name}: {e:#}"));
        let mut file = file;
        file.run.oversubscribe = true; // CI machines may have fewer cores than the scene asks
        file.resolve().unwrap_or_else(|e| panic!("{name}: {e:#}"));
    }
}

#[test]
fn remote_workers_are_listed_and_checked() {
    let r = resolve(
        "[run]\nworkers = 1\n[[run.remote]]\nname = \"w2\"\ndomain_id = 7\n\
         [[run.remote]]\nname = \"w3\"\ndeadline_s = 1.5\nconnect_s = 5\n",
    )
    .unwrap();
    assert_eq!(r.workers, 1);
    assert_eq!(r.remote.len(), 2);
    assert_eq!(
        (r.remote[0].name.as_str(), r.remote[0].domain_id),
        ("w2", 7)
    );
    assert_eq!(r.remote[0].deadline_s, 3.0);
    assert_eq!(r.remote[1].deadline_s, 1.5);
    // remote workers only: no local one is needed
    let only = resolve("[run]\nworkers = 0\n[[run.remote]]\nname = \"w2\"\n").unwrap();
    assert_eq!((only.workers, only.remote.len()), (0, 1));
    // a campaign without remote workers keeps its identity (resumable as before)
    let plain = resolve("").unwrap();
    let with = resolve("[[run.remote]]\nname = \"w2\"\n").unwrap();
    assert_eq!(
        dem_orchestrator::run::identity_digest(&plain),
        dem_orchestrator::run::identity_digest(&with)
    );
    assert!(!serde_json::to_string(&plain).unwrap().contains("remote"));
    for (fragment, field) in [
        ("[[run.remote]]\nname = \"W-2\"\n", "run.remote[0].name"),
        (
            "[[run.remote]]\nname = \"w2\"\n[[run.remote]]\nname = \"w2\"\n",
            "run.remote[1].name",
        ),
        (
            "[[run.remote]]\nname = \"w2\"\ndomain_id = 233\n",
            "run.remote[0].domain_id",
        ),
        (
            "[[run.remote]]\nname = \"w2\"\ndeadline_s = 0.1\n",
            "run.remote[0].deadline_s",
        ),
        (
            "[[run.remote]]\nname = \"w2\"\nconnect_s = 0\n",
            "run.remote[0].connect_s",
        ),
        ("[run]\nworkers = 0\n", "run.workers"),
    ] {
        let e = err(fragment);
        assert!(
            e.contains(&format!("`{field}`")) && e.contains("allowed"),
            "`{fragment}`: {e}"
        );
    }
    // unknown and missing keys of an entry are named by the TOML reader
    let e = err("[[run.remote]]\nname = \"w2\"\nhost = \"x\"\n");
    assert!(e.contains("unknown field `host`"), "{e}");
    let e = err("[[run.remote]]\ndomain_id = 3\n");
    assert!(e.contains("missing field `name`"), "{e}");
}
