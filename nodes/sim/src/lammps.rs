//! Import of LAMMPS `write_data` files (atom_style sphere, 2D) as an initial packing.
//!
//! Read: the `atoms` count, the `xlo xhi` / `ylo yhi` box (and `xy xz yz` tilt, giving a
//! sheared cell `H = [[lx, xy], [0, ly]]`), the `Atoms # sphere` section
//! (`id type diameter density x y z [ix iy iz]`) and the optional `Velocities` section
//! (`id vx vy vz wx wy wz`). LAMMPS' sphere masses are `density * 4/3 pi r^3` whatever the
//! dimension, so that is how masses are taken by default ([`MassConvention::LammpsFile`]);
//! [`MassConvention::Areal`] sets `m = rho pi r^2` instead. Image flags are ignored (positions
//! are wrapped into the cell). Atoms are ordered by id.

use std::path::Path;

use crate::cell::{Cell, Mat2, Vec2};
use crate::error::{SimError, SimResult};
use crate::particles::Particles;

/// How masses are computed from the file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MassConvention {
    /// `m = density * 4/3 pi r^3` with the file's density column (LAMMPS' own convention).
    LammpsFile,
    /// `m = rho * pi r^2` with the given areal density, ignoring the density column.
    Areal(f64),
}

/// A packing read from a LAMMPS data file.
#[derive(Debug, Clone)]
pub struct LammpsPacking {
    /// The disks, in id order; velocities are those of the file (taken as fluctuating: the
    /// cell is at rest at import).
    pub particles: Particles,
    /// The periodic cell.
    pub cell: Cell,
    /// Atom ids in particle order.
    pub ids: Vec<u64>,
    /// Lower corner of the box (physical positions are `lo + H s`).
    pub origin: Vec2,
}

struct Parser<'a> {
    path: &'a Path,
}

impl Parser<'_> {
    fn err(&self, line: usize, message: impl Into<String>) -> SimError {
        SimError::Lammps {
            path: self.path.to_path_buf(),
            line,
            message: message.into(),
        }
    }

    fn num<T: std::str::FromStr>(&self, line: usize, field: &str, what: &str) -> SimResult<T> {
        field
            .parse()
            .map_err(|_| self.err(line, format!("{what}: `{field}` is not a number")))
    }
}

/// Reads a LAMMPS data file.
pub fn read(path: &Path, masses: MassConvention) -> SimResult<LammpsPacking> {
    let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
        context: format!("reading LAMMPS data file {}", path.display()),
        source,
    })?;
    parse(&text, path, masses)
}

/// Parses the text of a LAMMPS data file (`path` is only used in error messages).
pub fn parse(text: &str, path: &Path, masses: MassConvention) -> SimResult<LammpsPacking> {
    let ps = Parser { path };
    let lines: Vec<&str> = text.lines().collect();
    let mut n_atoms: Option<usize> = None;
    let (mut x, mut y) = (None, None);
    let mut tilt = 0.0;
    let mut k = 1; // first line is a comment
    // header: up to the first section keyword
    while k < lines.len() {
        let line = lines[k].split('#').next().unwrap_or("").trim();
        let lineno = k + 1;
        if line.is_empty() {
            k += 1;
            continue;
        }
        let words: Vec<&str> = line.split_whitespace().collect();
        if words[0]
            .chars()
            .next()
            .is_some_and(|c| c.is_ascii_alphabetic())
        {
            break; // a section
        }
        match words.as_slice() {
            [n, "atoms"] => n_atoms = Some(ps.num(lineno, n, "atom count")?),
            [lo, hi, "xlo", "xhi"] => {
                x = Some((
                    ps.num::<f64>(lineno, lo, "xlo")?,
                    ps.num::<f64>(lineno, hi, "xhi")?,
                ))
            }
            [lo, hi, "ylo", "yhi"] => {
                y = Some((
                    ps.num::<f64>(lineno, lo, "ylo")?,
                    ps.num::<f64>(lineno, hi, "yhi")?,
                ))
            }
            [xy, xz, yz, "xy", "xz", "yz"] => {
                tilt = ps.num(lineno, xy, "xy")?;
                let xz: f64 = ps.num(lineno, xz, "xz")?;
                let yz: f64 = ps.num(lineno, yz, "yz")?;
                if xz != 0.0 || yz != 0.0 {
                    return Err(ps.err(lineno, "xz and yz tilts must be 0 in a 2D packing"));
                }
            }
            _ => {} // other header lines (atom types, zlo zhi, ...) carry nothing we use
        }
        k += 1;
    }
    let n = n_atoms.ok_or_else(|| ps.err(k, "header has no `N atoms` line"))?;
    let (xlo, xhi) = x.ok_or_else(|| ps.err(k, "header has no `xlo xhi` line"))?;
    let (ylo, yhi) = y.ok_or_else(|| ps.err(k, "header has no `ylo yhi` line"))?;
    if !(xhi > xlo && yhi > ylo) {
        return Err(ps.err(k, format!("empty box: x [{xlo}, {xhi}], y [{ylo}, {yhi}]")));
    }
    let h = Mat2::new(xhi - xlo, tilt, 0.0, yhi - ylo);
    let h_inv = h.try_inverse().ok_or_else(|| ps.err(k, "singular box"))?;
    let origin = Vec2::new(xlo, ylo);

    struct Atom {
        id: u64,
        radius: f64,
        mass: f64,
        s: Vec2,
        v: Vec2,
        omega: f64,
    }
    let mut atoms: Vec<Atom> = Vec::with_capacity(n);
    let mut velocities: Vec<(u64, Vec2, f64, usize)> = Vec::new();
    let mut seen_atoms = false;
    while k < lines.len() {
        let line = lines[k].trim();
        let section = line.split('#').next().unwrap_or("").trim();
        let style = line.split('#').nth(1).map(str::trim);
        k += 1;
        if section.is_empty() {
            continue;
        }
        let body_start = k;
        // the section body: from the next non-blank line up to the next blank line after it
        let mut end = k;
        while end < lines.len() && lines[end].trim().is_empty() {
            end += 1;
        }
        let first = end;
        while end < lines.len() && !lines[end].trim().is_empty() {
            end += 1;
        }
        match section {
            "Atoms" => {
                if let Some(style) = style.filter(|s| *s != "sphere") {
                    return Err(ps.err(
                        body_start - 1,
                        format!("atom style `{style}`: only `sphere` is supported"),
                    ));
                }
                seen_atoms = true;
                for (off, raw) in lines[first..end].iter().enumerate() {
                    let lineno = first + off + 1;
                    let w: Vec<&str> = raw.split_whitespace().collect();
                    if w.len() != 7 && w.len() != 10 {
                        return Err(ps.err(lineno, format!(
                            "sphere atom line needs 7 or 10 fields (id type diameter density x y z [ix iy iz]), found {}",
                            w.len()
                        )));
                    }
                    let id: u64 = ps.num(lineno, w[0], "atom id")?;
                    let diameter: f64 = ps.num(lineno, w[2], "diameter")?;
                    let density: f64 = ps.num(lineno, w[3], "density")?;
                    let px: f64 = ps.num(lineno, w[4], "x")?;
                    let py: f64 = ps.num(lineno, w[5], "y")?;
                    if !(diameter.is_finite() && diameter > 0.0) {
                        return Err(ps.err(
                            lineno,
                            format!("diameter {diameter}: allowed finite and > 0"),
                        ));
                    }
                    if !(density.is_finite() && density > 0.0) {
                        return Err(
                            ps.err(lineno, format!("density {density}: allowed finite and > 0"))
                        );
                    }
                    if !(px.is_finite() && py.is_finite()) {
                        return Err(ps.err(lineno, format!("position ({px}, {py}) is not finite")));
                    }
                    let r = 0.5 * diameter;
                    let mass = match masses {
                        MassConvention::LammpsFile => {
                            density * 4.0 / 3.0 * std::f64::consts::PI * r * r * r
                        }
                        MassConvention::Areal(rho) => rho * std::f64::consts::PI * r * r,
                    };
                    let mut s = h_inv * (Vec2::new(px, py) - origin);
                    s.x -= s.x.floor();
                    s.y -= s.y.floor();
                    atoms.push(Atom {
                        id,
                        radius: r,
                        mass,
                        s,
                        v: Vec2::zeros(),
                        omega: 0.0,
                    });
                }
            }
            "Velocities" => {
                for (off, raw) in lines[first..end].iter().enumerate() {
                    let lineno = first + off + 1;
                    let w: Vec<&str> = raw.split_whitespace().collect();
                    if w.len() != 7 {
                        return Err(ps.err(lineno, format!(
                            "sphere velocity line needs 7 fields (id vx vy vz wx wy wz), found {}",
                            w.len()
                        )));
                    }
                    let id: u64 = ps.num(lineno, w[0], "atom id")?;
                    let vx: f64 = ps.num(lineno, w[1], "vx")?;
                    let vy: f64 = ps.num(lineno, w[2], "vy")?;
                    let wz: f64 = ps.num(lineno, w[6], "wz")?;
                    velocities.push((id, Vec2::new(vx, vy), wz, lineno));
                }
            }
            _ => {} // Masses, Pair Coeffs, Bonds...: nothing for a sphere packing
        }
        k = end;
    }
    if !seen_atoms {
        return Err(ps.err(lines.len(), "no `Atoms` section"));
    }
    if atoms.len() != n {
        return Err(ps.err(
            lines.len(),
            format!(
                "header declares {n} atoms, the Atoms section has {}",
                atoms.len()
            ),
        ));
    }
    atoms.sort_by_key(|a| a.id);
    if let Some(w) = atoms.windows(2).find(|w| w[0].id == w[1].id) {
        return Err(ps.err(lines.len(), format!("atom id {} appears twice", w[0].id)));
    }
    for (id, v, w, lineno) in velocities {
        let idx = atoms
            .binary_search_by_key(&id, |a| a.id)
            .map_err(|_| ps.err(lineno, format!("velocity for unknown atom id {id}")))?;
        if !(v.x.is_finite() && v.y.is_finite() && w.is_finite()) {
            return Err(ps.err(lineno, "velocity is not finite"));
        }
        atoms[idx].v = v;
        atoms[idx].omega = w;
    }
    let ids = atoms.iter().map(|a| a.id).collect();
    let mut particles = Particles::with_masses(
        atoms.iter().map(|a| a.s).collect(),
        atoms.iter().map(|a| a.radius).collect(),
        atoms.iter().map(|a| a.mass).collect(),
    )?;
    particles.v = atoms.iter().map(|a| a.v).collect();
    particles.omega = atoms.iter().map(|a| a.omega).collect();
    Ok(LammpsPacking {
        particles,
        cell: Cell::from_matrix(h),
        ids,
        origin,
    })
}

impl LammpsPacking {
    /// The packing with its disks numbered in space order
    /// ([`crate::space_order::default_strip_order`]); `ids` follow the disks, so that every
    /// disk keeps its LAMMPS atom id.
    pub fn in_space_order(self) -> SimResult<Self> {
        let order = crate::space_order::default_strip_order(&self.particles, &self.cell)?;
        Ok(LammpsPacking {
            particles: self.particles.renumbered(&order)?,
            ids: order.iter().map(|&k| self.ids[k]).collect(),
            ..self
        })
    }

    /// The state the speed benchmarks run on this packing: the contact law of the shared
    /// LAMMPS reference runs (`K_N = K_T = 1e4`, `mu = 0.3`, `zeta = 0.9` with the global
    /// dashpot of a disk of the mean diameter at areal density 1), time step `dt`, skin 0.1.
    pub fn benchmark_state(self, dt: f64) -> SimResult<crate::engine::SimState> {
        let d = self.particles.mean_diameter();
        let law = crate::params::ContactLaw {
            kn: 1e4,
            kt: 1e4,
            mu: 0.3,
            zeta: 0.9,
            typical_mass: std::f64::consts::PI * d * d / 4.0,
            damping: crate::params::DampingModel::Global,
        };
        crate::engine::SimState::new(self.particles, self.cell, law, dt, 0.1)
    }
}
