//! Particle DOFs that no contact constrains: a row of `K_uu` that is exactly zero (and whose
//! row of `K_ue` is zero too). With `K_T = 0` (a frictionless contact law) every disk's
//! rotation is one. Each is an exact floppy mode (a unit vector, eigenvalue 0); the rest of
//! the system, without them, is what the factorisation sees.

use super::{Assembly, FloppyMode};

/// The particle system without its unconstrained DOFs.
pub(super) struct Reduced {
    /// Number of DOFs kept.
    pub n: usize,
    /// Upper-triangle triplets of `K_uu` over the kept DOFs (renumbered).
    pub kuu_upper: Vec<(usize, usize, f64)>,
    /// `K_ue` rows of the kept DOFs.
    pub kue: Vec<[f64; 3]>,
    /// Diagonal of `K_uu` over the kept DOFs.
    pub d: Vec<f64>,
    /// Particle and component of each kept DOF.
    pub owners: Vec<(u32, usize)>,
    /// Particle and component of each unconstrained DOF, in DOF order.
    pub free: Vec<(u32, usize)>,
}

impl Reduced {
    /// Splits `asm` into its unconstrained DOFs (zero diagonal, every entry of its rows of
    /// `K_uu` and `K_ue` exactly zero) and the rest. `d` is `diag K_uu`, `owners` the
    /// particle and component of every DOF of `asm`.
    pub fn new(asm: &Assembly, d: &[f64], owners: &[(u32, usize)]) -> Self {
        let n = asm.n;
        let mut free: Vec<bool> = (0..n)
            .map(|k| d[k] == 0.0 && asm.kue[k].iter().all(|&v| v == 0.0))
            .collect();
        for &(r, c, v) in &asm.kuu_upper {
            if v != 0.0 {
                free[r] = false;
                free[c] = false;
            }
        }
        let mut index = vec![usize::MAX; n];
        let mut kept = 0usize;
        for k in 0..n {
            if !free[k] {
                index[k] = kept;
                kept += 1;
            }
        }
        let keep = |k: usize| index[k] != usize::MAX;
        Reduced {
            n: kept,
            kuu_upper: asm
                .kuu_upper
                .iter()
                .filter(|&&(r, c, _)| keep(r) && keep(c))
                .map(|&(r, c, v)| (index[r], index[c], v))
                .collect(),
            kue: (0..n).filter(|&k| keep(k)).map(|k| asm.kue[k]).collect(),
            d: (0..n).filter(|&k| keep(k)).map(|k| d[k]).collect(),
            owners: (0..n).filter(|&k| keep(k)).map(|k| owners[k]).collect(),
            free: (0..n).filter(|&k| !keep(k)).map(|k| owners[k]).collect(),
        }
    }

    /// The floppy modes of the unconstrained DOFs: one per DOF, eigenvalue 0.
    pub fn free_modes(&self) -> Vec<FloppyMode> {
        self.free
            .iter()
            .map(|&(p, comp)| FloppyMode {
                eigenvalue: 0.0,
                particles: vec![p],
                rotational_fraction: if comp == 2 { 1.0 } else { 0.0 },
            })
            .collect()
    }
}
