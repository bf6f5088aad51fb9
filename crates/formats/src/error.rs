//! The one error type of this crate: every variant names the file it came from.

use std::path::PathBuf;

/// A file could not be read, parsed or written.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    /// The operating system refused a read or write.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A header field is missing or has a bad value.
    #[error("{path}: line {line}: field `{field}`: {message}")]
    Field {
        /// The file.
        path: PathBuf,
        /// 1-based header line (0 when the field is missing altogether).
        line: usize,
        /// The field's name.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// The pixel data do not match the header.
    #[error("{path}: data: {message}")]
    Data {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A configuration file is not well-formed XML or an element is malformed.
    #[error("{path}: XML{}: {message}", position.map(|p| format!(" at byte {p}")).unwrap_or_default())]
    Xml {
        /// The file.
        path: PathBuf,
        /// Byte offset, where known.
        position: Option<u64>,
        /// What is wrong.
        message: String,
    },
}

impl FormatError {
    pub(crate) fn field(path: &std::path::Path, line: usize, field: &str, message: impl Into<String>) -> Self {
        FormatError::Field { path: path.to_path_buf(), line, field: field.to_string(), message: message.into() }
    }
    pub(crate) fn data(path: &std::path::Path, message: impl Into<String>) -> Self {
        FormatError::Data { path: path.to_path_buf(), message: message.into() }
    }
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        FormatError::Io { path: path.to_path_buf(), source }
    }
}

/// Reads a whole file, naming it in the error.
pub(crate) fn read_file(path: &std::path::Path) -> Result<Vec<u8>, FormatError> {
    std::fs::read(path).map_err(|e| FormatError::io(path, e))
}

/// Writes a whole file through a temporary sibling and a rename, so an interrupted write
/// never leaves a truncated file where a good one was.
pub(crate) fn write_file_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<(), FormatError> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".partial");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(|e| FormatError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| FormatError::io(path, e))
}
