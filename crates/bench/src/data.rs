//! Where the shared test data live: `$ECHO3D_DATA`, or `shared/data` beside an ancestor
//! of the working directory or of this crate (CI lays `shared/` beside the clone).

use std::path::{Path, PathBuf};

/// The `data` folder holding `plus/`, if it can be found.
pub fn data_dir() -> Option<PathBuf> {
    if let Some(d) = std::env::var_os("ECHO3D_DATA") {
        return Some(PathBuf::from(d));
    }
    let starts = [std::env::current_dir().ok(), Some(PathBuf::from(env!("CARGO_MANIFEST_DIR")))];
    for start in starts.into_iter().flatten() {
        for a in start.ancestors() {
            let c = a.join("shared").join("data");
            if c.join("plus").is_dir() {
                return Some(c);
            }
        }
    }
    None
}

/// `data/plus/<name>`, or an error saying where it was looked for.
pub fn plus_file(name: &str) -> anyhow::Result<PathBuf> {
    let d = data_dir()
        .ok_or_else(|| anyhow::anyhow!("shared data not found: set ECHO3D_DATA to the folder holding plus/"))?;
    let p = d.join("plus").join(name);
    if !Path::new(&p).exists() {
        anyhow::bail!("{} does not exist", p.display());
    }
    Ok(p)
}
