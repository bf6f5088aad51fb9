//! Cross-crate integration tests, one binary (real data from ../shared/data).

mod calibration;
mod cli_acquire;
mod cli_geometry;
mod cli_hardening;
mod cli_hostile;
mod cli_render;
mod cli_slice;
mod extremes;
mod gui;
mod gui_window;
mod igtl_interop;
mod memory_bound;
mod plus_reference;
mod render_incremental;
mod scratch;
mod sessions;
