//! Probe analysis on synthetic campaigns generated from a known flow rule
//! `deps = S dsigma + (<dsigma . xi>/E_P + offset [dsigma . xi > 0]) pi + noise`.

use dem_analysis::{AnalysisError, PlasticOptions, ProbeSample, analyse_probes};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const P: f64 = 1.0;

fn compliance() -> [[f64; 3]; 3] {
    // inverse of C = [[1000, 300, 0], [300, 1500, 0], [0, 0, 400]] (tensor components)
    let det = 1000.0 * 1500.0 - 300.0 * 300.0;
    [
        [1500.0 / det, -300.0 / det, 0.0],
        [-300.0 / det, 1000.0 / det, 0.0],
        [0.0, 0.0, 1.0 / 400.0],
    ]
}

struct Truth {
    xi_deg: f64,
    pi_deg: f64,
    e_p: f64,
    offset: f64,
    noise: f64,
    control: [f64; 3],
    /// plastic part multiplied by `1 + excess (level - knee)` above `knee`
    knee: u32,
    excess: f64,
}

impl Default for Truth {
    fn default() -> Self {
        Truth {
            xi_deg: 110.0,
            pi_deg: 136.0,
            e_p: 1000.0,
            offset: 2e-7,
            noise: 1e-8,
            control: [1e-8, -1e-8, 0.0],
            knee: 99,
            excess: 0.0,
        }
    }
}

/// 16 directions x 12 levels of `2 sqrt(2) P 1e-3`, plus one control probe and two
/// non-converged probes.
fn campaign(t: &Truth, seed: u64) -> Vec<ProbeSample> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let s = compliance();
    let (xi, pi) = (t.xi_deg.to_radians(), t.pi_deg.to_radians());
    let a0 = 2.0 * 2f64.sqrt() * P * 1e-3;
    let mut out = vec![ProbeSample {
        direction: 0,
        level: 0,
        dsigma: [0.0; 3],
        deps: t.control,
        converged: true,
    }];
    for d in 0..16u32 {
        let th = (d as f64 * 22.5).to_radians();
        for level in 1..=12u32 {
            let ds = [
                level as f64 * a0 * th.cos(),
                level as f64 * a0 * th.sin(),
                0.0,
            ];
            let x = ds[0] * xi.cos() + ds[1] * xi.sin();
            let mut y = if x > 0.0 { x / t.e_p + t.offset } else { 0.0 };
            if level > t.knee {
                y *= 1.0 + t.excess * (level - t.knee) as f64;
            }
            let mut deps = [0.0; 3];
            for r in 0..3 {
                deps[r] = (0..3).map(|c| s[r][c] * ds[c]).sum::<f64>();
                deps[r] += t.noise * 3f64.sqrt() * (2.0 * rng.random::<f64>() - 1.0);
            }
            deps[0] += y * pi.cos();
            deps[1] += y * pi.sin();
            out.push(ProbeSample {
                direction: d,
                level,
                dsigma: ds,
                deps,
                converged: true,
            });
        }
    }
    out.push(ProbeSample {
        direction: 3,
        level: 5,
        dsigma: [1.0, 0.0, 0.0],
        deps: [f64::NAN; 3],
        converged: false,
    });
    out.push(ProbeSample {
        direction: 4,
        level: 5,
        dsigma: [0.0, 1.0, 0.0],
        deps: [1.0, 1.0, 0.0],
        converged: false,
    });
    out
}

fn angle_diff(a: f64, b: f64) -> f64 {
    (a - b + 180.0).rem_euclid(360.0) - 180.0
}

/// Recovers xi within 0.5 deg, pi within 0.2 deg, E_P within 1 %, the offset within 10 %,
/// R^2 > 0.999; unloading probes have |deps_P| at the noise level; non-converged probes are
/// excluded and counted.
#[test]
fn recovers_flow_rule() {
    let t = Truth::default();
    for seed in 0..3 {
        let probes = campaign(&t, seed);
        let started = std::time::Instant::now();
        let a = analyse_probes(&probes, &compliance(), P, &PlasticOptions::default()).unwrap();
        let elapsed = started.elapsed();
        assert!(elapsed.as_secs_f64() < 2.0, "16x12 rose took {elapsed:?}");
        println!(
            "seed {seed}: analysis of {} probes in {elapsed:?}",
            probes.len()
        );
        assert_eq!(a.excluded_unconverged, 2);
        assert_eq!(a.control_probes, 1);
        assert_eq!(a.probes.len(), 16 * 12 + 1);
        let y = &a.yield_fit;
        assert!(
            angle_diff(y.angle_deg, t.xi_deg).abs() < 0.5,
            "xi {} vs {}",
            y.angle_deg,
            t.xi_deg
        );
        assert!(
            angle_diff(a.flow.angle_deg, t.pi_deg).abs() < 0.2,
            "pi {}",
            a.flow.angle_deg
        );
        assert!((y.e_p / t.e_p - 1.0).abs() < 0.01, "E_P {}", y.e_p);
        assert!((y.e_p_over_p - y.e_p / P).abs() < 1e-12);
        assert!(
            (y.offset / t.offset - 1.0).abs() < 0.1,
            "offset {}",
            y.offset
        );
        assert!(y.r2 > 0.999, "R2 {}", y.r2);
        assert!(angle_diff(a.non_associativity_deg, t.xi_deg - t.pi_deg).abs() < 0.6);
        assert!(a.flow.spread_deg < 1.0, "spread {}", a.flow.spread_deg);
        assert_eq!(a.flow.against, 0);
        assert_eq!(a.recommended_levels, [1, 12]);
        // unloading directions: |deps_P| ~ noise (sd 1e-8 per component)
        let xi = [t.xi_deg.to_radians().cos(), t.xi_deg.to_radians().sin()];
        for r in &a.probes {
            if r.dsigma[0] * xi[0] + r.dsigma[1] * xi[1] < -1e-12 {
                assert!(
                    r.norm_p < 5e-8,
                    "unloading probe {} |deps_P| = {}",
                    r.index,
                    r.norm_p
                );
            }
        }
        assert!(y.unloading_rms < 3e-8);
    }
}

/// The response stops being homogeneous of degree 1 above level 8 (plastic part 25 % larger
/// per level): the linear range ends at 8 (tolerance 10 % on the relative RMS residual), and
/// xi, E_P are still recovered from levels 1..8.
#[test]
fn linear_range_end() {
    let t = Truth {
        knee: 8,
        excess: 0.25,
        ..Default::default()
    };
    let tol = PlasticOptions {
        linearity_tolerance: 0.1,
        ..Default::default()
    };
    let a = analyse_probes(&campaign(&t, 5), &compliance(), P, &tol).unwrap();
    println!("{:?}\n{:?}", a.linear_range, a.yield_fit);
    assert_eq!(a.linear_range.first_level, 1);
    assert_eq!(a.linear_range.last_level, 8, "{:?}", a.linear_range);
    assert_eq!(a.recommended_levels, [1, 8]);
    assert_eq!(a.yield_fit.levels, [1, 8]);
    assert!(angle_diff(a.yield_fit.angle_deg, t.xi_deg).abs() < 0.5);
    assert!((a.yield_fit.e_p / t.e_p - 1.0).abs() < 0.01);
    // rho(1..k) is within the tolerance up to 8 and beyond it from 9 on
    for &(k, rho) in &a.linear_range.range_residual {
        assert_eq!(rho <= 0.1, k <= 8, "rho(1..{k}) = {rho}");
    }
    // a forced range is used as given
    let opts = PlasticOptions {
        levels: Some([2, 6]),
        ..tol
    };
    let b = analyse_probes(&campaign(&t, 5), &compliance(), P, &opts).unwrap();
    assert_eq!(b.yield_fit.levels, [2, 6]);
}

/// A large control-probe noise (7.1e-7, above the RMS |deps_P| of the unloading probes)
/// puts levels 1-2 below 10x the noise (largest loading |deps_P| 2.9e-6 and 5.9e-6, level 3
/// 8.7e-6): the noise-floor level and the recommended range start at level 3.
#[test]
fn noise_floor_sets_first_level() {
    let t = Truth {
        control: [5e-7, 5e-7, 0.0],
        noise: 1e-9,
        ..Default::default()
    };
    let a = analyse_probes(
        &campaign(&t, 9),
        &compliance(),
        P,
        &PlasticOptions::default(),
    )
    .unwrap();
    assert!((a.control_noise - 2f64.sqrt() * 5e-7).abs() < 1e-15);
    assert!((a.noise_floor - a.control_noise).abs() < 1e-15);
    assert!((a.threshold - 3.0 * a.noise_floor).abs() < 1e-15);
    assert_eq!(a.noise_floor_level, 3);
    assert_eq!(a.linear_range.first_level, 3);
    assert_eq!(a.recommended_levels, [3, 12]);
    let above: Vec<bool> = a.levels.iter().map(|n| n.above_noise).collect();
    assert_eq!(above, [[false; 2].as_slice(), &[true; 10]].concat());
    // unloading probes are at the noise: none is plastic
    let xi = [t.xi_deg.to_radians().cos(), t.xi_deg.to_radians().sin()];
    assert!(
        a.probes
            .iter()
            .filter(|r| r.dsigma[0] * xi[0] + r.dsigma[1] * xi[1] < 0.0)
            .all(|r| !r.plastic)
    );
    assert!(angle_diff(a.yield_fit.angle_deg, t.xi_deg).abs() < 0.5);
    assert!((a.yield_fit.e_p / t.e_p - 1.0).abs() < 0.01);
}

#[test]
fn bad_probe_input_is_named() {
    let t = Truth::default();
    let mut probes = campaign(&t, 1);
    probes[7].dsigma[1] = f64::INFINITY;
    let err = analyse_probes(&probes, &compliance(), P, &PlasticOptions::default()).unwrap_err();
    assert_eq!(err.to_string(), "probes[7].dsigma[1] = inf: must be finite");
    let probes = campaign(&t, 1);
    let err = analyse_probes(&probes, &compliance(), 0.0, &PlasticOptions::default()).unwrap_err();
    assert!(err.to_string().starts_with("pressure = 0"), "{err}");
    let opts = PlasticOptions {
        iterations: 0,
        ..Default::default()
    };
    let err = analyse_probes(&probes, &compliance(), P, &opts).unwrap_err();
    assert!(
        err.to_string().starts_with("options.iterations = 0"),
        "{err}"
    );
    // without a control probe the unloading probes give the noise
    let no_control: Vec<ProbeSample> = probes.iter().copied().filter(|p| p.level > 0).collect();
    let a = analyse_probes(&no_control, &compliance(), P, &PlasticOptions::default()).unwrap();
    assert_eq!(a.control_probes, 0);
    assert_eq!(a.control_noise, 0.0);
    assert!(
        a.noise_floor > 0.0 && a.noise_floor < 3e-8,
        "{}",
        a.noise_floor
    );
    assert_eq!(a.recommended_levels, [1, 12]);
    // no probe at all above level 0: named error
    let only_control: Vec<ProbeSample> = probes.iter().copied().filter(|p| p.level == 0).collect();
    let err =
        analyse_probes(&only_control, &compliance(), P, &PlasticOptions::default()).unwrap_err();
    assert!(matches!(err, AnalysisError::Probes(_)), "{err}");
}
