//! The one error type of the core. Variants carry facts (what was expected, what was
//! got) so that the binding layer can turn them into messages that name the problem.
//! Panics are reserved for bugs; every caller mistake or numerical failure is an `Err`.

use thiserror::Error;

/// Every fallible operation of `k2pi-core` returns this error.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum K2piError {
    /// An array argument had the wrong shape.
    #[error("{what}: expected shape {expected}, got {got}")]
    Shape {
        what: String,
        expected: String,
        got: String,
    },
    /// A scalar parameter was outside its allowed range.
    #[error("{name} = {value} is out of range: {allowed}")]
    OutOfRange {
        name: String,
        value: String,
        allowed: String,
    },
    /// A configuration (TOML) key that is not known.
    #[error("unknown key '{key}' in {section}; allowed keys: {allowed}")]
    UnknownKey {
        section: String,
        key: String,
        allowed: String,
    },
    /// A configuration value of the wrong type, or a document that does not parse.
    #[error("{what}: {message}")]
    Parse { what: String, message: String },
    /// Input data that is not finite (NaN or infinity).
    #[error("{what}: non-finite value at index {index}")]
    NonFinite { what: String, index: usize },
    /// Input that is empty where data is required.
    #[error("{what} is empty")]
    Empty { what: String },
    /// Time stamps that go backwards, or a query outside the covered time span.
    #[error("{what}: {message}")]
    Time { what: String, message: String },
    /// A numerical failure (a covariance that is not positive definite, a singular system).
    #[error("numerical failure in {what}: {message}")]
    Numerical { what: String, message: String },
    /// An argument that is inconsistent with the object it is given to.
    #[error("{what}: {message}")]
    Invalid { what: String, message: String },
}

/// Result alias of the core.
pub type Result<T> = std::result::Result<T, K2piError>;

impl K2piError {
    /// Shorthand for [`K2piError::Shape`].
    pub fn shape(what: impl Into<String>, expected: impl Into<String>, got: impl Into<String>) -> Self {
        Self::Shape {
            what: what.into(),
            expected: expected.into(),
            got: got.into(),
        }
    }

    /// Shorthand for [`K2piError::OutOfRange`].
    pub fn out_of_range(
        name: impl Into<String>,
        value: impl std::fmt::Display,
        allowed: impl Into<String>,
    ) -> Self {
        Self::OutOfRange {
            name: name.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }

    /// Shorthand for [`K2piError::Invalid`].
    pub fn invalid(what: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Invalid {
            what: what.into(),
            message: message.into(),
        }
    }

    /// Shorthand for [`K2piError::Numerical`].
    pub fn numerical(what: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Numerical {
            what: what.into(),
            message: message.into(),
        }
    }
}

/// Returns `Err(NonFinite)` naming the first non-finite value of `data`.
pub fn check_finite_f32(what: &str, data: &[f32]) -> Result<()> {
    match data.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(K2piError::NonFinite {
            what: what.to_string(),
            index,
        }),
        None => Ok(()),
    }
}

/// Returns `Err(NonFinite)` naming the first non-finite value of `data`.
pub fn check_finite_f64(what: &str, data: &[f64]) -> Result<()> {
    match data.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(K2piError::NonFinite {
            what: what.to_string(),
            index,
        }),
        None => Ok(()),
    }
}
