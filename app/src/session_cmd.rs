//! Sessions on the command line: `session info` and `export` (session <-> PLUS sequence,
//! or a damaged session rewritten). Their replay is `render_cmd::replay_session`.

use std::path::Path;

use anyhow::{bail, Context};
use engine::session::open_session;
use engine::sources::is_session;
use formats::session::SessionCompression;

use crate::render_cmd::warn_recovered;

/// `echo3d session info FILE [--json]`.
pub fn info(path: &Path, json: bool) -> anyhow::Result<()> {
    let s = open_session(path)?;
    let (v, text) = engine::session_info::report(&s, path);
    if json {
        println!("{v}");
    } else {
        print!("{text}");
    }
    Ok(())
}

fn is_sequence(p: &Path) -> bool {
    let n = p.to_string_lossy().to_ascii_lowercase();
    n.ends_with(".igs.mha") || n.ends_with(".igs.nrrd") || n.ends_with(".mha") || n.ends_with(".nrrd")
}

/// `echo3d export IN --to OUT [--config XML]`: session -> PLUS sequence (and `--config`,
/// the PLUS config that reconstructs it), PLUS sequence (with `--config`, its config) ->
/// session, or session -> session (the recovered records of a damaged file, rewritten).
pub fn export(input: &Path, to: &Path, config: Option<&Path>, compression: SessionCompression) -> anyhow::Result<()> {
    formats::check_not_input(to, &[input])?;
    match (is_session(input), is_session(to)) {
        (true, false) => {
            if !is_sequence(to) {
                bail!("{}: export to a PLUS sequence needs .igs.mha or .igs.nrrd", to.display());
            }
            let s = open_session(input)?;
            warn_recovered(input, &s);
            let seq = engine::session::to_sequence(&s)?;
            formats::write_sequence(to, &seq)?;
            if let Some(c) = config {
                formats::check_not_input(c, &[input, to])?;
                formats::write_file_safely(c, engine::session::plus_config_xml(&s).as_bytes())?;
            }
            println!(
                "{}: {} frames{}",
                to.display(),
                seq.frames.len(),
                config.map(|c| format!(", config {}", c.display())).unwrap_or_default()
            );
        }
        (false, true) => {
            let c = config.context("importing a PLUS sequence needs --config CFG.xml (its calibration and grid)")?;
            let bytes = engine::session::import_sequence(input, c, to, compression)?;
            println!("{}: session of {} bytes", to.display(), bytes);
        }
        (true, true) => {
            let s = open_session(input)?;
            let n = engine::session::rewrite(&s, to, compression)?;
            println!("{}: {n} records rewritten from {}", to.display(), input.display());
        }
        (false, false) => bail!("export: IN or OUT must be a session (.mcap); the other a session or a PLUS sequence"),
    }
    Ok(())
}
