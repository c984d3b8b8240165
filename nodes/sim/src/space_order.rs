//! Numbering the disks of a packing in space order.
//!
//! The engine cuts the pair list, sorted by the lower disk number, into force blocks, and the
//! disks into ranges that follow the blocks; a thread team gives each thread a contiguous
//! share of both. When the disks are numbered as they lie in space, a share is a slab of the
//! cell, and only the pairs along the slabs' two boundaries join disks of different threads.
//! When they are numbered at random (the order a random placement or a file from elsewhere
//! may have), every block joins disks from the whole cell. LAMMPS itself renumbers its atoms
//! in space order every 1000 steps by default (`atom_modify sort`) for the same reason.
//!
//! [`strip_order`] numbers the disks strip by strip: the cell is cut, along its second
//! reduced coordinate, into strips of about a given height, and each strip is walked along the
//! first reduced coordinate, every other strip backwards (a boustrophedon), so that
//! consecutive numbers stay neighbours across the ends of strips too. Renumbering changes the
//! order in which forces are added, hence the last bits of a run, but not the physics; a state
//! keeps its numbering from then on.

use crate::cell::Cell;
use crate::error::{SimError, SimResult};
use crate::particles::Particles;

/// Strip height of [`strip_order`] that the benchmarks use, in mean disk diameters: each strip
/// holds two or three layers of disks (measured on 2 vCPUs, BENCHMARKS.md).
pub const DEFAULT_STRIP_DIAMETERS: f64 = 2.5;

/// The disks of `particles` in `cell` in strip order (see the module doc): `order[k]` is the
/// current number of the disk that gets number `k`. Strips are about `strip_height` (length)
/// high, at least one. Disks at equal positions keep their relative order.
pub fn strip_order(particles: &Particles, cell: &Cell, strip_height: f64) -> SimResult<Vec<usize>> {
    if !(strip_height > 0.0 && strip_height.is_finite()) {
        return Err(SimError::invalid(
            "strip_height",
            strip_height,
            "a positive, finite length",
        ));
    }
    let (_, height) = cell.heights();
    let strips = ((height / strip_height).floor() as usize).max(1);
    let key = |k: usize| -> (usize, f64) {
        let s = particles.s[k];
        let (x, y) = (s.x.rem_euclid(1.0), s.y.rem_euclid(1.0));
        let strip = ((y * strips as f64) as usize).min(strips - 1);
        (strip, if strip.is_multiple_of(2) { x } else { -x })
    };
    let mut order: Vec<usize> = (0..particles.len()).collect();
    if let Some(k) = order.iter().position(|&k| !key(k).1.is_finite()) {
        return Err(SimError::InvalidPacking(format!(
            "disk {k} has a non-finite position: it cannot be placed in a strip"
        )));
    }
    order.sort_by(|&a, &b| {
        let (ka, kb) = (key(a), key(b));
        ka.0.cmp(&kb.0).then(ka.1.total_cmp(&kb.1))
    });
    Ok(order)
}

/// [`strip_order`] with strips of [`DEFAULT_STRIP_DIAMETERS`] mean diameters.
pub fn default_strip_order(particles: &Particles, cell: &Cell) -> SimResult<Vec<usize>> {
    strip_order(
        particles,
        cell,
        DEFAULT_STRIP_DIAMETERS * particles.mean_diameter(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::{Mat2, Vec2};

    /// A 6 x 6 lattice of unit disks in a 6 x 6 cell, listed from the last site to the first.
    fn lattice() -> (Particles, Cell) {
        let s: Vec<Vec2> = (0..36)
            .rev()
            .map(|k| Vec2::new((k % 6) as f64 + 0.5, (k / 6) as f64 + 0.5) / 6.0)
            .collect();
        let particles = Particles::new(s, vec![0.5; 36], 1.0).unwrap();
        (particles, Cell::from_matrix(Mat2::new(6.0, 0.0, 0.0, 6.0)))
    }

    #[test]
    fn strips_are_walked_back_and_forth() {
        let (p, cell) = lattice();
        let order = strip_order(&p, &cell, 2.0).unwrap();
        let mut seen = order.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..36).collect::<Vec<_>>(), "a permutation");
        // three strips of two rows: x ascending in the first and third, descending in the second,
        // the two sites of one x (one per row) in the order they were listed
        let sites: Vec<(f64, f64)> = order
            .iter()
            .map(|&k| (p.s[k].x * 6.0, p.s[k].y * 6.0))
            .collect();
        for (k, &(x, y)) in sites.iter().enumerate() {
            let strip = k / 12;
            assert_eq!((y / 2.0).floor() as usize, strip, "site {k} at ({x}, {y})");
            let column = (k % 12) / 2;
            let expected = if strip % 2 == 0 { column } else { 5 - column };
            assert_eq!(x, expected as f64 + 0.5, "site {k} at ({x}, {y})");
        }
        // listed from the last site: within a column the upper row came first
        assert!(sites[0].1 > sites[1].1);
    }

    #[test]
    fn positions_outside_the_cell_are_wrapped_and_bad_heights_refused() {
        let (mut p, cell) = lattice();
        let before = strip_order(&p, &cell, 2.0).unwrap();
        for s in &mut p.s {
            *s += Vec2::new(1.0, -2.0);
        }
        assert_eq!(strip_order(&p, &cell, 2.0).unwrap(), before);
        // a height above the cell's: one strip, walked forwards
        let one = strip_order(&p, &cell, 100.0).unwrap();
        assert!(
            one.windows(2)
                .all(|w| p.s[w[0]].x.rem_euclid(1.0) <= p.s[w[1]].x.rem_euclid(1.0))
        );
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let err = strip_order(&p, &cell, bad).unwrap_err().to_string();
            assert!(err.contains("strip_height"), "{err}");
        }
    }

    #[test]
    fn renumbering_moves_every_array_and_refuses_what_is_not_a_permutation() {
        let (mut p, cell) = lattice();
        p.radius[3] = 0.4;
        p.v[3] = Vec2::new(1.0, 2.0);
        p.omega[3] = 3.0;
        p.force[3] = Vec2::new(4.0, 5.0);
        p.torque[3] = 6.0;
        let order = default_strip_order(&p, &cell).unwrap();
        let q = p.renumbered(&order).unwrap();
        let at = order.iter().position(|&k| k == 3).unwrap();
        assert_eq!(
            (q.radius[at], q.mass[at], q.inertia[at], q.s[at], q.v[at]),
            (p.radius[3], p.mass[3], p.inertia[3], p.s[3], p.v[3])
        );
        assert_eq!(
            (q.omega[at], q.force[at], q.torque[at]),
            (3.0, p.force[3], 6.0)
        );
        let mut inverse = vec![0; order.len()];
        for (k, &from) in order.iter().enumerate() {
            inverse[from] = k;
        }
        assert_eq!(q.renumbered(&inverse).unwrap(), p);
        let mut twice = order.clone();
        twice[1] = twice[0];
        for bad in [&order[1..], &twice[..], &[0usize; 36][..]] {
            let err = p.renumbered(bad).unwrap_err().to_string();
            assert!(err.contains("renumbering"), "{err}");
        }
        let beyond: Vec<usize> = (1..=36).collect();
        assert!(p.renumbered(&beyond).is_err());
    }
}
