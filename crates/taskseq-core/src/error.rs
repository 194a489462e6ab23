//! The one error type of taskseq-core.
//!
//! Every fallible function in the library returns [`Result`]. Each variant carries enough context
//! (which file, field, component or value) for a shell (CLI or Python) to print one clear line and
//! choose an exit code; nothing in the library panics on bad input.
//!
//! ```
//! use taskseq_core::math::gaussian::Gaussian;
//! use nalgebra::{DMatrix, DVector};
//!
//! // Bad input is an error value that names what is wrong, never a panic.
//! let e = Gaussian::new(DVector::from_vec(vec![0.0, 0.0]), DMatrix::from_element(2, 2, 1.0)).unwrap_err();
//! assert!(e.to_string().contains("not positive definite"));
//! ```

use std::path::PathBuf;

/// Errors raised by taskseq-core. New kinds may be added, so a `match` outside the crate needs a
/// wildcard arm.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A numeric argument is wrong: a shape mismatch, a non-finite value, an out-of-range setting.
    #[error("{what}: {message}")]
    InvalidInput {
        /// What was wrong (argument or field name, e.g. `X` or `optimizer.rollouts`).
        what: String,
        /// What is wrong with it and, where possible, how to fix it.
        message: String,
    },

    /// A covariance matrix that should be symmetric positive definite is not.
    #[error("{context}: covariance is not positive definite ({hint})")]
    NotPositiveDefinite {
        /// Where it happened (e.g. `GMM component 3 of 5`).
        context: String,
        /// What to try (e.g. raise reg_covar).
        hint: String,
        /// The mixture component whose covariance it is, where one applies.
        component: Option<usize>,
        /// The Cholesky pivot (0-based row) that came out <= 0 or not finite, where known.
        pivot: Option<usize>,
    },

    /// A numerical step failed at a known place: `kind` says which, `index` where (an EM
    /// iteration, a grid step, a factor's row).
    #[error("{message}")]
    Numerical {
        /// What failed.
        kind: NumericalKind,
        /// Where: the iteration, step or row [`NumericalKind`] names.
        index: usize,
        /// The whole message, `index` included.
        message: String,
    },

    /// The data do not support the requested model (e.g. fewer samples than components).
    #[error("{0}")]
    Data(String),

    /// A URDF could not be read or does not describe the requested chain.
    #[error("URDF{}: {message}", source_name.as_ref().map(|s| format!(" {s}")).unwrap_or_default())]
    Urdf {
        /// The file the URDF came from, when known.
        source_name: Option<String>,
        /// What is wrong (element, link or joint names included).
        message: String,
    },

    /// A file's content is malformed; position is 1-based where known.
    #[error("{}{}: {message}", path.display(), position.map(|(l, c)| format!(":{l}:{c}")).unwrap_or_default())]
    Parse {
        /// The offending file.
        path: PathBuf,
        /// Line and column (1-based) where known.
        position: Option<(usize, usize)>,
        /// What is wrong, naming the field or column.
        message: String,
    },

    /// A schedule (plan configuration) is invalid: `field` is the dotted path of the offending field.
    #[error("{}{field}: {message}", path.as_ref().map(|p| format!("{}: ", p.display())).unwrap_or_default())]
    Config {
        /// The schedule file, when the schedule came from one.
        path: Option<PathBuf>,
        /// Dotted path of the offending field, e.g. `optimizer.rollouts`.
        field: String,
        /// What is wrong and what is expected.
        message: String,
    },

    /// An input file does not exist or cannot be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },

    /// The computation failed at run time (e.g. the IK diverged, every rollout failed).
    #[error("{0}")]
    Runtime(String),

    /// The computation was cancelled by its caller (a [`crate::cancel::CancelToken`]; in Python,
    /// Ctrl-C), before it finished.
    #[error("cancelled")]
    Cancelled,

    /// Another error, with where it happened (e.g. `task 'cleaning': joint GMM`).
    #[error("{context}: {source}")]
    Context {
        /// Where the inner error happened.
        context: String,
        /// The inner error.
        #[source]
        source: Box<Error>,
    },
}

/// What failed in an [`Error::Numerical`], and what its `index` counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum NumericalKind {
    /// EM's lower bound (the mean log-likelihood) came out non-finite; `index` is the iteration
    /// (from 1). The data are degenerate for the model: bad input.
    NonFiniteLowerBound,
    /// A triangular solve met a zero diagonal of a Cholesky factor; `index` is its row.
    SingularFactor,
    /// A planned trajectory came out non-finite; `index` is the grid step. A bug, not bad input.
    NonFiniteTrajectory,
}

impl Error {
    /// A [`Error::NotPositiveDefinite`] with no component or pivot known.
    pub fn not_positive_definite(context: impl Into<String>, hint: impl Into<String>) -> Self {
        Error::NotPositiveDefinite {
            context: context.into(),
            hint: hint.into(),
            component: None,
            pivot: None,
        }
    }

    /// This error with `component` recorded, when it is a [`Error::NotPositiveDefinite`] (other
    /// errors are returned unchanged).
    pub fn at_component(self, k: usize) -> Self {
        match self {
            Error::NotPositiveDefinite {
                context,
                hint,
                pivot,
                ..
            } => Error::NotPositiveDefinite {
                context,
                hint,
                component: Some(k),
                pivot,
            },
            other => other,
        }
    }

    /// Shorthand for [`Error::InvalidInput`].
    pub fn invalid(what: impl Into<String>, message: impl Into<String>) -> Self {
        Error::InvalidInput {
            what: what.into(),
            message: message.into(),
        }
    }

    /// Shorthand for [`Error::Config`] without a file.
    pub fn config(field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Config {
            path: None,
            field: field.into(),
            message: message.into(),
        }
    }

    /// Shorthand for [`Error::Urdf`].
    pub fn urdf(source_name: Option<&str>, message: impl Into<String>) -> Self {
        Error::Urdf {
            source_name: source_name.map(str::to_owned),
            message: message.into(),
        }
    }

    /// Wraps the error with where it happened.
    pub fn context(self, context: impl Into<String>) -> Self {
        Error::Context {
            context: context.into(),
            source: Box::new(self),
        }
    }

    /// The innermost error (through [`Error::Context`] layers).
    pub fn root(&self) -> &Error {
        match self {
            Error::Context { source, .. } => source.root(),
            other => other,
        }
    }

    /// True when the error is about the content of an input (schedule, CSV, URDF, numeric input),
    /// as opposed to a missing file or a runtime failure. Shells map this to "bad input" exit codes.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self.root(),
            Error::InvalidInput { .. }
                | Error::NotPositiveDefinite { .. }
                | Error::Numerical {
                    kind: NumericalKind::NonFiniteLowerBound,
                    ..
                }
                | Error::Data(_)
                | Error::Urdf { .. }
                | Error::Parse { .. }
                | Error::Config { .. }
        )
    }

    /// True when the error is a missing or unreadable input file.
    pub fn is_missing_file(&self) -> bool {
        matches!(self.root(), Error::Io { .. })
    }
}

/// The library's result type.
pub type Result<T> = std::result::Result<T, Error>;

/// Relative tolerance of [`check_symmetric`]: `|A_ij - A_ji| <= SYMMETRY_RTOL * max |A|`.
pub(crate) const SYMMETRY_RTOL: f64 = 1e-10;

/// Checks that a square matrix is symmetric up to rounding ([`SYMMETRY_RTOL`] relative to its
/// largest entry). Cholesky factorizations read one triangle only, so an asymmetric covariance
/// would otherwise be used silently as if its other triangle did not exist.
pub(crate) fn check_symmetric(what: &str, a: &nalgebra::DMatrix<f64>) -> Result<()> {
    let n = a.nrows();
    let scale = a.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    for j in 0..n {
        for i in (j + 1)..n {
            let (lo, up) = (a[(i, j)], a[(j, i)]);
            if (lo - up).abs() > SYMMETRY_RTOL * scale {
                return Err(Error::invalid(
                    what,
                    format!(
                        "is not symmetric: entry ({i}, {j}) is {lo} but ({j}, {i}) is {up}; pass a symmetric matrix, e.g. (S + S') / 2"
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Checks that every value is finite; `what` names the argument in the error.
pub(crate) fn check_finite(what: &str, values: &[f64]) -> Result<()> {
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(Error::invalid(
            what,
            format!("value {} at flat index {i} is not finite", values[i]),
        ));
    }
    Ok(())
}

/// A number for a message: plain decimals in the usual range, an exponent for very large or
/// small magnitudes (`1e-300`, not three hundred zeros).
pub(crate) fn num(v: f64) -> String {
    if v != 0.0 && v.is_finite() && !(1e-4..1e7).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    #[test]
    fn a_failed_component_and_pivot_are_typed_as_well_as_named() {
        // Component 1's covariance [[1, 2], [2, 1]] has determinant -3: the second pivot fails.
        let good = DMatrix::identity(2, 2);
        let bad = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        let e = crate::mixture::gmm::Gmm::from_params(
            DVector::from_vec(vec![0.5, 0.5]),
            DMatrix::zeros(2, 2),
            vec![good, bad],
        )
        .unwrap_err();
        assert!(
            matches!(
                e.root(),
                Error::NotPositiveDefinite {
                    component: Some(1),
                    pivot: Some(1),
                    ..
                }
            ),
            "{e:?}"
        );
        assert!(
            e.is_bad_input() && e.to_string().contains("covariances[1]"),
            "{e}"
        );
    }

    #[test]
    fn a_zero_diagonal_names_its_row() {
        let mut l = DMatrix::identity(3, 3);
        l[(2, 2)] = 0.0;
        let e = crate::math::gaussian::singular_factor(&l);
        assert!(
            matches!(
                e,
                Error::Numerical {
                    kind: NumericalKind::SingularFactor,
                    index: 2,
                    ..
                }
            ),
            "{e:?}"
        );
        assert!(!e.is_bad_input() && e.to_string().contains("row 2"), "{e}");
    }
}
