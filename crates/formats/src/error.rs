//! The one error type of this crate: every variant names the file it came from.

use std::path::PathBuf;

/// A file could not be read, parsed or written.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    /// The operating system refused a read or write.
    // The OS error is part of the message, not a `source()`: a chain printer would say it
    // twice otherwise.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        error: std::io::Error,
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
    /// An output path that must not be written (a directory, a special file, a link, an
    /// input, an unknown extension).
    #[error("{path}: {message}")]
    Output {
        /// The path.
        path: PathBuf,
        /// Why not.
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
        FormatError::Io { path: path.to_path_buf(), error: source }
    }
}

/// Largest input file read whole, bytes (a 1024^3 volume of 16-bit voxels, twice over).
pub const MAX_INPUT_BYTES: u64 = 4 << 30;

/// The one way an input file is read: a regular file (never a FIFO, a device or a
/// directory, which could block or never end) of at most [`MAX_INPUT_BYTES`] and within
/// the memory budget, read whole, naming it in the error.
pub fn read_file(path: &std::path::Path) -> Result<Vec<u8>, FormatError> {
    use std::io::Read as _;
    let meta = std::fs::metadata(path).map_err(|e| FormatError::io(path, e))?;
    if !meta.is_file() {
        return Err(FormatError::data(path, "not a regular file (a directory, FIFO or device is not read)"));
    }
    if meta.len() > MAX_INPUT_BYTES {
        return Err(FormatError::data(
            path,
            format!("{} bytes; inputs of at most {MAX_INPUT_BYTES} bytes are read", meta.len()),
        ));
    }
    geom::check_budget("reading it", meta.len()).map_err(|e| FormatError::data(path, e.to_string()))?;
    let file = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
    let mut bytes = Vec::new();
    bytes
        .try_reserve_exact(meta.len() as usize)
        .map_err(|e| FormatError::data(path, format!("{} bytes could not be allocated: {e}", meta.len())))?;
    // Bounded even if the file grows while it is read.
    file.take(MAX_INPUT_BYTES + 1).read_to_end(&mut bytes).map_err(|e| FormatError::io(path, e))?;
    if bytes.len() as u64 > MAX_INPUT_BYTES {
        return Err(FormatError::data(path, format!("grew past {MAX_INPUT_BYTES} bytes while it was read")));
    }
    Ok(bytes)
}

/// [`read_file`] as UTF-8 text.
pub fn read_text(path: &std::path::Path) -> Result<String, FormatError> {
    String::from_utf8(read_file(path)?).map_err(|e| FormatError::data(path, format!("not UTF-8 text: {e}")))
}

/// Checks that `path` may be written: a new path in an existing folder, or a regular
/// file (never a directory, a symbolic link, a FIFO or a device, which a rename would
/// replace with a regular file).
pub fn check_output(path: &std::path::Path) -> Result<(), FormatError> {
    let refuse = |message: &str| Err(FormatError::Output { path: path.to_path_buf(), message: message.into() });
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => {
            refuse("is a symbolic link; refusing to replace it (write to its target)")
        }
        Ok(m) if m.is_dir() => refuse("is a directory; give a file name"),
        Ok(m) if !m.is_file() => refuse("is not a regular file (a FIFO, socket or device); refusing to replace it"),
        Ok(_) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
            if parent.is_dir() {
                Ok(())
            } else {
                refuse(&format!("its folder {} does not exist", parent.display()))
            }
        }
        Err(e) => Err(FormatError::io(path, e)),
    }
}

/// The file a path names, as the file system identifies it (device and inode), when it
/// exists.
#[cfg(unix)]
fn file_id(p: &std::path::Path) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt as _;
    std::fs::metadata(p).ok().map(|m| (m.dev(), m.ino()))
}

#[cfg(not(unix))]
fn file_id(_: &std::path::Path) -> Option<(u64, u64)> {
    None
}

/// Refuses `out` when it is one of `inputs`: the same file by any path (a link, a hard
/// link, `..` or a symbolic link on the way), compared by device and inode; a path that
/// does not exist yet is compared by its canonical folder and name.
pub fn check_not_input(out: &std::path::Path, inputs: &[&std::path::Path]) -> Result<(), FormatError> {
    let canonical = |p: &std::path::Path| {
        std::fs::canonicalize(p).ok().or_else(|| {
            let parent = p.parent().filter(|q| !q.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
            Some(std::fs::canonicalize(parent).ok()?.join(p.file_name()?))
        })
    };
    let (o, o_id) = (canonical(out), file_id(out));
    for i in inputs {
        let same = (o_id.is_some() && o_id == file_id(i)) || (o.is_some() && o == canonical(i));
        if same {
            return Err(FormatError::Output {
                path: out.to_path_buf(),
                message: format!("is an input of this command ({}); refusing to overwrite it", i.display()),
            });
        }
    }
    Ok(())
}

/// Writes a whole file through a temporary file in the target's folder and a rename, so
/// an interrupted write never leaves a truncated file where a good one was; the target
/// must pass [`check_output`], and the temporary file is removed on every error.
pub fn write_file_safely(path: &std::path::Path, bytes: &[u8]) -> Result<(), FormatError> {
    check_output(path)?;
    write_through_temp(path, |tmp| std::fs::write(tmp, bytes).map_err(|e| FormatError::io(path, e)))
}

/// Runs `write` on a temporary file beside `path` (its name with `.partial-PID`
/// appended), then renames it to `path`; on any error (a full disk) the temporary file is
/// removed, so nothing partial is left behind. The checks on `path` are the caller's.
pub fn write_through_temp<T, E: From<FormatError>>(
    path: &std::path::Path,
    write: impl FnOnce(&std::path::Path) -> Result<T, E>,
) -> Result<T, E> {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".partial-{}", std::process::id()));
    let tmp = path.with_file_name(name);
    let written = write(&tmp).and_then(|v| {
        std::fs::rename(&tmp, path).map_err(|e| FormatError::io(path, e))?;
        Ok(v)
    });
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}
