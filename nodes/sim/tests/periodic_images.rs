//! Periodic images in a sheared, stretched cell: a pair across each face and each corner gives
//! the same forces as the same pair in the bulk; the affine velocity across the boundary is
//! `L l` like inside.

mod common;

use common::*;
use dem_sim::{Cell, Engine, Mat2, SimState, Vec2};

fn pair_state(cell: &Cell, ri: Vec2, branch: Vec2) -> SimState {
    let inv = cell.h.try_inverse().unwrap();
    let si = inv * ri;
    let sj = inv * (ri + branch);
    let mut p = dem_sim::Particles::new(vec![si, sj], vec![0.55, 0.45], 1.0).unwrap();
    p.v = vec![Vec2::new(0.01, -0.02), Vec2::new(-0.015, 0.005)];
    p.omega = vec![0.3, -0.2];
    let mut s = state(p, cell.clone(), law(1e4, 0.3, 0.9), 1e-4);
    s.cell.l = Mat2::new(1e-3, 2e-3, 2e-3, -1e-3);
    s
}

#[test]
fn a_pair_across_every_face_and_corner_feels_the_bulk_force() {
    let cell = Cell::from_matrix(Mat2::new(10.0, 3.5, 0.0, 9.0));
    let mut shifts_seen = std::collections::BTreeSet::new();
    // four orientations of the branch vector (|l| = 0.918 < R_i + R_j = 1: overlapping)
    for branch in [
        Vec2::new(0.8, 0.45),
        Vec2::new(-0.8, 0.45),
        Vec2::new(0.8, -0.45),
        Vec2::new(-0.8, -0.45),
    ] {
        let mut reference = pair_state(&cell, Vec2::new(6.0, 4.5), branch);
        Engine::new().ensure_ready(&mut reference).unwrap();
        assert_eq!(reference.neighbors.pairs.len(), 1);
        assert_eq!(
            (
                reference.neighbors.pairs[0].n1,
                reference.neighbors.pairs[0].n2
            ),
            (0, 0)
        );
        let f_ref = reference.particles.force.clone();
        let t_ref = reference.particles.torque.clone();
        assert!(
            f_ref[0].norm() > 1.0 && t_ref[0].abs() > 1e-3,
            "the reference must carry normal, tangential and damping forces"
        );
        // disk i just inside each face and corner (reduced coordinates)
        for (s1, s2) in [
            (0.97, 0.5),
            (0.5, 0.97),
            (0.97, 0.97),
            (0.02, 0.5),
            (0.5, 0.02),
            (0.02, 0.02),
            (0.97, 0.02),
            (0.02, 0.97),
        ] {
            let mut s = pair_state(&cell, cell.h * Vec2::new(s1, s2), branch);
            Engine::new().ensure_ready(&mut s).unwrap();
            assert_eq!(s.neighbors.pairs.len(), 1, "at ({s1}, {s2})");
            let p = s.neighbors.pairs[0];
            shifts_seen.insert((p.n1, p.n2));
            let tol = 1e-9 * f_ref[0].norm();
            for k in 0..2 {
                assert!(
                    (s.particles.force[k] - f_ref[k]).norm() < tol,
                    "branch {branch:?} at ({s1}, {s2}): force {k} {:?} vs {:?}",
                    s.particles.force[k],
                    f_ref[k]
                );
                assert!(
                    (s.particles.torque[k] - t_ref[k]).abs() < tol,
                    "at ({s1}, {s2}): torque {k}"
                );
            }
            assert!((s.neighbors.ut[0] - reference.neighbors.ut[0]).abs() < 1e-12);
        }
    }
    // every face and every corner was crossed: all eight non-zero image shifts
    let crossings = shifts_seen.iter().filter(|s| **s != (0, 0)).count();
    assert_eq!(crossings, 8, "image shifts exercised: {shifts_seen:?}");
}
