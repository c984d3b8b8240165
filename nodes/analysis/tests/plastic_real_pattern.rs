//! Probe analysis on a campaign with the pattern of the real A4 data (repro_a4, point
//! sigma22/sigma11 = 1.2): `|deps_P|` is zero at the lowest levels, where only the error of the
//! elastic prediction is measured (it grows with the amplitude and dwarfs the control probe),
//! then on one straight line with a negative offset (the paper's "restored elastic region"),
//! then grows faster than linearly beyond a level b.
//!
//! `deps = S dsigma + max(0, dsigma . xi / E_P + offset) (1 + excess <level - b>) pi + err`,
//! `err` of norm `ERR_PER_LEVEL * level` in a random direction (every probe), the control probe
//! `1e-10`. The numbers are those fitted on repro_a4 p0 (P = 1): E_P = 1.2e4, offset -4.8e-7,
//! xi = 144 deg, pi = 134 deg; the flow rule vanishes below `dsigma . xi = 5.8e-3`, i.e. level
//! 2.04 of `2 sqrt(2) 1e-3`.

use dem_analysis::{PlasticOptions, ProbeSample, analyse_probes};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const XI_DEG: f64 = 144.0;
const PI_DEG: f64 = 134.0;
const E_P: f64 = 1.2e4;
const OFFSET: f64 = -4.8e-7;
const ERR_PER_LEVEL: f64 = 3.5e-9;
const LAST_LINEAR: u32 = 9;
const EXCESS: f64 = 0.6;

fn compliance() -> [[f64; 3]; 3] {
    let det = 1000.0 * 1500.0 - 300.0 * 300.0;
    [
        [1500.0 / det, -300.0 / det, 0.0],
        [-300.0 / det, 1000.0 / det, 0.0],
        [0.0, 0.0, 1.0 / 400.0],
    ]
}

fn campaign(seed: u64) -> Vec<ProbeSample> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let s = compliance();
    let (xi, pi) = (XI_DEG.to_radians(), PI_DEG.to_radians());
    let unit = 2.0 * 2f64.sqrt() * 1e-3;
    let mut out = vec![ProbeSample {
        direction: 0,
        level: 0,
        dsigma: [0.0; 3],
        deps: [6e-11, -8e-11, 0.0],
        converged: true,
    }];
    for d in 0..16u32 {
        let th = (d as f64 * 22.5).to_radians();
        for level in 1..=12u32 {
            let ds = [
                level as f64 * unit * th.cos(),
                level as f64 * unit * th.sin(),
                0.0,
            ];
            let x = ds[0] * xi.cos() + ds[1] * xi.sin();
            let mut y = if x > 0.0 {
                (x / E_P + OFFSET).max(0.0)
            } else {
                0.0
            };
            if level > LAST_LINEAR {
                y *= 1.0 + EXCESS * (level - LAST_LINEAR) as f64;
            }
            let mut deps = [0.0; 3];
            for (r, v) in deps.iter_mut().enumerate() {
                *v = (0..3).map(|c| s[r][c] * ds[c]).sum::<f64>();
            }
            let phi = std::f64::consts::TAU * rng.random::<f64>();
            let e = ERR_PER_LEVEL * level as f64;
            deps[0] += y * pi.cos() + e * phi.cos();
            deps[1] += y * pi.sin() + e * phi.sin();
            out.push(ProbeSample {
                direction: d,
                level,
                dsigma: ds,
                deps,
                converged: true,
            });
        }
    }
    out
}

fn angle_diff(a: f64, b: f64) -> f64 {
    (a - b + 180.0).rem_euclid(360.0) - 180.0
}

/// The noise-floor level is 3 (levels 1-2 carry only the prediction error, which the unloading
/// probes measure, 35-70x the control probe), the linear range ends at 9, and xi, pi, E_P and
/// the negative offset are recovered from levels 3..9; the result does not depend on the run.
#[test]
fn real_pattern_noise_floor_and_linear_range() {
    for seed in 0..4 {
        let probes = campaign(seed);
        let a = analyse_probes(&probes, &compliance(), 1.0, &PlasticOptions::default()).unwrap();
        let lr = &a.linear_range;
        println!(
            "seed {seed}: a..b = {}..{}, rho {:?}\n levels {:?}\n level residual {:?}\n fit {:?}\n pi {:?}",
            lr.first_level,
            lr.last_level,
            lr.range_residual,
            a.levels
                .iter()
                .map(|n| (n.level, n.signal_to_noise))
                .collect::<Vec<_>>(),
            lr.level_residual,
            a.yield_fit,
            a.flow
        );
        assert_eq!(a.noise_floor_level, 3);
        assert_eq!(lr.first_level, 3);
        assert_eq!(lr.last_level, LAST_LINEAR, "{lr:?}");
        assert_eq!(a.recommended_levels, [3, LAST_LINEAR]);
        assert_eq!(a.yield_fit.levels, [3, LAST_LINEAR]);
        // the control probe alone would call everything plastic
        assert!(a.control_noise < 1.1e-10);
        assert!(a.noise_floor > 20.0 * a.control_noise, "{}", a.noise_floor);
        let l1 = &a.levels[0];
        assert!(!l1.above_noise && l1.unloading > 0);
        let y = &a.yield_fit;
        assert!(
            angle_diff(y.angle_deg, XI_DEG).abs() < 1.0,
            "xi {}",
            y.angle_deg
        );
        assert!(
            angle_diff(a.flow.angle_deg, PI_DEG).abs() < 1.0,
            "pi {}",
            a.flow.angle_deg
        );
        assert!((y.e_p / E_P - 1.0).abs() < 0.03, "E_P {}", y.e_p);
        assert!((y.offset / OFFSET - 1.0).abs() < 0.1, "offset {}", y.offset);
        assert!(
            (y.elastic_limit / (-OFFSET * E_P) - 1.0).abs() < 0.1,
            "elastic limit {}",
            y.elastic_limit
        );
        assert!(y.relative_rms_residual < 0.15);
        assert!(angle_diff(a.non_associativity_deg, XI_DEG - PI_DEG).abs() < 1.5);
        // per-level residuals: small inside the range above the kink, large beyond b
        for &(k, r) in &lr.level_residual {
            if (5..=LAST_LINEAR).contains(&k) {
                assert!(r < 0.1, "level {k}: {r}");
            }
            if k > LAST_LINEAR {
                assert!(r > 0.3, "level {k}: {r}");
            }
        }
        // deterministic
        let b = analyse_probes(&probes, &compliance(), 1.0, &PlasticOptions::default()).unwrap();
        assert_eq!(
            serde_json::to_string(&a).unwrap(),
            serde_json::to_string(&b).unwrap()
        );
    }
}
