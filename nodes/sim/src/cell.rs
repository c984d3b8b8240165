//! The bi-periodic deformable cell: cell matrix `H` (columns = cell vectors), reduced
//! coordinates `s` with `r = H s`, velocity gradient `L = dH/dt H^-1`, strain.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

/// 2-vector, length units unless stated.
pub type Vec2 = Vector2<f64>;
/// 2x2 matrix.
pub type Mat2 = Matrix2<f64>;

/// The periodic cell and its deformation history for the current loading stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Cell matrix: columns are the cell vectors `a1`, `a2` (length).
    pub h: Mat2,
    /// Cell matrix at the start of the current loading stage (strain reference).
    pub h_ref: Mat2,
    /// Velocity gradient applied during the last step, 1/time (`L = dH/dt H^-1`).
    pub l: Mat2,
    /// Accumulated logarithmic (true) strain `[e11, e22, e12]` since the stage reference,
    /// the time integral of `-sym(L)`, compression positive.
    pub log_strain: [f64; 3],
}

impl Cell {
    /// An axis-aligned rectangular cell of sides `lx`, `ly`.
    pub fn rectangle(lx: f64, ly: f64) -> Self {
        Self::from_matrix(Mat2::new(lx, 0.0, 0.0, ly))
    }

    /// A cell with the given matrix, which also becomes the strain reference.
    pub fn from_matrix(h: Mat2) -> Self {
        Cell {
            h,
            h_ref: h,
            l: Mat2::zeros(),
            log_strain: [0.0; 3],
        }
    }

    /// Cell area (length^2).
    pub fn area(&self) -> f64 {
        self.h.determinant().abs()
    }

    /// Distances between opposite faces `(h1, h2)`: `h1` across the lines `s1 = const`, `h2`
    /// across `s2 = const` (length). Pairs closer than a height can be binned in reduced space.
    pub fn heights(&self) -> (f64, f64) {
        let a = self.area();
        let a1 = self.h.column(0).norm();
        let a2 = self.h.column(1).norm();
        (a / a2, a / a1)
    }

    /// Physical position of the reduced point `s`.
    #[inline]
    pub fn to_physical(&self, s: &Vec2) -> Vec2 {
        self.h * s
    }

    /// Small strain of the stage, `eps = -sym(F - I)` with `F = H H_ref^-1`, as
    /// `[e11, e22, e12]` (tensor shear component), compression positive.
    pub fn strain(&self) -> [f64; 3] {
        let f = self.h * self.h_ref.try_inverse().unwrap_or_else(Mat2::identity);
        [
            -(f[(0, 0)] - 1.0),
            -(f[(1, 1)] - 1.0),
            -0.5 * (f[(0, 1)] + f[(1, 0)]),
        ]
    }

    /// Starts a new loading stage: the current cell becomes the strain reference.
    pub fn reset_reference(&mut self) {
        self.h_ref = self.h;
        self.log_strain = [0.0; 3];
    }

    /// Advances the cell by `dt` under velocity gradient `l`: `H <- exp(L dt) H` (third-order
    /// series, exact to round-off for the small `L dt` of quasi-static runs).
    pub fn advance(&mut self, l: &Mat2, dt: f64) {
        let a = l * dt;
        let a2 = a * a;
        let step = Mat2::identity() + a + a2 * 0.5 + a2 * a * (1.0 / 6.0);
        self.h = step * self.h;
        self.l = *l;
        self.log_strain[0] -= l[(0, 0)] * dt;
        self.log_strain[1] -= l[(1, 1)] * dt;
        self.log_strain[2] -= 0.5 * (l[(0, 1)] + l[(1, 0)]) * dt;
    }
}

/// Largest singular value of a 2x2 matrix (its spectral norm), closed form.
pub fn spectral_norm(m: &Mat2) -> f64 {
    let (a, b, c, d) = (m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]);
    let s1 = a * a + b * b + c * c + d * d;
    let det = a * d - b * c;
    let disc = (s1 * s1 - 4.0 * det * det).max(0.0).sqrt();
    (0.5 * (s1 + disc)).sqrt()
}

/// Symmetric tensor components `[t11, t22, t12]` of a 2x2 matrix (`t12` = mean of the two
/// off-diagonal entries).
pub fn sym_components(m: &Mat2) -> [f64; 3] {
    [m[(0, 0)], m[(1, 1)], 0.5 * (m[(0, 1)] + m[(1, 0)])]
}

/// The velocity gradient of a servo command `[[L11, L12], [L21, L22]]`.
pub fn mat_from_rows(rows: [[f64; 2]; 2]) -> Mat2 {
    Mat2::new(rows[0][0], rows[0][1], rows[1][0], rows[1][1])
}
