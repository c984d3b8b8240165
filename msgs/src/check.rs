//! Range checks shared by the `validate()` methods. Field paths are formatted only on error.

use crate::error::{MsgError, Problem};

/// The checks of one message type.
#[derive(Clone, Copy)]
pub(crate) struct Check {
    pub ty: &'static str,
}

fn indexed(field: &str, index: Option<usize>) -> String {
    match index {
        Some(i) => format!("{field}[{i}]"),
        None => field.to_string(),
    }
}

impl Check {
    pub fn err(&self, field: impl Into<String>, problem: Problem) -> MsgError {
        MsgError::field(self.ty, field, problem)
    }

    fn finite_at(
        &self,
        field: &str,
        index: Option<usize>,
        v: f64,
        allowed: &str,
    ) -> Result<(), MsgError> {
        if v.is_finite() {
            Ok(())
        } else {
            Err(self.err(
                indexed(field, index),
                Problem::NotFinite {
                    value: v.to_string(),
                    allowed: allowed.to_string(),
                },
            ))
        }
    }

    /// `v` is finite.
    pub fn finite(&self, field: &str, v: f64) -> Result<(), MsgError> {
        self.finite_at(field, None, v, "any finite number")
    }

    /// Every element of `v` is finite.
    pub fn finite_all(&self, field: &str, v: &[f64]) -> Result<(), MsgError> {
        for (i, &x) in v.iter().enumerate() {
            self.finite_at(field, Some(i), x, "any finite number")?;
        }
        Ok(())
    }

    /// `lo <= v <= hi` (either bound may be infinite), described as `allowed`.
    pub fn within(
        &self,
        field: &str,
        v: f64,
        lo: f64,
        hi: f64,
        allowed: &str,
    ) -> Result<(), MsgError> {
        self.finite_at(field, None, v, allowed)?;
        if v >= lo && v <= hi {
            Ok(())
        } else {
            Err(self.err(
                field,
                Problem::OutOfRange {
                    value: v.to_string(),
                    allowed: allowed.to_string(),
                },
            ))
        }
    }

    /// `v` is finite and `>= 0`.
    pub fn non_negative(&self, field: &str, v: f64) -> Result<(), MsgError> {
        self.within(field, v, 0.0, f64::INFINITY, "finite and >= 0")
    }

    /// `v` is finite and `> 0`.
    pub fn positive(&self, field: &str, v: f64) -> Result<(), MsgError> {
        self.finite_at(field, None, v, "finite and > 0")?;
        if v > 0.0 {
            Ok(())
        } else {
            Err(self.err(
                field,
                Problem::OutOfRange {
                    value: v.to_string(),
                    allowed: "finite and > 0".to_string(),
                },
            ))
        }
    }

    /// A cell matrix: finite, with a positive determinant (the cell vectors are right-handed
    /// and span a non-empty area).
    pub fn cell_matrix(&self, field: &str, h: &[f64; 4]) -> Result<(), MsgError> {
        self.finite_all(field, h)?;
        let det = h[0] * h[3] - h[1] * h[2];
        if det > 0.0 && det.is_finite() {
            Ok(())
        } else {
            Err(self.err(
                field,
                Problem::OutOfRange {
                    value: format!("{h:?} (determinant {det})"),
                    allowed: "a cell matrix with a finite determinant > 0".to_string(),
                },
            ))
        }
    }

    /// Reserved bytes are all zero.
    pub fn reserved(&self, field: &str, bytes: &[u8]) -> Result<(), MsgError> {
        if bytes.iter().all(|&b| b == 0) {
            Ok(())
        } else {
            Err(self.err(field, Problem::ReservedNotZero(bytes.to_vec())))
        }
    }

    /// `v` is 0 or 1.
    pub fn flag(&self, field: &str, v: u8) -> Result<(), MsgError> {
        if v <= 1 {
            Ok(())
        } else {
            Err(self.err(
                field,
                Problem::OutOfRange {
                    value: v.to_string(),
                    allowed: "0 or 1".to_string(),
                },
            ))
        }
    }

    /// A field problem of `field` with this type.
    pub fn wrap<T>(&self, field: &str, r: Result<T, Problem>) -> Result<T, MsgError> {
        r.map_err(|p| self.err(field, p))
    }

    /// An enum conversion error re-homed onto `field`.
    pub fn code<T>(&self, field: &str, r: Result<T, MsgError>) -> Result<T, MsgError> {
        r.map_err(|e| e.nested(self.ty, field))
    }
}
