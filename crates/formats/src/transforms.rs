//! PLUS's transform repository: named coordinate frames joined by transforms (from the
//! config's `CoordinateDefinitions` and from each tracked frame), with tool statuses.
//! `ImageToReference` is found by walking the graph and composing left-associated, as
//! `vtkIGSIOTransformRepository` does: ((TrackerToReference * ProbeToTracker) * ImageToProbe).

use std::collections::{HashMap, VecDeque};

use geom::Mat4;

/// A transform name `FromToTo`, e.g. `ProbeToTracker`.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct TransformName {
    /// Source frame.
    pub from: String,
    /// Target frame.
    pub to: String,
}

impl TransformName {
    /// Builds a name from two frames.
    pub fn new(from: &str, to: &str) -> Self {
        TransformName { from: from.to_string(), to: to.to_string() }
    }

    /// Parses `AToB`: splits at the first `To` that follows a non-empty part and precedes
    /// an upper-case letter or digit.
    pub fn parse(s: &str) -> Option<Self> {
        let b = s.as_bytes();
        for i in 1..b.len().saturating_sub(2) {
            if &b[i..i + 2] == b"To" && (b[i + 2].is_ascii_uppercase() || b[i + 2].is_ascii_digit()) {
                return Some(TransformName::new(&s[..i], &s[i + 2..]));
            }
        }
        None
    }
}

impl std::fmt::Display for TransformName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}To{}", self.from, self.to)
    }
}

/// A tool status as PLUS numbers them; a chain's status is the numeric maximum.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum TransformStatus {
    /// UNKNOWN (0); also any unrecognised string, as in PLUS.
    Unknown = 0,
    /// OK (1).
    Ok = 1,
    /// MISSING (2).
    Missing = 2,
    /// OUT_OF_VIEW (3).
    OutOfView = 3,
    /// OUT_OF_VOLUME (4).
    OutOfVolume = 4,
    /// SWITCH1_IS_ON (5).
    Switch1 = 5,
    /// SWITCH2_IS_ON (6).
    Switch2 = 6,
    /// SWITCH3_IS_ON (7).
    Switch3 = 7,
    /// REQ_TIMEOUT (8).
    ReqTimeout = 8,
    /// INVALID (9).
    Invalid = 9,
}

impl TransformStatus {
    /// A status by its name; `None` for a string that is no status (which
    /// [`parse`](Self::parse) would read as `UNKNOWN`, as PLUS does).
    pub fn from_name(s: &str) -> Option<Self> {
        let st = Self::parse(s);
        (st != TransformStatus::Unknown || s.trim() == "UNKNOWN").then_some(st)
    }

    /// Parses a status string; unknown strings give `Unknown`, exactly as PLUS does.
    pub fn parse(s: &str) -> Self {
        match s.trim() {
            "OK" => TransformStatus::Ok,
            "MISSING" => TransformStatus::Missing,
            "OUT_OF_VIEW" => TransformStatus::OutOfView,
            "OUT_OF_VOLUME" => TransformStatus::OutOfVolume,
            "SWITCH1_IS_ON" => TransformStatus::Switch1,
            "SWITCH2_IS_ON" => TransformStatus::Switch2,
            "SWITCH3_IS_ON" => TransformStatus::Switch3,
            "REQ_TIMEOUT" => TransformStatus::ReqTimeout,
            "INVALID" => TransformStatus::Invalid,
            _ => TransformStatus::Unknown,
        }
    }

    /// The PLUS spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            TransformStatus::Unknown => "UNKNOWN",
            TransformStatus::Ok => "OK",
            TransformStatus::Missing => "MISSING",
            TransformStatus::OutOfView => "OUT_OF_VIEW",
            TransformStatus::OutOfVolume => "OUT_OF_VOLUME",
            TransformStatus::Switch1 => "SWITCH1_IS_ON",
            TransformStatus::Switch2 => "SWITCH2_IS_ON",
            TransformStatus::Switch3 => "SWITCH3_IS_ON",
            TransformStatus::ReqTimeout => "REQ_TIMEOUT",
            TransformStatus::Invalid => "INVALID",
        }
    }
}

/// Stored transforms between named frames.
#[derive(Clone, Debug, Default)]
pub struct TransformRepository {
    stored: HashMap<TransformName, (Mat4, TransformStatus)>,
}

impl TransformRepository {
    /// An empty repository.
    pub fn new() -> Self {
        Self::default()
    }

    /// Stores (or replaces) `name`.
    pub fn set(&mut self, name: TransformName, matrix: Mat4, status: TransformStatus) {
        self.stored.insert(name, (matrix, status));
    }

    /// `from -> to` with the chain's status (the numeric maximum over its transforms), or
    /// `None` when no chain of stored transforms joins the frames or an inverse is singular.
    pub fn get(&self, from: &str, to: &str) -> Option<(Mat4, TransformStatus)> {
        if from == to {
            return Some((Mat4::IDENTITY, TransformStatus::Ok));
        }
        // Breadth-first over frames; each edge knows whether it is stored or inverted.
        let mut adjacency: HashMap<&str, Vec<(&str, &TransformName, bool)>> = HashMap::new();
        let mut names: Vec<&TransformName> = self.stored.keys().collect();
        names.sort_by(|a, b| (&a.from, &a.to).cmp(&(&b.from, &b.to)));
        for n in names {
            adjacency.entry(n.from.as_str()).or_default().push((n.to.as_str(), n, false));
            adjacency.entry(n.to.as_str()).or_default().push((n.from.as_str(), n, true));
        }
        let mut prev: HashMap<&str, (&str, &TransformName, bool)> = HashMap::new();
        let mut queue = VecDeque::from([from]);
        while let Some(f) = queue.pop_front() {
            if f == to {
                break;
            }
            for &(next, name, inverted) in adjacency.get(f).map(Vec::as_slice).unwrap_or(&[]) {
                if next != from && !prev.contains_key(next) {
                    prev.insert(next, (f, name, inverted));
                    queue.push_back(next);
                }
            }
        }
        // Walk back from `to`: edges come out last-first, which is the left-associated order.
        let mut acc: Option<Mat4> = None;
        let mut status = TransformStatus::Unknown;
        let mut cur = to;
        while cur != from {
            let &(p, name, inverted) = prev.get(cur)?;
            let (m, s) = self.stored.get(name)?;
            let edge = if inverted { m.inverse()? } else { *m };
            acc = Some(match acc {
                None => edge,
                Some(a) => a.mul_mat(&edge),
            });
            status = status.max(*s);
            cur = p;
        }
        acc.map(|m| (m, status))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geom::Vec3;

    #[test]
    fn names_parse() {
        assert_eq!(TransformName::parse("ProbeToTracker"), Some(TransformName::new("Probe", "Tracker")));
        assert_eq!(TransformName::parse("StylusTipToStylus"), Some(TransformName::new("StylusTip", "Stylus")));
        assert_eq!(TransformName::parse("Tomato"), None);
    }

    #[test]
    fn chain_composes_and_takes_worst_status() {
        let mut r = TransformRepository::new();
        let itp = Mat4::scale(Vec3::new(0.1, 0.1, 0.1));
        let ptt = Mat4::translation(Vec3::new(10.0, 0.0, 0.0));
        let rtt = Mat4::translation(Vec3::new(0.0, 5.0, 0.0));
        r.set(TransformName::new("Image", "Probe"), itp, TransformStatus::Ok);
        r.set(TransformName::new("Probe", "Tracker"), ptt, TransformStatus::Ok);
        r.set(TransformName::new("Reference", "Tracker"), rtt, TransformStatus::Unknown);
        let (m, s) = r.get("Image", "Reference").expect("chain");
        assert_eq!(s, TransformStatus::Ok);
        let p = m.transform_point(Vec3::new(10.0, 20.0, 0.0));
        assert_eq!(p, Vec3::new(11.0, -3.0, 0.0));
        r.set(TransformName::new("Probe", "Tracker"), ptt, TransformStatus::Invalid);
        assert_eq!(r.get("Image", "Reference").map(|x| x.1), Some(TransformStatus::Invalid));
        assert!(r.get("Image", "Nowhere").is_none());
    }
}
