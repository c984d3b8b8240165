//! The elastic stiffness matrix of a contact network and its static condensation to the
//! macroscopic 3x3 stiffness (DESIGN §4, paper §3).
//!
//! # Degrees of freedom and conventions
//!
//! - Per non-rattler disk p: the fluctuating displacement `u_p = (u_x, u_y)` (length, d) and
//!   the rotation `theta_p` (radians, **counter-clockwise positive**). The displacement of
//!   disk 0 of the network (the non-rattler with the smallest index, [`Stiffness::fixed_particle`])
//!   is fixed to remove the global translation of the periodic cell.
//! - The macroscopic strain increment `deps = (e11, e22, e12)`, **compression positive**,
//!   `e12` the **tensor** component (engineering shear is `2 e12`). The affine displacement
//!   field is `-deps . x`, so a positive `e11` shortens branch vectors along x.
//! - Relative displacement at a contact between `i` and the image of `j`, branch `l`,
//!   `n = l/|l|`, `t = (-n_y, n_x)`: the displacement of the material point of `j` at the
//!   contact minus that of `i`,
//!   `dU = u_j - u_i - (theta_i R_i + theta_j R_j) t - deps . l`.
//!   The lever arms are the **radii** `R_i`, `R_j` (not radii minus half the overlap). The
//!   minus sign before the rotations follows from `theta x (R_i n) = theta R_i t` at `i` and
//!   `theta x (-R_j n) = -theta R_j t` at `j` with counter-clockwise positive rotations.
//! - Every force-carrying contact (`normal_force > 0`), sliding or not, stores the energy
//!   `W_c = 1/2 [K_N (dU.n)^2 + K_T (dU.t)^2]` (the elastic matrix of the paper, not a tangent
//!   matrix). With [`StiffnessOptions::geometric`] it also stores the geometric (pre-stress)
//!   term `-1/2 (F_N/|l|) (dl.t)^2` with `dl = u_j - u_i - deps . l` the change of the branch
//!   vector (rotations do not move centres): a compressive contact force softens transverse
//!   motion. This is of relative order `F_N / (K_N |l|) ~ 1/kappa`. The tangential force's
//!   own geometric term is not included.
//!
//! # What C maps
//!
//! `W(deps) = min_u sum_c W_c = 1/2 deps^T K* deps` with `K* = K_ee - K_eu K_uu^+ K_ue`, the
//! Hessian of the energy with respect to the three numbers `(e11, e22, e12)`. The work per
//! unit area of a stress increment is `s11 e11 + s22 e22 + 2 s12 e12` (both compression
//! positive), so `(s11, s22, 2 s12) = (K*/A) deps`. The stiffness returned is
//! `C = diag(1, 1, 1/2) K*/A`, which maps tensor components to tensor components:
//! `(ds11, ds22, ds12) = C (de11, de22, de12)`, i.e.
//! `C = [[C1111, C1122, 2 C1112], [C2211, C2222, 2 C2212], [C1211, C1222, 2 C1212]]`
//! in terms of the fourth-order tensor. C is therefore not symmetric as a matrix
//! (`C[0][2] = 2 C[2][0]`); [`Stiffness::energy_form`] is the symmetric `K*/A`. The compliance
//! `S = C^-1` maps tensor stress components to tensor strain components: `deps_E = S dsigma`.
//! Units: C in force/length (stress), S in length/force.
//!
//! # Rattlers and floppy modes
//!
//! Rattlers are disks with fewer than [`StiffnessOptions::min_contacts`] (2) force-carrying
//! contacts, removed recursively (removing one removes its contacts). Floppy modes are
//! zero-energy motions of the remaining disks (a chain, gear-like rolling, a disconnected
//! cluster). They are found as the generalised eigenvectors of `K_uu z = lambda D z`
//! (`D = diag K_uu`) with `lambda < floppy_tolerance`, by subspace inverse iteration on the
//! factor of `K_uu + delta D`. A floppy mode never couples to the strain (`K_eu z = 0` since
//! the whole matrix is positive semi-definite), so it carries no energy under any strain and
//! `C` is well defined on the remaining DOFs: with [`FloppyPolicy::Condense`] (default) the
//! floppy directions are projected out and C is the exact condensation over the rest; with
//! [`FloppyPolicy::Error`] an [`AnalysisError::FloppyModes`] is returned. Either way the modes
//! are reported, never a NaN C.
//!
//! A DOF that no contact constrains at all (a zero row of `K_uu`: every disk's rotation when
//! `K_T = 0`, a frictionless contact law) is an exact floppy mode of its own (eigenvalue 0,
//! one disk); it is taken out before the factorisation. The lowest generalised eigenvalues
//! found are reported in [`Stiffness::lowest_eigenvalues`].

use faer::Side;
use faer::prelude::Solve;
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, MatRef};
use serde::{Deserialize, Serialize};

use crate::error::AnalysisError;
use crate::network::NetworkSnapshot;

mod free_dofs;
use free_dofs::Reduced;

/// What to do when the network has floppy modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum FloppyPolicy {
    /// Report the modes and condense over the DOFs orthogonal to them (exact: the modes carry
    /// no energy under any strain).
    #[default]
    Condense,
    /// Return [`AnalysisError::FloppyModes`].
    Error,
}

/// Options of the stiffness computation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StiffnessOptions {
    /// Include the geometric (pre-stress) term `-(F_N/|l|) t t` of the normal forces.
    /// Off by default (the paper's elastic matrix).
    pub geometric: bool,
    /// Rattler threshold: disks with fewer force-carrying contacts are removed recursively.
    /// Default 2 (frictional disks). A contact of a disk with its own image counts twice.
    pub min_contacts: usize,
    /// What to do with floppy modes.
    pub floppy: FloppyPolicy,
    /// A mode is floppy when its generalised eigenvalue `z^T K z / z^T D z`
    /// (`D = diag K_uu`, dimensionless) is below this. Default 1e-9.
    pub floppy_tolerance: f64,
    /// Relative regularisation `delta` of the factorised matrix `K_uu + delta D`, removed
    /// again by iterative refinement. Default 1e-12.
    pub regularisation: f64,
}

impl Default for StiffnessOptions {
    fn default() -> Self {
        StiffnessOptions {
            geometric: false,
            min_contacts: 2,
            floppy: FloppyPolicy::Condense,
            floppy_tolerance: 1e-9,
            regularisation: 1e-12,
        }
    }
}

/// A zero-energy mode of the non-rattler network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FloppyMode {
    /// Generalised eigenvalue `z^T K z / z^T D z`, dimensionless, ~0 (below the tolerance).
    pub eigenvalue: f64,
    /// Particles (snapshot indices, sorted) carrying at least 1e-3 of the largest share of the
    /// mode's `z^T D z`. The basis of a multi-dimensional null space is not unique, so the
    /// union over all modes is the meaningful set.
    pub particles: Vec<u32>,
    /// Share of `z^T D z` in the rotations (0..=1): 1 for pure rolling modes.
    pub rotational_fraction: f64,
}

/// The smallest generalised eigenvalues `lambda` of `K_uu z = lambda D z` (`D = diag K_uu`),
/// dimensionless. From the sparse path they are Ritz values of the subspace iteration (upper
/// bounds, accurate for the lowest); from the dense path they are exact. An unconstrained DOF
/// (a disk's rotation when `K_T = 0`) has `lambda = 0`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct LowestEigenvalues {
    /// The smallest eigenvalue, floppy modes included (`None` without particle DOFs).
    pub smallest: Option<f64>,
    /// The smallest eigenvalue above the floppy tolerance: the softest non-floppy mode
    /// (`None` when every DOF is floppy or none was resolved).
    pub smallest_rigid: Option<f64>,
}

/// The condensed macroscopic stiffness of a network. See the module documentation for the
/// conventions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stiffness {
    /// `C`, force/length: `(ds11, ds22, ds12) = C (de11, de22, de12)`, tensor components,
    /// compression positive. Row/column order (11, 22, 12).
    pub c: [[f64; 3]; 3],
    /// Compliance `S = C^-1`, length/force: `deps_E = S dsigma`, tensor components.
    pub s: [[f64; 3]; 3],
    /// The symmetric energy form `K*/A`, force/length: `W/A = 1/2 deps^T K*/A deps` with
    /// `deps = (e11, e22, e12)`. `c = diag(1, 1, 1/2) energy_form`.
    pub energy_form: [[f64; 3]; 3],
    /// Rattlers (snapshot indices, sorted): excluded from the network.
    pub rattlers: Vec<u32>,
    /// Number of non-rattler particles.
    pub active_particles: usize,
    /// Number of force-carrying contacts between non-rattlers (those in the matrix).
    pub active_contacts: usize,
    /// The non-rattler whose displacement is fixed (removes the global translation).
    pub fixed_particle: u32,
    /// Number of particle DOFs condensed (3 per non-rattler minus 2).
    pub dofs: usize,
    /// The floppy modes found (empty for a rigid network).
    pub floppy_modes: Vec<FloppyMode>,
    /// The lowest generalised eigenvalues `z^T K_uu z / z^T D z` (dimensionless,
    /// `D = diag K_uu`) of the particle block: the smallest of all (a floppy mode's when there
    /// is one) and the smallest above `floppy_tolerance` (the softest mode of the rigid part;
    /// its ratio to 1 is a condition estimate of the Jacobi-scaled `K_uu`).
    #[serde(default)]
    pub lowest_eigenvalues: LowestEigenvalues,
    /// Whether the geometric pre-stress term is included.
    pub geometric: bool,
    /// Cell area `det H`, length^2.
    pub area: f64,
}

impl Stiffness {
    /// The elastic strain increment `deps_E = S dsigma`, tensor components (11, 22, 12),
    /// compression positive, for a stress increment in force/length.
    pub fn elastic_strain(&self, dsigma: [f64; 3]) -> [f64; 3] {
        mat3_vec(&self.s, dsigma)
    }

    /// All particles of all floppy modes (snapshot indices, sorted, unique).
    pub fn floppy_particles(&self) -> Vec<u32> {
        let mut v: Vec<u32> = self
            .floppy_modes
            .iter()
            .flat_map(|m| m.particles.iter().copied())
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    }
}

/// `m v` for a 3x3 matrix.
pub fn mat3_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// The result of the recursive rattler removal.
#[derive(Debug, Clone, PartialEq)]
pub struct Rattlers {
    /// Rattlers, snapshot indices, sorted.
    pub rattlers: Vec<u32>,
    /// `active[p]`: whether particle p is a non-rattler.
    pub active: Vec<bool>,
    /// Indices of the force-carrying contacts between non-rattlers, increasing.
    pub active_contacts: Vec<usize>,
}

/// Removes rattlers recursively: disks with fewer than `min_contacts` force-carrying contacts
/// (`normal_force > 0`; a contact with its own image counts twice), whose removal removes their
/// contacts. The result (the complement of the `min_contacts`-core) does not depend on the
/// order of removal. Assumes a validated snapshot (indices in range).
pub fn find_rattlers(net: &NetworkSnapshot, min_contacts: usize) -> Rattlers {
    let n = net.particles.len();
    let mut adj: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut count = vec![0usize; n];
    for (k, c) in net.contacts.iter().enumerate() {
        if c.normal_force > 0.0 {
            let (i, j) = (c.i as usize, c.j as usize);
            adj[i].push(k);
            adj[j].push(k);
            count[i] += 1;
            count[j] += 1;
        }
    }
    let mut active = vec![true; n];
    let mut alive = vec![false; net.contacts.len()];
    for (k, c) in net.contacts.iter().enumerate() {
        alive[k] = c.normal_force > 0.0;
    }
    let mut stack: Vec<usize> = (0..n).rev().filter(|&p| count[p] < min_contacts).collect();
    while let Some(p) = stack.pop() {
        if !active[p] {
            continue;
        }
        active[p] = false;
        for &k in &adj[p] {
            if !alive[k] {
                continue;
            }
            alive[k] = false;
            let c = &net.contacts[k];
            for q in [c.i as usize, c.j as usize] {
                count[q] -= 1;
                if active[q] && q != p && count[q] < min_contacts {
                    stack.push(q);
                }
            }
        }
    }
    Rattlers {
        rattlers: (0..n).filter(|&p| !active[p]).map(|p| p as u32).collect(),
        active,
        active_contacts: (0..net.contacts.len()).filter(|&k| alive[k]).collect(),
    }
}

/// The assembled quadratic form `W = 1/2 x^T K x`, `x = (particle DOFs, e11, e22, e12)`.
#[derive(Debug, Clone)]
pub struct Assembly {
    /// Number of particle DOFs (3 per non-rattler minus the 2 fixed ones).
    pub n: usize,
    /// Upper-triangle triplets `(row, col, value)` of `K_uu` (row <= col), duplicates to be
    /// summed, force/length per length (per radian for rotations).
    pub kuu_upper: Vec<(usize, usize, f64)>,
    /// `K_ue`, one row `[e11, e22, e12]` per particle DOF.
    pub kue: Vec<[f64; 3]>,
    /// `K_ee`, the Hessian with respect to `(e11, e22, e12)`.
    pub kee: [[f64; 3]; 3],
    /// Per particle: its DOF indices `[u_x, u_y, theta]` (`None` if fixed or a rattler).
    pub particle_dofs: Vec<[Option<usize>; 3]>,
    /// The rattler analysis.
    pub rattlers: Rattlers,
    /// The particle whose displacement is fixed.
    pub fixed_particle: u32,
    /// Whether the geometric term is included.
    pub geometric: bool,
}

/// A contact's gradient: coefficients of `dU.n` (or `dU.t`) on up to 6 particle DOFs and
/// on `(e11, e22, e12)`.
struct Gradient {
    dofs: [(Option<usize>, f64); 6],
    strain: [f64; 3],
}

impl Assembly {
    /// Builds the matrix of a validated snapshot. Errors if no non-rattler remains.
    pub fn new(net: &NetworkSnapshot, opts: &StiffnessOptions) -> Result<Self, AnalysisError> {
        let rattlers = find_rattlers(net, opts.min_contacts);
        let Some(fixed) = rattlers.active.iter().position(|&a| a) else {
            return Err(AnalysisError::NoNetwork {
                particles: net.particles.len(),
                contacts: net.contacts.iter().filter(|c| c.normal_force > 0.0).count(),
                min_contacts: opts.min_contacts,
            });
        };
        let mut particle_dofs = vec![[None; 3]; net.particles.len()];
        let mut n = 0usize;
        for (p, dofs) in particle_dofs.iter_mut().enumerate() {
            if !rattlers.active[p] {
                continue;
            }
            for (k, d) in dofs.iter_mut().enumerate() {
                if p == fixed && k < 2 {
                    continue;
                }
                *d = Some(n);
                n += 1;
            }
        }
        let mut a = Assembly {
            n,
            kuu_upper: Vec::with_capacity(rattlers.active_contacts.len() * 63),
            kue: vec![[0.0; 3]; n],
            kee: [[0.0; 3]; 3],
            particle_dofs,
            rattlers,
            fixed_particle: fixed as u32,
            geometric: opts.geometric,
        };
        let contacts = a.rattlers.active_contacts.clone();
        for k in contacts {
            let c = &net.contacts[k];
            let (i, j) = (c.i as usize, c.j as usize);
            let [lx, ly] = c.branch;
            let len = lx.hypot(ly);
            let (nx, ny) = (lx / len, ly / len);
            let (tx, ty) = (-ny, nx);
            let (ri, rj) = (net.particles[i].radius, net.particles[j].radius);
            let di = a.particle_dofs[i];
            let dj = a.particle_dofs[j];
            let normal = Gradient {
                dofs: [
                    (di[0], -nx),
                    (di[1], -ny),
                    (dj[0], nx),
                    (dj[1], ny),
                    (None, 0.0),
                    (None, 0.0),
                ],
                strain: [-len * nx * nx, -len * ny * ny, -len * 2.0 * nx * ny],
            };
            let tangent_strain = [-len * tx * nx, -len * ty * ny, -len * (tx * ny + ty * nx)];
            let tangential = Gradient {
                dofs: [
                    (di[0], -tx),
                    (di[1], -ty),
                    (dj[0], tx),
                    (dj[1], ty),
                    (di[2], -ri),
                    (dj[2], -rj),
                ],
                strain: tangent_strain,
            };
            a.add(&normal, net.kn);
            a.add(&tangential, net.kt);
            if opts.geometric {
                let centres = Gradient {
                    dofs: [
                        (di[0], -tx),
                        (di[1], -ty),
                        (dj[0], tx),
                        (dj[1], ty),
                        (None, 0.0),
                        (None, 0.0),
                    ],
                    strain: tangent_strain,
                };
                a.add(&centres, -c.normal_force / len);
            }
        }
        Ok(a)
    }

    /// Adds `k g g^T`.
    fn add(&mut self, g: &Gradient, k: f64) {
        for &(da, va) in &g.dofs {
            let Some(ra) = da else { continue };
            for &(db, vb) in &g.dofs {
                let Some(rb) = db else { continue };
                if ra <= rb {
                    self.kuu_upper.push((ra, rb, k * va * vb));
                }
            }
            for (e, &ve) in g.strain.iter().enumerate() {
                self.kue[ra][e] += k * va * ve;
            }
        }
        for (e, &ve) in g.strain.iter().enumerate() {
            for (f, &vf) in g.strain.iter().enumerate() {
                self.kee[e][f] += k * ve * vf;
            }
        }
    }

    /// The quadratic form `1/2 x^T K x` for particle DOFs `u` (length `n`) and strain
    /// `e = (e11, e22, e12)`: the elastic energy of the contacts per unit thickness.
    pub fn energy(&self, u: &[f64], e: [f64; 3]) -> f64 {
        let mut w = 0.0;
        for &(r, c, v) in &self.kuu_upper {
            let f = if r == c { 0.5 } else { 1.0 };
            w += f * v * u[r] * u[c];
        }
        for (r, row) in self.kue.iter().enumerate() {
            for f in 0..3 {
                w += u[r] * row[f] * e[f];
            }
        }
        for a in 0..3 {
            for b in 0..3 {
                w += 0.5 * e[a] * self.kee[a][b] * e[b];
            }
        }
        w
    }

    /// The diagonal of `K_uu`.
    fn diagonal(&self) -> Vec<f64> {
        let mut d = vec![0.0; self.n];
        for &(r, c, v) in &self.kuu_upper {
            if r == c {
                d[r] += v;
            }
        }
        d
    }

    /// Particle (snapshot index) and component (0, 1: displacement, 2: rotation) of each DOF.
    fn dof_owners(&self) -> Vec<(u32, usize)> {
        let mut owners = vec![(0u32, 0usize); self.n];
        for (p, dofs) in self.particle_dofs.iter().enumerate() {
            for (k, d) in dofs.iter().enumerate() {
                if let Some(d) = d {
                    owners[*d] = (p as u32, k);
                }
            }
        }
        owners
    }

    /// Turns the condensed Hessian `K*` into the result.
    fn finish(
        self,
        net: &NetworkSnapshot,
        kstar: [[f64; 3]; 3],
        floppy_modes: Vec<FloppyMode>,
        lowest_eigenvalues: LowestEigenvalues,
        opts: &StiffnessOptions,
    ) -> Result<Stiffness, AnalysisError> {
        if !floppy_modes.is_empty() && opts.floppy == FloppyPolicy::Error {
            let mut particles: Vec<u32> = floppy_modes
                .iter()
                .flat_map(|m| m.particles.iter().copied())
                .collect();
            particles.sort_unstable();
            particles.dedup();
            return Err(AnalysisError::FloppyModes {
                count: floppy_modes.len(),
                particles,
            });
        }
        let area = net.area();
        let mut form = [[0.0; 3]; 3];
        for a in 0..3 {
            for b in 0..3 {
                form[a][b] = 0.5 * (kstar[a][b] + kstar[b][a]) / area;
            }
        }
        let mut c = form;
        for v in c[2].iter_mut() {
            *v *= 0.5;
        }
        let eig = nalgebra::Matrix3::from_fn(|a, b| form[a][b]).symmetric_eigenvalues();
        let (min, max) = (eig.min(), eig.max());
        if !(min.is_finite() && max.is_finite()) || min <= 1e-12 * max.abs() || max <= 0.0 {
            return Err(AnalysisError::SingularStiffness {
                c,
                min_eigenvalue: min,
            });
        }
        let cm = nalgebra::Matrix3::from_fn(|a, b| c[a][b]);
        let Some(sm) = cm.try_inverse() else {
            return Err(AnalysisError::SingularStiffness {
                c,
                min_eigenvalue: min,
            });
        };
        let s = [
            [sm[(0, 0)], sm[(0, 1)], sm[(0, 2)]],
            [sm[(1, 0)], sm[(1, 1)], sm[(1, 2)]],
            [sm[(2, 0)], sm[(2, 1)], sm[(2, 2)]],
        ];
        Ok(Stiffness {
            c,
            s,
            energy_form: form,
            active_particles: self.rattlers.active.iter().filter(|&&a| a).count(),
            active_contacts: self.rattlers.active_contacts.len(),
            rattlers: self.rattlers.rattlers,
            fixed_particle: self.fixed_particle,
            dofs: self.n,
            floppy_modes,
            lowest_eigenvalues,
            geometric: self.geometric,
            area,
        })
    }

    /// A floppy mode from its D-normalised vector.
    fn describe_mode(
        &self,
        owners: &[(u32, usize)],
        d: &[f64],
        z: &[f64],
        eigenvalue: f64,
    ) -> FloppyMode {
        let mut share = vec![0.0; self.particle_dofs.len()];
        let mut total = 0.0;
        let mut rot = 0.0;
        for (k, &(p, comp)) in owners.iter().enumerate() {
            let w = d[k] * z[k] * z[k];
            share[p as usize] += w;
            total += w;
            if comp == 2 {
                rot += w;
            }
        }
        let max = share.iter().copied().fold(0.0, f64::max);
        FloppyMode {
            eigenvalue,
            particles: (0..share.len())
                .filter(|&p| share[p] > 1e-3 * max && share[p] > 0.0)
                .map(|p| p as u32)
                .collect(),
            rotational_fraction: if total > 0.0 { rot / total } else { 0.0 },
        }
    }
}

/// The condensed stiffness of a network, by a sparse Cholesky factorisation (faer) of the
/// particle block. Validates the snapshot first. See the module documentation for the
/// conventions, rattlers and floppy modes. Deterministic: bit-identical run to run.
pub fn stiffness(
    net: &NetworkSnapshot,
    opts: &StiffnessOptions,
) -> Result<Stiffness, AnalysisError> {
    net.validate()?;
    check_options(opts)?;
    let asm = Assembly::new(net, opts)?;
    if asm.n == 0 {
        let kee = asm.kee;
        return asm.finish(net, kee, Vec::new(), LowestEigenvalues::default(), opts);
    }
    let all_d = asm.diagonal();
    let all_owners = asm.dof_owners();
    let sys = Reduced::new(&asm, &all_d, &all_owners);
    let (n, d, owners) = (sys.n, &sys.d, &sys.owners);
    if let Some(k) = d.iter().position(|&v| v.is_nan() || v <= 0.0) {
        return Err(AnalysisError::Indefinite {
            detail: format!(
                "diagonal entry of particle {} component {} is {}",
                owners[k].0, owners[k].1, d[k]
            ),
        });
    }
    let mut floppy_modes = sys.free_modes();
    let mut lowest = LowestEigenvalues {
        smallest: (!sys.free.is_empty()).then_some(0.0),
        smallest_rigid: None,
    };
    if n == 0 {
        let kee = asm.kee;
        return asm.finish(net, kee, floppy_modes, lowest, opts);
    }
    let kuu = to_faer(n, &sys.kuu_upper, None)?;
    let m = to_faer(n, &sys.kuu_upper, Some((opts.regularisation, d)))?;
    let llt = m.sp_cholesky(Side::Upper).map_err(|e| match e {
        faer::sparse::linalg::LltError::Numeric(e) => AnalysisError::Indefinite {
            detail: format!("Cholesky of K_uu + delta D failed: {e:?}"),
        },
        other => AnalysisError::Factorisation(format!("{other:?}")),
    })?;
    let solve = |x: &mut Mat<f64>| llt.solve_in_place(x.as_mut());

    // Floppy modes: subspace inverse iteration for the smallest eigenpairs of K z = l D z.
    let mut block = n.min(8);
    let (zs, lambdas) = loop {
        let (zs, lambdas) = smallest_modes(&kuu, d, block, &solve);
        let floppy = lambdas
            .iter()
            .filter(|&&l| l < opts.floppy_tolerance)
            .count();
        if floppy < block || block == n {
            if lowest.smallest.is_none() {
                lowest.smallest = lambdas.first().copied();
            }
            lowest.smallest_rigid = lambdas.get(floppy).copied();
            let keep: Vec<usize> = (0..block)
                .filter(|&k| lambdas[k] < opts.floppy_tolerance)
                .collect();
            break (
                keep.iter().map(|&k| zs[k].clone()).collect::<Vec<_>>(),
                keep.iter().map(|&k| lambdas[k]).collect::<Vec<_>>(),
            );
        }
        if block >= 512 {
            return Err(AnalysisError::FloppyModes {
                count: floppy + sys.free.len(),
                particles: Vec::new(),
            });
        }
        block = (2 * block).min(n);
    };
    floppy_modes.extend(
        zs.iter()
            .zip(&lambdas)
            .map(|(z, &l)| asm.describe_mode(owners, d, z, l)),
    );

    // Solve K_uu X = K_ue in the complement of the floppy modes, with iterative refinement.
    let mut b = Mat::<f64>::zeros(n, 3);
    for r in 0..n {
        for e in 0..3 {
            b[(r, e)] = sys.kue[r][e];
        }
    }
    let mut x = b.clone();
    solve(&mut x);
    let bnorm = fro(b.as_ref()).max(f64::MIN_POSITIVE);
    let mut last = f64::INFINITY;
    for _ in 0..30 {
        project_out(&mut x, &zs, d);
        let kx = symv(&kuu, &x);
        let mut r = b.clone();
        for e in 0..3 {
            for i in 0..n {
                r[(i, e)] -= kx[(i, e)];
            }
        }
        let rn = fro(r.as_ref());
        if rn <= 1e-15 * bnorm || rn >= 0.5 * last {
            break;
        }
        last = rn;
        solve(&mut r);
        for e in 0..3 {
            for i in 0..n {
                x[(i, e)] += r[(i, e)];
            }
        }
    }
    project_out(&mut x, &zs, d);
    let mut kstar = asm.kee;
    for a in 0..3 {
        for bb in 0..3 {
            let mut s = 0.0;
            for i in 0..n {
                s += sys.kue[i][a] * x[(i, bb)];
            }
            kstar[a][bb] -= s;
        }
    }
    asm.finish(net, kstar, floppy_modes, lowest, opts)
}

/// The same condensation by a dense symmetric eigen-decomposition (nalgebra) of the
/// Jacobi-scaled particle block, using its pseudo-inverse: an independent check of
/// [`stiffness`] for small networks (O(n^3): a few hundred DOFs). Floppy modes are the
/// eigenvalues below the tolerance.
pub fn stiffness_dense(
    net: &NetworkSnapshot,
    opts: &StiffnessOptions,
) -> Result<Stiffness, AnalysisError> {
    net.validate()?;
    check_options(opts)?;
    let asm = Assembly::new(net, opts)?;
    let n = asm.n;
    let d = asm.diagonal();
    let owners = asm.dof_owners();
    // an unconstrained DOF (zero row) keeps a unit scale: its eigenvalue is then exactly 0
    let free = Reduced::new(&asm, &d, &owners).free;
    let d: Vec<f64> = (0..n)
        .map(|k| if free.contains(&owners[k]) { 1.0 } else { d[k] })
        .collect();
    if let Some(k) = d.iter().position(|&v| v.is_nan() || v <= 0.0) {
        return Err(AnalysisError::Indefinite {
            detail: format!("diagonal entry {k} is {}", d[k]),
        });
    }
    let mut k = nalgebra::DMatrix::<f64>::zeros(n, n);
    for &(r, c, v) in &asm.kuu_upper {
        k[(r, c)] += v;
        if r != c {
            k[(c, r)] += v;
        }
    }
    let sq: Vec<f64> = d.iter().map(|v| v.sqrt()).collect();
    let ks = nalgebra::DMatrix::from_fn(n, n, |r, c| k[(r, c)] / (sq[r] * sq[c]));
    let eig = ks.symmetric_eigen();
    let mut modes = Vec::new();
    let mut kstar = asm.kee;
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let lowest = LowestEigenvalues {
        smallest: order.first().map(|&m| eig.eigenvalues[m]),
        smallest_rigid: order
            .iter()
            .map(|&m| eig.eigenvalues[m])
            .find(|&l| l >= opts.floppy_tolerance),
    };
    for &m in &order {
        let l = eig.eigenvalues[m];
        if l < -opts.floppy_tolerance {
            return Err(AnalysisError::Indefinite {
                detail: format!("generalised eigenvalue {l:e}"),
            });
        }
        let v = eig.eigenvectors.column(m);
        if l < opts.floppy_tolerance {
            let z: Vec<f64> = (0..n).map(|r| v[r] / sq[r]).collect();
            modes.push(asm.describe_mode(&owners, &d, &z, l));
            continue;
        }
        // b^T D^-1/2 v v^T D^-1/2 b / l
        let mut proj = [0.0; 3];
        for (e, p) in proj.iter_mut().enumerate() {
            *p = (0..n).map(|r| asm.kue[r][e] * v[r] / sq[r]).sum::<f64>();
        }
        for a in 0..3 {
            for b in 0..3 {
                kstar[a][b] -= proj[a] * proj[b] / l;
            }
        }
    }
    asm.finish(net, kstar, modes, lowest, opts)
}

/// The effect of the geometric (pre-stress) term on C.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeometricEffect {
    /// Without the geometric term.
    pub without: Stiffness,
    /// With the geometric term.
    pub with: Stiffness,
    /// `|C_with - C_without|_F / |C_without|_F`, dimensionless (order 1/kappa).
    pub relative_change: f64,
}

/// Computes C with and without the geometric term (other options as given).
pub fn geometric_effect(
    net: &NetworkSnapshot,
    opts: &StiffnessOptions,
) -> Result<GeometricEffect, AnalysisError> {
    let without = stiffness(
        net,
        &StiffnessOptions {
            geometric: false,
            ..*opts
        },
    )?;
    let with = stiffness(
        net,
        &StiffnessOptions {
            geometric: true,
            ..*opts
        },
    )?;
    let mut num = 0.0;
    let mut den = 0.0;
    for a in 0..3 {
        for b in 0..3 {
            num += (with.c[a][b] - without.c[a][b]).powi(2);
            den += without.c[a][b].powi(2);
        }
    }
    Ok(GeometricEffect {
        relative_change: (num / den).sqrt(),
        without,
        with,
    })
}

fn check_options(opts: &StiffnessOptions) -> Result<(), AnalysisError> {
    if !(opts.floppy_tolerance.is_finite()
        && opts.floppy_tolerance > 0.0
        && opts.floppy_tolerance < 1.0)
    {
        return Err(AnalysisError::invalid(
            "options.floppy_tolerance",
            opts.floppy_tolerance,
            "must be in (0, 1)",
        ));
    }
    if !(opts.regularisation.is_finite()
        && opts.regularisation > 0.0
        && opts.regularisation < opts.floppy_tolerance)
    {
        return Err(AnalysisError::invalid(
            "options.regularisation",
            opts.regularisation,
            "must be in (0, floppy_tolerance)",
        ));
    }
    Ok(())
}

/// A faer upper-triangular CSC matrix, optionally with `delta * d` added on the diagonal.
fn to_faer(
    n: usize,
    upper: &[(usize, usize, f64)],
    shift: Option<(f64, &[f64])>,
) -> Result<SparseColMat<usize, f64>, AnalysisError> {
    let mut t: Vec<Triplet<usize, usize, f64>> = upper
        .iter()
        .map(|&(r, c, v)| Triplet::new(r, c, v))
        .collect();
    if let Some((delta, d)) = shift {
        t.extend(
            d.iter()
                .enumerate()
                .map(|(i, &v)| Triplet::new(i, i, delta * v)),
        );
    } else {
        // every diagonal entry present, so both matrices share one pattern
        t.extend((0..n).map(|i| Triplet::new(i, i, 0.0)));
    }
    SparseColMat::try_new_from_triplets(n, n, &t)
        .map_err(|e| AnalysisError::Factorisation(format!("assembly: {e:?}")))
}

/// `y = K x` for a symmetric K stored as its upper triangle.
fn symv(k: &SparseColMat<usize, f64>, x: &Mat<f64>) -> Mat<f64> {
    let kr = k.as_ref();
    let sym = kr.symbolic();
    let (cp, ri, val) = (sym.col_ptr(), sym.row_idx(), kr.val());
    let n = x.nrows();
    let mut y = Mat::<f64>::zeros(n, x.ncols());
    for e in 0..x.ncols() {
        for j in 0..n {
            let xj = x[(j, e)];
            let mut acc = 0.0;
            for p in cp[j]..cp[j + 1] {
                let i = ri[p];
                let v = val[p];
                if i == j {
                    acc += v * xj;
                } else {
                    y[(i, e)] += v * xj;
                    acc += v * x[(i, e)];
                }
            }
            y[(j, e)] += acc;
        }
    }
    y
}

fn fro(m: MatRef<'_, f64>) -> f64 {
    let mut s = 0.0;
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            s += m[(i, j)] * m[(i, j)];
        }
    }
    s.sqrt()
}

/// `x -= Z Z^T D x` for D-orthonormal columns Z.
fn project_out(x: &mut Mat<f64>, zs: &[Vec<f64>], d: &[f64]) {
    for z in zs {
        for e in 0..x.ncols() {
            let mut dot = 0.0;
            for i in 0..z.len() {
                dot += z[i] * d[i] * x[(i, e)];
            }
            for i in 0..z.len() {
                x[(i, e)] -= dot * z[i];
            }
        }
    }
}

/// D-orthonormalises the columns of `v` (modified Gram-Schmidt, twice). A column that
/// collapses is replaced by a fresh pseudo-random vector.
fn d_orthonormalise(v: &mut Mat<f64>, d: &[f64], seed: &mut u64) {
    let n = v.nrows();
    for k in 0..v.ncols() {
        for _attempt in 0..3 {
            let before = dnorm(v, k, d);
            for _pass in 0..2 {
                for j in 0..k {
                    let mut dot = 0.0;
                    for i in 0..n {
                        dot += v[(i, j)] * d[i] * v[(i, k)];
                    }
                    for i in 0..n {
                        let vij = v[(i, j)];
                        v[(i, k)] -= dot * vij;
                    }
                }
            }
            let after = dnorm(v, k, d);
            if after > 1e-10 * before && after > 0.0 {
                for i in 0..n {
                    v[(i, k)] /= after;
                }
                break;
            }
            for i in 0..n {
                v[(i, k)] = random_unit(seed);
            }
        }
    }
}

fn dnorm(v: &Mat<f64>, k: usize, d: &[f64]) -> f64 {
    let mut s = 0.0;
    for (i, di) in d.iter().enumerate() {
        s += v[(i, k)] * di * v[(i, k)];
    }
    s.sqrt()
}

/// SplitMix64, mapped to (-1, 1): a deterministic start for the subspace iteration.
fn random_unit(state: &mut u64) -> f64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

/// The `block` smallest generalised eigenpairs of `K z = lambda D z` (Ritz approximations
/// after subspace inverse iteration with the factor of `K + delta D`), D-normalised,
/// in increasing order of lambda.
fn smallest_modes(
    kuu: &SparseColMat<usize, f64>,
    d: &[f64],
    block: usize,
    solve: &dyn Fn(&mut Mat<f64>),
) -> (Vec<Vec<f64>>, Vec<f64>) {
    let n = d.len();
    let mut seed = 0x5EED_0000_0000_0001u64;
    let mut v = Mat::<f64>::zeros(n, block);
    for k in 0..block {
        for i in 0..n {
            v[(i, k)] = random_unit(&mut seed);
        }
    }
    d_orthonormalise(&mut v, d, &mut seed);
    for _ in 0..5 {
        for k in 0..block {
            for i in 0..n {
                v[(i, k)] *= d[i];
            }
        }
        solve(&mut v);
        d_orthonormalise(&mut v, d, &mut seed);
    }
    let kv = symv(kuu, &v);
    let t = nalgebra::DMatrix::<f64>::from_fn(block, block, |a, b| {
        let mut s = 0.0;
        for i in 0..n {
            s += v[(i, a)] * kv[(i, b)];
        }
        s
    });
    let t = (&t + t.transpose()) * 0.5;
    let eig = t.symmetric_eigen();
    let mut order: Vec<usize> = (0..block).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let mut zs = Vec::with_capacity(block);
    let mut ls = Vec::with_capacity(block);
    for &m in &order {
        let y = eig.eigenvectors.column(m);
        let mut z = vec![0.0; n];
        for (i, zi) in z.iter_mut().enumerate() {
            for a in 0..block {
                *zi += v[(i, a)] * y[a];
            }
        }
        zs.push(z);
        ls.push(eig.eigenvalues[m]);
    }
    (zs, ls)
}
