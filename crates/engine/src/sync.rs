//! The `sync` thread: gives each frame its pose (the tracker's at the frame's time minus
//! the latency, SLERP between samples, or the pose a recorded frame carries), gates it on
//! motion and hands accepted frames to the worker; it never drops an accepted frame.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use acquire::{Clock, Frame, MotionGate, PoseBuffer, PoseSample};
use crossbeam_channel::{Receiver, Select, Sender};
use formats::session::{FrameMeta, FrameOutcome, RecordedTransform, TrackerRecord};

use crate::recorder::Item;
use crate::shared::{Queued, Shared};
use crate::types::EngineConfig;

pub(crate) fn sync_loop(
    clock: Clock,
    cfg: EngineConfig,
    raw: Receiver<Frame>,
    poses: Option<Receiver<PoseSample>>,
    work: Sender<Queued>,
    stop: &AtomicBool,
    sh: &Shared,
) {
    let mut buffer = PoseBuffer::new(8192);
    let mut gate = MotionGate::new(cfg.settings.gate_mm, cfg.settings.gate_deg);
    // Frames waiting for the tracker, with their arrival time.
    let mut waiting: VecDeque<(Frame, f64)> = VecDeque::new();
    let mut backlog: VecDeque<Queued> = VecDeque::new();
    let mut source_done = false;
    let mut poses_open = poses.is_some();
    // The calibration: the config's, until a `SettingsChange::Calibration` sets another.
    let (mut probe_from_image, mut latency_secs) = (cfg.settings.probe_from_image, cfg.settings.latency_secs);
    let mut calibration_seen = 0u64;
    let take_pose = |buffer: &mut PoseBuffer, s: PoseSample| {
        if sh.recording() {
            sh.record(|| {
                Item::Tracker(TrackerRecord {
                    time_secs: s.time_secs,
                    tracker_from_probe: s.tracker_from_probe,
                    raw_counts: s.raw_counts,
                })
            });
        }
        buffer.push(s);
        sh.pose_samples.fetch_add(1, Ordering::Relaxed);
    };
    loop {
        if let Some(p) = &poses {
            for s in p.try_iter() {
                take_pose(&mut buffer, s);
            }
        }
        // Wake for a frame, or for a pose sample when a frame waits for one (the sample
        // that passes its time resolves it at once, not at the next 2 ms tick).
        let mut sel = Select::new();
        let raw_op = (!source_done).then(|| sel.recv(&raw));
        if let Some(p) = poses.as_ref().filter(|_| poses_open && !waiting.is_empty()) {
            sel.recv(p);
        }
        match sel.select_timeout(Duration::from_millis(2)) {
            Ok(op) if Some(op.index()) == raw_op => match op.recv(&raw) {
                Ok(f) => waiting.push_back((f, clock.now_secs())),
                Err(_) => source_done = true,
            },
            Ok(op) => match poses.as_ref().map(|p| op.recv(p)) {
                Some(Ok(s)) => take_pose(&mut buffer, s),
                _ => poses_open = false,
            },
            Err(_) => {}
        }
        if let Some((v, (m, l))) = sh.calibration_since(calibration_seen) {
            (calibration_seen, probe_from_image, latency_secs) = (v, m, l);
        }
        // Resolve frames whose pose time the tracker has passed (or that carry a pose).
        while let Some((f, _)) = waiting.front() {
            let t = f.time_secs - latency_secs;
            let mut tracker_pose = None;
            let pose = match (f.reference_from_image, &poses) {
                (Some(m), _) => Some(m),
                (None, None) => None,
                (None, Some(_)) => {
                    let newest = buffer.newest_secs().unwrap_or(f64::MIN);
                    let stale = (f.time_secs - newest) < -1.0 || source_done || stop.load(Ordering::Relaxed);
                    if newest < t && !stale && waiting.len() < 256 {
                        break; // wait for the tracker to catch up
                    }
                    buffer.at(t, cfg.settings.pose_tolerance_secs).map(|tracker_from_probe| {
                        tracker_pose = Some(tracker_from_probe);
                        cfg.settings.reference_from_tracker.mul_mat(&tracker_from_probe).mul_mat(&probe_from_image)
                    })
                }
            };
            let Some((mut f, arrived_secs)) = waiting.pop_front() else { break };
            let outcome = match pose {
                None => FrameOutcome::Rejected,
                Some(m) if gate.accept(&m) => FrameOutcome::Accepted,
                Some(_) => FrameOutcome::Gated,
            };
            record_frame(sh, &f, arrived_secs, outcome, pose, tracker_pose);
            match (outcome, pose) {
                (FrameOutcome::Accepted, Some(m)) => {
                    sh.accepted.fetch_add(1, Ordering::Relaxed);
                    f.reference_from_image = Some(m);
                    backlog.push_back(Queued { frame: f, arrived_secs, resolved_secs: clock.now_secs() });
                }
                (FrameOutcome::Gated, _) => {
                    sh.gated.fetch_add(1, Ordering::Relaxed);
                }
                _ => {
                    sh.rejected.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        // Hand accepted frames on; never drop one (the backlog waits for room).
        if !hand_on(&mut backlog, &work) {
            return;
        }
        // Finish only when the source has ended (it stops on `stop`) and every frame it
        // delivered has been resolved and handed on, so the counters add up.
        let drained = waiting.is_empty() && backlog.is_empty();
        if source_done && drained {
            return;
        }
        if stop.load(Ordering::Relaxed) && !backlog.is_empty() {
            // Stopping: give the worker the rest, blocking is fine now.
            for tf in backlog.drain(..) {
                if work.send(tf).is_err() {
                    return;
                }
            }
        }
    }
}

/// Offers the recording (when one runs) a resolved frame with its outcome and pose.
fn record_frame(
    sh: &Shared,
    f: &Frame,
    arrived_secs: f64,
    outcome: FrameOutcome,
    pose: Option<geom::Mat4>,
    tracker_pose: Option<geom::Mat4>,
) {
    sh.record(|| {
        let meta = FrameMeta {
            number: f.number,
            acquired_secs: f.time_secs,
            received_secs: arrived_secs,
            width: f.width,
            height: f.height,
            outcome,
            reference_from_image: pose,
            transforms: tracker_pose
                .map(|m| RecordedTransform {
                    name: "ProbeToTracker".into(),
                    matrix: m.to_row_major(),
                    status: Some("OK".into()),
                })
                .into_iter()
                .collect(),
            image_ok: true,
            fields: Vec::new(),
        };
        Item::Frame(Box::new(meta), f.pixels.clone())
    });
}

/// Hands the backlog's frames to the worker while its queue has room; false once the
/// worker is gone.
fn hand_on(backlog: &mut VecDeque<Queued>, work: &Sender<Queued>) -> bool {
    while let Some(tf) = backlog.pop_front() {
        match work.try_send(tf) {
            Ok(()) => {}
            Err(crossbeam_channel::TrySendError::Full(tf)) => {
                backlog.push_front(tf);
                break;
            }
            Err(crossbeam_channel::TrySendError::Disconnected(_)) => return false,
        }
    }
    true
}
