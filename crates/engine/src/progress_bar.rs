//! A long offline step (a reconstruction with hole filling) run with its progress on the
//! terminal: a bar on stderr, drawn by a named thread only when stderr is a terminal, and
//! Ctrl-C (SIGINT) turned into a cancel of the step through its [`Progress`] (a second
//! Ctrl-C ends the process at once).

use std::sync::atomic::Ordering;
use std::time::Duration;

use geom::Progress;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// How often the bar is redrawn.
const REDRAW: Duration = Duration::from_millis(100);

/// Runs `step` with a [`Progress`] that a bar on stderr shows and SIGINT cancels; the
/// error is that of installing the signal handler.
pub fn run_with_progress_bar<R>(step: impl FnOnce(&Progress) -> R) -> std::io::Result<R> {
    use signal_hook::consts::SIGINT;
    let progress = Progress::default();
    let flag = progress.cancel_flag();
    // The first SIGINT sets the flag; one arriving with the flag set ends the process.
    let ids = [signal_hook::flag::register_conditional_shutdown(SIGINT, 130, flag.clone())?, {
        signal_hook::flag::register(SIGINT, flag)?
    }];
    let bar = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr());
    if let Ok(style) = ProgressStyle::with_template("{msg:16} [{bar:32}] {pos}/{len} {elapsed} (Ctrl-C cancels)") {
        bar.set_style(style.progress_chars("=> "));
    }
    let (done_tx, done_rx) = crossbeam_channel::bounded::<()>(1);
    let result = std::thread::scope(|scope| {
        let drawer = std::thread::Builder::new().name("progress-bar".into()).spawn_scoped(scope, || {
            while let Err(crossbeam_channel::RecvTimeoutError::Timeout) = done_rx.recv_timeout(REDRAW) {
                bar.set_message(progress.stage());
                bar.set_length(progress.total.load(Ordering::Relaxed) as u64);
                bar.set_position(progress.done.load(Ordering::Relaxed) as u64);
            }
        });
        let result = step(&progress);
        drop(done_tx);
        if let Ok(handle) = drawer {
            // The drawer only reads atomics and draws; a panic there is not the step's.
            let _ = handle.join();
        }
        result
    });
    bar.finish_and_clear();
    for id in ids {
        signal_hook::low_level::unregister(id);
    }
    Ok(result)
}
