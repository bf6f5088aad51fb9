//! The clip phase of a resample: per pixel the sample-index ranges an update (or a fill
//! of the cache, or a full resample) samples, from Cyrus-Beck or the D-buffer, the rays
//! that are live, and the rays sampled whole because the cache does not hold them yet.

use super::*;

/// Per pixel up to two sample-index ranges (`a > b`: empty).
pub(super) type Ranges = [(u32, u32); 2];

/// No range.
pub(super) const EMPTY: Ranges = [(1, 0), (1, 0)];

/// A pixel the D-buffer touched outside the footprint (see `update`), until counted.
const CULLED: Ranges = [(2, 0), (1, 0)];

/// What the clip phase found.
pub(super) struct Clipped {
    /// Per pixel its ranges.
    pub(super) ranges: Vec<Ranges>,
    /// The rays an `Unfilled` resample fills (their bits are cleared once it is done).
    pub(super) filling: Vec<u32>,
    /// Bits of the rays sampled whole (the cache did not hold them).
    pub(super) whole: Vec<u64>,
    /// Rays the footprint left out.
    pub(super) culled: usize,
}

impl IncrementalRenderer {
    /// Clips the rays `rays` says: their ranges, the live rays (in `self.live`), the rays
    /// sampled whole.
    pub(super) fn clip_rays(&mut self, region: Option<&ResampleRegion>, rays: Rays<'_>) -> Clipped {
        let n = self.spans.width * self.spans.height;
        let cull = std::mem::take(&mut self.cull) && region.is_some();
        let mut ranges = std::mem::take(&mut self.ranges);
        ranges.resize(n, EMPTY);
        let filling = self.unfilled_rays(&mut ranges, rays);
        let mut culled = self.clip_ranges(&mut ranges, region, rays, cull);
        culled += self.collect_live(&mut ranges, region, rays, &filling);
        let whole = self.mark_whole(&mut ranges, region);
        Clipped { ranges, filling, whole, culled }
    }

    /// For an `Unfilled` resample: up to its count of the rays the cache does not hold,
    /// each whole (the others' ranges emptied).
    fn unfilled_rays(&self, ranges: &mut [Ranges], rays: Rays<'_>) -> Vec<u32> {
        let mut filling: Vec<u32> = Vec::new();
        let Rays::Unfilled(most) = rays else { return filling };
        for &p in &self.live {
            ranges[p as usize] = EMPTY;
        }
        'words: for (wi, &word) in self.unfilled.iter().enumerate() {
            let mut bits = word;
            while bits != 0 {
                if filling.len() >= most {
                    break 'words;
                }
                let p = wi * 64 + bits.trailing_zeros() as usize;
                ranges[p] = [(0, self.spans.count[p] - 1), (1, 0)];
                filling.push(p as u32);
                bits &= bits - 1;
            }
        }
        filling
    }

    /// Each pixel's ranges inside the region by the settings' clipping (every sample
    /// without a region or clipping); the rays outside the footprint are left out (Cyrus-
    /// Beck counts them; the D-buffer marks them, counted by `collect_live`).
    fn clip_ranges(
        &mut self,
        ranges: &mut [Ranges],
        region: Option<&ResampleRegion>,
        rays: Rays<'_>,
        cull: bool,
    ) -> usize {
        let footprint = cull.then_some(&self.footprint);
        let outside = |p: usize| footprint.is_some_and(|f| !f.covers(p));
        let spans = &self.spans;
        let to_idx = |p: usize, iv: (f64, f64)| spans.index_range(p, iv.0, iv.1).unwrap_or((1, 0));
        let mut culled = 0;
        match (region, self.settings.clipping) {
            _ if matches!(rays, Rays::Unfilled(_)) => {}
            (None, _) | (Some(_), Clipping::None) => {
                ranges.par_iter_mut().enumerate().for_each(|(p, r)| {
                    if spans.count[p] > 0 {
                        r[0] = (0, spans.count[p] - 1);
                    }
                });
            }
            (Some(reg), Clipping::CyrusBeck) => {
                let cam = &self.settings.camera;
                culled = ranges
                    .par_iter_mut()
                    .enumerate()
                    .map(|(p, r)| {
                        let iv = reg.cyrus_beck(&spans.rays[p], Some(cam));
                        if outside(p) {
                            *r = EMPTY;
                            return usize::from(iv[0].0 <= iv[0].1);
                        }
                        *r = [to_idx(p, iv[0]), to_idx(p, iv[1])];
                        0
                    })
                    .sum();
            }
            (Some(reg), Clipping::DBuffer) => {
                // Only the pixels set last time can hold stale ranges.
                for &p in &self.live {
                    ranges[p as usize] = EMPTY;
                }
                // With a footprint, only its rows' spans are scanned.
                let within = footprint.and_then(Footprint::rows);
                for (db, piece) in
                    self.dbuffers.iter_mut().zip(reg.pieces.iter().map(Some).chain(std::iter::repeat(None)))
                {
                    match piece {
                        Some(piece) => db.scan_within(piece, &self.settings.camera, spans, within),
                        None => db.clear(),
                    }
                }
                let [d0, d1] = &self.dbuffers;
                for &p in d0.touched().iter().chain(d1.touched()) {
                    let p = p as usize;
                    if outside(p) {
                        ranges[p] = CULLED;
                        continue;
                    }
                    let iv = merge([d0.intervals(p)[0], d1.intervals(p)[0]]);
                    ranges[p] = [to_idx(p, iv[0]), to_idx(p, iv[1])];
                }
            }
        }
        culled
    }

    /// The live rays, in ascending order and each once (`self.live`); returns the D-buffer's
    /// rays outside the footprint, counted once each.
    fn collect_live(
        &mut self,
        ranges: &mut [Ranges],
        region: Option<&ResampleRegion>,
        rays: Rays<'_>,
        filling: &[u32],
    ) -> usize {
        let n = ranges.len();
        let mut culled = 0;
        self.live.clear();
        match (region, self.settings.clipping) {
            (Some(_), Clipping::DBuffer) => {
                // The touched pixels of both pieces, in ascending order and each once: set
                // their bits, then read the words back (cost ~ touched + span / 64).
                let [d0, d1] = &self.dbuffers;
                self.marks.resize(n.div_ceil(64), 0);
                let (mut lo, mut hi) = (usize::MAX, 0usize);
                for &p in d0.touched().iter().chain(d1.touched()) {
                    let r = &mut ranges[p as usize];
                    if *r == CULLED {
                        // Counted once (a pixel of both pieces comes twice).
                        *r = EMPTY;
                        culled += 1;
                    } else if *r != EMPTY {
                        let w = p as usize / 64;
                        self.marks[w] |= 1 << (p % 64);
                        (lo, hi) = (lo.min(w), hi.max(w));
                    }
                }
                for w in lo..=hi.min(self.marks.len().saturating_sub(1)) {
                    let mut bits = std::mem::take(&mut self.marks[w]);
                    while bits != 0 {
                        self.live.push((w * 64) as u32 + bits.trailing_zeros());
                        bits &= bits - 1;
                    }
                }
            }
            _ if matches!(rays, Rays::Unfilled(_)) => self.live.extend_from_slice(filling),
            _ => self.live.extend((0..n as u32).filter(|&p| ranges[p as usize] != EMPTY)),
        }
        culled
    }

    /// A live ray the cache does not hold yet is sampled whole (it leaves the unfilled
    /// set); returns the bits of those rays.
    fn mark_whole(&mut self, ranges: &mut [Ranges], region: Option<&ResampleRegion>) -> Vec<u64> {
        let n = ranges.len();
        let spans = &self.spans;
        let mut whole: Vec<u64> = Vec::new();
        if region.is_some() && self.unfilled_count > 0 {
            whole.resize(n.div_ceil(64), 0);
            for &p in &self.live {
                let p = p as usize;
                let bit = 1u64 << (p % 64);
                if self.unfilled[p / 64] & bit != 0 {
                    self.unfilled[p / 64] &= !bit;
                    self.unfilled_count -= 1;
                    whole[p / 64] |= bit;
                    ranges[p] = [(0, spans.count[p] - 1), (1, 0)];
                }
            }
        }
        whole
    }
}
