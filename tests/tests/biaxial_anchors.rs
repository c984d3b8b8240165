//! Physics anchors of the paper's biaxial tests (Figs. 1-2), at 1400 disks (long: --ignored).
//! A family (contact-deformation driven): small-strain curves collapse when the axial strain
//! is scaled by kappa. B family (rearrangement driven): curves superpose unscaled.

use dem_sim::programme::Family;
use dem_tests::{loading_curve, q_over_p_at};

const N: usize = 1400;

fn spread(values: &[f64]) -> f64 {
    values.iter().cloned().fold(f64::MIN, f64::max)
        - values.iter().cloned().fold(f64::MAX, f64::min)
}

#[test]
#[ignore = "long: three 1400-disk A specimens (run with --ignored)"]
fn a_family_small_strain_curves_collapse_with_kappa_scaled_strain() {
    let families = [Family::A3, Family::A4, Family::A5];
    let curves: Vec<_> = families
        .iter()
        .map(|&f| loading_curve(f, N, 1, (3.0 / f.kappa()).max(3e-4), 200).unwrap())
        .collect();
    for scaled in [0.25, 0.5, 1.0, 2.0] {
        let at = |eps_of: &dyn Fn(Family) -> f64| -> Vec<f64> {
            families
                .iter()
                .zip(&curves)
                .map(|(&f, c)| q_over_p_at(c, eps_of(f)).expect("curve covers the strain"))
                .collect()
        };
        let collapsed = at(&|f| scaled / f.kappa());
        let raw = at(&|_| scaled / 1e4);
        eprintln!(
            "kappa eps22 = {scaled}: q/p = {collapsed:.4?} (spread {:.4}); at eps22 = {:.1e} unscaled: {raw:.4?} (spread {:.4})",
            spread(&collapsed),
            scaled / 1e4,
            spread(&raw)
        );
        // the three specimens differ slightly (z* falls from ~4.16 to ~4.01 with kappa), so the
        // collapse is not exact; it must remove most of the unscaled difference
        assert!(
            spread(&collapsed) < 0.06,
            "A curves do not collapse at kappa eps22 = {scaled}: {collapsed:?}"
        );
        assert!(
            spread(&collapsed) < 0.3 * spread(&raw),
            "scaling does not collapse the curves: {collapsed:?} vs {raw:?}"
        );
    }
}

#[test]
#[ignore = "long: three 1400-disk B specimens (run with --ignored)"]
fn b_family_curves_superpose_unscaled() {
    let families = [Family::B3, Family::B4, Family::B5];
    let curves: Vec<_> = families
        .iter()
        .map(|&f| loading_curve(f, N, 1, 0.01, 2000).unwrap())
        .collect();
    for eps in [0.002, 0.005, 0.01 - 1e-4] {
        let values: Vec<f64> = curves
            .iter()
            .map(|c| q_over_p_at(c, eps).expect("curve covers the strain"))
            .collect();
        eprintln!(
            "eps22 = {eps}: q/p = {values:.4?}, spread {:.4}",
            spread(&values)
        );
        // rearrangement-driven curves of 1400 disks are staircases: different specimens wander
        // by a few hundredths of q/p; a kappa-dependence like the A family's would separate
        // them by tenths
        assert!(
            spread(&values) < 0.08,
            "B curves do not superpose at eps22 = {eps}: {values:?}"
        );
    }
}
