//! Rendering errors.

/// Why rendering could not start.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RenderError {
    /// A transfer function file is malformed.
    #[error("transfer function {0}")]
    TransferFunction(String),
    /// A setting is out of range.
    #[error("bad render setting {name}: {message}")]
    BadSetting {
        /// The setting.
        name: &'static str,
        /// What is wrong.
        message: String,
    },
    /// A cutaway, highlight or polygon is malformed (names the option, file or object).
    #[error("geometry {0}")]
    Geometry(String),
}
