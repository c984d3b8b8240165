//! The analysis of a whole run directory: a synthetic campaign (triangular-lattice networks,
//! probes generated from the lattice's closed-form compliance plus a known plastic
//! mechanism) analysed end to end, its outputs, determinism, and bad input.

mod common;

use std::path::{Path, PathBuf};

use common::triangular_lattice;
use dem_analysis::{NetworkSnapshot, RunInput, analyse, analyse_run, write_outputs};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};

const P: f64 = 1.0;
const KN: f64 = 1.0e4;
const KT: f64 = 5.0e3;
const XI_DEG: f64 = 110.0;
const PI_DEG: f64 = 136.0;
const E_P: f64 = 800.0;
const LEVELS: [u32; 4] = [1, 2, 4, 8];

/// A fresh temporary directory for one test.
fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dem_analysis_run_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("points")).unwrap();
    d
}

fn lattice() -> NetworkSnapshot {
    triangular_lattice(6, 4, 0.5, KN, KT, 0.8)
}

/// Closed form of the lattice (tests/stiffness.rs): B = sqrt(3)/2 K_N, G = sqrt(3)/4 (K_N + K_T),
/// C = [[B+G, B-G, 0], [B-G, B+G, 0], [0, 0, 2G]] (tensor components).
fn lattice_c() -> [[f64; 3]; 3] {
    let b = 3f64.sqrt() / 2.0 * KN;
    let g = 3f64.sqrt() / 4.0 * (KN + KT);
    [
        [b + g, b - g, 0.0],
        [b - g, b + g, 0.0],
        [0.0, 0.0, 2.0 * g],
    ]
}

fn lattice_s() -> [[f64; 3]; 3] {
    let c = lattice_c();
    let det = c[0][0] * c[1][1] - c[0][1] * c[1][0];
    [
        [c[1][1] / det, -c[0][1] / det, 0.0],
        [-c[1][0] / det, c[0][0] / det, 0.0],
        [0.0, 0.0, 1.0 / c[2][2]],
    ]
}

/// Probes of one point: 16 directions x LEVELS of `2 sqrt(2) P 1e-3` and a control probe,
/// `deps = S dsigma + <dsigma . xi>/E_P pi + noise`.
fn probes(point: u32, seed: u64) -> Vec<Value> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let s = lattice_s();
    let (xi, pi) = (XI_DEG.to_radians(), PI_DEG.to_radians());
    let unit = 2.0 * 2f64.sqrt() * P * 1e-3;
    let start = [P, 1.5 * P, 0.0];
    let mut out = vec![json!({
        "id": format!("p{point}_control"), "point": point, "direction": 0, "level": 0,
        "large_set": false, "dsigma": [0.0, 0.0, 0.0], "deps": [2e-10, -1e-10, 0.0],
        "converged": true, "steps": 800, "stress_start": start, "stress_end": start,
    })];
    for d in 0..16u32 {
        let th = (d as f64 * 22.5).to_radians();
        for &level in &LEVELS {
            let ds = [
                level as f64 * unit * th.cos(),
                level as f64 * unit * th.sin(),
                0.0,
            ];
            let x = ds[0] * xi.cos() + ds[1] * xi.sin();
            let y = if x > 0.0 { x / E_P } else { 0.0 };
            let mut deps = [0.0; 3];
            for r in 0..3 {
                deps[r] = (0..3).map(|c| s[r][c] * ds[c]).sum::<f64>()
                    + 2e-10 * (2.0 * rng.random::<f64>() - 1.0);
            }
            deps[0] += y * pi.cos();
            deps[1] += y * pi.sin();
            let end = [start[0] + ds[0], start[1] + ds[1], start[2] + ds[2]];
            out.push(json!({
                "id": format!("p{point}_d{d:02}_k{level:02}"), "point": point, "direction": d,
                "level": level, "large_set": false, "dsigma": ds, "deps": deps,
                "converged": !(d == 3 && level == 8), "steps": 900,
                "stress_start": start, "stress_end": end,
            }));
        }
    }
    out
}

/// A run directory with two points (p0, p1) of the same lattice.
fn synthetic_run(name: &str) -> PathBuf {
    let dir = temp_dir(name);
    let net = lattice();
    let mut points = Vec::new();
    for (i, ratio) in [(0u32, 1.2), (1, 1.8)] {
        let rel = format!("points/point_p{i}.network.json");
        std::fs::write(dir.join(&rel), serde_json::to_string(&net).unwrap()).unwrap();
        points.push(json!({
            "index": i, "target_stress_ratio": ratio, "reached": true, "stress_ratio": ratio + 1e-3,
            "fork_step": 1000 + 500 * i as u64, "checkpoint": format!("checkpoints/point_p{i}.ckpt.json"),
            "network": rel, "hold": {"converged": true, "steps": 100},
            "probes": {"total": 65, "done": 65, "not_converged": 1, "failed": 0},
        }));
    }
    let manifest = json!({
        "name": "synthetic", "family": "A4", "pressure": P, "kn": KN, "kt": KT,
        "campaign": {"probes": {"directions": 16, "levels": LEVELS}, "preparation": {"kappa": KN / P}},
        "points": points, "files": {}, "complete": true,
    });
    std::fs::write(
        dir.join("campaign.json"),
        serde_json::to_string_pretty(&manifest).unwrap(),
    )
    .unwrap();
    let mut all = probes(0, 1);
    all.extend(probes(1, 2));
    std::fs::write(
        dir.join("probes.json"),
        serde_json::to_string(&all).unwrap(),
    )
    .unwrap();
    let mut csv = String::from(
        "step,time_t0,eps11,eps22,eps12,eps_v,s11_P,s22_P,s12_P,q_over_p,z,z_star,solid_fraction\n",
    );
    for k in 0..=40u64 {
        let e22 = 1e-4 * k as f64;
        let r = 1.0 + 1.2 * (1.0 - (-(k as f64) / 5.0).exp());
        csv.push_str(&format!(
            "{},{},{},{},0,{},1,{},0,{},4,4,0.9\n",
            250 * k,
            0.1 * k as f64,
            -0.6 * e22,
            e22,
            0.4 * e22,
            r,
            (r - 1.0) / (r + 1.0)
        ));
    }
    std::fs::write(dir.join("loading_curve.csv"), csv).unwrap();
    dir
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * b.abs()
}

fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

#[test]
fn synthetic_campaign_end_to_end() {
    let dir = synthetic_run("e2e");
    let a = analyse_run(&dir).unwrap();
    let s = &a.summary;
    assert_eq!(s.name, "synthetic");
    assert_eq!(s.family, "A4");
    assert_eq!(s.kappa, Some(KN / P));
    assert_eq!(s.points.len(), 2);
    assert!(s.orphan_probes.is_empty());
    let c_ref = lattice_c();
    for p in &s.points {
        assert!(p.error.is_none(), "{:?}", p.error);
        let el = p.elastic.as_ref().unwrap();
        for r in 0..3 {
            for c in 0..3 {
                assert!(
                    (el.c[r][c] - c_ref[r][c]).abs() <= 1e-9 * c_ref[0][0],
                    "C {:?} vs closed form {c_ref:?}",
                    el.c
                );
            }
        }
        assert_eq!(el.z, 6.0);
        assert_eq!(el.z_star, 6.0);
        assert_eq!(el.rattlers, 0);
        assert_eq!(el.floppy_modes, 0);
        // disks of radius 1/2 in a triangular lattice of spacing 1: pi / (2 sqrt 3)
        assert!(close(
            el.solid_fraction,
            std::f64::consts::PI / (2.0 * 3f64.sqrt()),
            1e-9
        ));
        assert!(el.geometric_effect.unwrap() > 0.0);
        assert_eq!(p.dsigma_source, "measured");
        assert_eq!(p.probes.total, 65);
        assert_eq!(
            p.probes.excluded_unconverged,
            vec![format!("p{}_d03_k08", p.index)]
        );
        assert_eq!(p.probes.control, 1);
        let r = p.plastic.as_ref().unwrap().result.as_ref().unwrap();
        assert!(angle_diff(r.pi_deg, PI_DEG) < 0.5, "pi {}", r.pi_deg);
        assert!(angle_diff(r.xi_deg, XI_DEG) < 1.0, "xi {}", r.xi_deg);
        assert!(close(r.e_p, E_P, 0.02), "E_P {}", r.e_p);
        assert!(close(r.e_p_over_p, E_P / P, 0.02));
        assert!(r.r2 > 0.999, "R2 {}", r.r2);
        assert!(r.offset.abs() < 1e-8, "offset {}", r.offset);
        assert_eq!(r.linear_range, [1, 8]);
        assert_eq!(r.recommended_levels, [1, 8]);
        assert!(angle_diff(r.non_associativity_deg, XI_DEG - PI_DEG) < 1.0);
        let unit = 2.0 * 2f64.sqrt() * 1e-3;
        assert!(close(r.recommended_amplitude_over_p[1], 8.0 * unit, 1e-9));
    }

    // outputs: every figure in SVG and PNG, non-empty; the report links the SVGs
    let out = dir.join("analysis");
    let written = write_outputs(&a, &out).unwrap();
    assert!(
        written.figure_errors.is_empty(),
        "{:?}",
        written.figure_errors
    );
    let mut stems = vec!["loading_curve".to_string(), "plastic_all".to_string()];
    for i in 0..2 {
        for f in ["rose", "elastic", "increments", "plastic", "network"] {
            stems.push(format!("{f}_p{i}"));
        }
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for stem in &stems {
        let svg = std::fs::read_to_string(out.join(format!("{stem}.svg"))).unwrap();
        assert!(svg.starts_with("<svg") && svg.len() > 1000, "{stem}.svg");
        let png = std::fs::read(out.join(format!("{stem}.png"))).unwrap();
        assert!(
            png.starts_with(b"\x89PNG\r\n\x1a\n") && png.len() > 5000,
            "{stem}.png"
        );
        assert!(
            report.contains(&format!("({stem}.svg)")),
            "report links {stem}"
        );
    }
    for f in ["summary.json", "probes_analysis.csv", "report.md"] {
        assert!(std::fs::metadata(out.join(f)).unwrap().len() > 0, "{f}");
    }
    let csv = std::fs::read_to_string(out.join("probes_analysis.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 * 64);

    // byte-for-byte deterministic summary from a second, independent analysis
    let b = analyse_run(&dir).unwrap();
    let out2 = dir.join("analysis2");
    write_outputs(&b, &out2).unwrap();
    let j1 = std::fs::read(out.join("summary.json")).unwrap();
    let j2 = std::fs::read(out2.join("summary.json")).unwrap();
    assert!(j1 == j2, "summary.json differs between two runs");
    assert_eq!(
        std::fs::read(out.join("probes_analysis.csv")).unwrap(),
        std::fs::read(out2.join("probes_analysis.csv")).unwrap()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The same input built in memory (as a live subscriber or a replay would) gives the same
/// summary as the run directory.
#[test]
fn in_memory_input_matches_directory() {
    let dir = synthetic_run("memory");
    let from_dir = RunInput::from_dir(&dir).unwrap();
    let mut built = from_dir.clone();
    for p in built.points.iter_mut() {
        p.network = Ok(lattice());
    }
    let a = dem_analysis::run::summary_json(&analyse(&from_dir));
    let b = dem_analysis::run::summary_json(&analyse(&built));
    assert_eq!(a, b);
    let _ = std::fs::remove_dir_all(&dir);
}

fn edit_manifest(dir: &Path, f: impl FnOnce(&mut Value)) {
    let path = dir.join("campaign.json");
    let mut m: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    f(&mut m);
    std::fs::write(&path, serde_json::to_string_pretty(&m).unwrap()).unwrap();
}

#[test]
fn manifest_without_pressure_or_points_is_an_error_naming_the_key() {
    let dir = synthetic_run("nopressure");
    edit_manifest(&dir, |m| {
        m.as_object_mut().unwrap().remove("pressure");
    });
    let e = format!("{:#}", analyse_run(&dir).unwrap_err());
    assert!(e.contains("`pressure`"), "{e}");
    edit_manifest(&dir, |m| {
        m["pressure"] = json!(1.0);
        m.as_object_mut().unwrap().remove("points");
    });
    let e = format!("{:#}", analyse_run(&dir).unwrap_err());
    assert!(e.contains("`points`"), "{e}");
    edit_manifest(&dir, |m| {
        m["points"] = json!([{"index": 0}]);
    });
    let e = format!("{:#}", analyse_run(&dir).unwrap_err());
    assert!(e.contains("target_stress_ratio"), "{e}");
    std::fs::remove_file(dir.join("campaign.json")).unwrap();
    let e = format!("{:#}", analyse_run(&dir).unwrap_err());
    assert!(e.contains("campaign.json"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn missing_network_is_reported_and_the_other_point_analysed() {
    let dir = synthetic_run("nonet");
    std::fs::remove_file(dir.join("points/point_p1.network.json")).unwrap();
    let a = analyse_run(&dir).unwrap();
    let p0 = &a.summary.points[0];
    let p1 = &a.summary.points[1];
    assert!(p0.error.is_none() && p0.plastic.as_ref().unwrap().result.is_some());
    let e = p1.error.as_ref().unwrap();
    assert!(
        e.contains("point_p1.network.json") && e.contains("missing"),
        "{e}"
    );
    assert!(p1.elastic.is_none() && p1.plastic.is_none());
    // partial results are written, the error is in summary.json
    let out = dir.join("analysis");
    let w = write_outputs(&a, &out).unwrap();
    assert!(w.figure_errors.is_empty());
    let s: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert!(
        s["points"][1]["error"]
            .as_str()
            .unwrap()
            .contains("missing")
    );
    assert!(s["points"][0]["plastic"]["xi_deg"].is_number());
    assert!(out.join("plastic_p0.png").exists() && !out.join("plastic_p1.png").exists());
    // no `network` key at all
    edit_manifest(&dir, |m| {
        m["points"][1].as_object_mut().unwrap().remove("network");
    });
    let a = analyse_run(&dir).unwrap();
    let e = a.summary.points[1].error.as_ref().unwrap();
    assert!(e.contains("no `network`"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn nan_in_a_network_names_the_field() {
    let dir = synthetic_run("nan");
    // serde_json writes a NaN as null
    let mut net = lattice();
    net.particles[3].x = f64::NAN;
    std::fs::write(
        dir.join("points/point_p0.network.json"),
        serde_json::to_string(&net).unwrap(),
    )
    .unwrap();
    let a = analyse_run(&dir).unwrap();
    let e = a.summary.points[0].error.as_ref().unwrap();
    assert!(e.contains("particles[3].x") && e.contains("null"), "{e}");
    assert!(a.summary.points[1].error.is_none());
    // the same NaN from an in-memory source (no JSON on the way)
    let mut input = RunInput::from_dir(&dir).unwrap();
    input.points[0].network = Ok(net);
    let a = analyse(&input);
    let e = a.summary.points[0].error.as_ref().unwrap();
    assert!(e.contains("particles[3].x") && e.contains("finite"), "{e}");
    // a NaN in a probe: that probe is excluded and named, the point analysed
    input.points[0].network = Ok(lattice());
    input.probes[5].deps[1] = f64::NAN;
    let id = input.probes[5].id.clone();
    let a = analyse(&input);
    let p = &a.summary.points[0];
    assert!(p.error.is_none());
    assert_eq!(p.probes.excluded_invalid.len(), 1);
    assert!(p.probes.excluded_invalid[0].starts_with(&id));
    assert!(p.plastic.as_ref().unwrap().result.is_some());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn probes_without_a_matching_point_are_reported() {
    let dir = synthetic_run("orphan");
    let path = dir.join("probes.json");
    let mut all: Vec<Value> =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let mut stray = all[1].clone();
    stray["id"] = json!("p7_d00_k01");
    stray["point"] = json!(7);
    all.push(stray);
    let mut no_level = all[2].clone();
    no_level.as_object_mut().unwrap().remove("level");
    all.push(no_level);
    std::fs::write(&path, serde_json::to_string(&all).unwrap()).unwrap();
    let a = analyse_run(&dir).unwrap();
    assert_eq!(a.summary.orphan_probes, vec!["p7_d00_k01".to_string()]);
    let w = a.summary.warnings.join("\n");
    assert!(w.contains("p7_d00_k01") && w.contains("point 7"), "{w}");
    assert!(w.contains("no `point` or no `level`"), "{w}");
    assert!(a.summary.points.iter().all(|p| p.error.is_none()));
    assert_eq!(a.summary.points[0].probes.total, 65);
    let _ = std::fs::remove_dir_all(&dir);
}
