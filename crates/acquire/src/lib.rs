//! Acquisition: the owned frame of the live pipeline ([`Frame`]), the tracking arm's serial protocol ([`protocol`]), its calibration and
//! kinematics ([`calibration`]), the virtual arm ([`arm`]) and the serial reader
//! ([`reader`]), OpenIGTLink input ([`igtl`]), frame sources — the simulated B-mode scanner over analytic phantoms
//! ([`phantom`], [`scanner`]) and replay — and pose/frame synchronisation with motion
//! gating ([`sync`]). Everything runs with no hardware: the virtual arm serves the same
//! protocol on a pseudo-terminal. This crate knows nothing of reconstruction or rendering.

pub mod arm;
pub mod calibration;
mod counters;
mod frame;
pub mod igtl;
pub mod phantom;
pub mod protocol;
pub mod reader;
pub mod scanner;
pub mod sync;
#[cfg(feature = "v4l2")]
pub mod v4l2;

pub use arm::{default_sweep, Clock, Faults, Trajectory, VirtualArm};
pub use calibration::ArmCalibration;
pub use frame::Frame;
pub use reader::{spawn_reader, PortOpener, ReaderConfig, ReaderCounters, ReaderStats};
pub use scanner::{FormationCost, FrameSource, ReplayControl, ReplaySource, ScannerModel, SimScanner};
pub use sync::{MotionGate, PoseBuffer, PoseSample};

#[cfg(test)]
mod tests;
