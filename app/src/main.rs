//! The `echo3d` binary: parse arguments, install logging, run.

use clap::Parser;
use tracing_subscriber::{filter::Targets, prelude::*};

/// What is logged when `RUST_LOG` is unset (or unreadable): warnings and errors.
const DEFAULT_LEVEL: tracing::Level = tracing::Level::WARN;

fn main() -> std::process::ExitCode {
    // `RUST_LOG` as `LEVEL,TARGET=LEVEL,...` (e.g. `info,render=debug`).
    let filter = match std::env::var("RUST_LOG") {
        Ok(text) => text.parse::<Targets>().unwrap_or_else(|e| {
            eprintln!("warning: RUST_LOG={text:?}: {e}; logging at level {DEFAULT_LEVEL}");
            Targets::new().with_default(DEFAULT_LEVEL)
        }),
        Err(_) => Targets::new().with_default(DEFAULT_LEVEL),
    };
    tracing_subscriber::registry()
        .with(tracing_subscriber::fmt::layer().with_writer(std::io::stderr))
        .with(filter)
        .init();
    let _ = engine::compute_pool::init_global().inspect_err(|e| tracing::warn!("compute pool: {e}"));
    match echo3d::run(echo3d::Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
