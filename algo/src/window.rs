//! Overlapping windows centred on their maximum (thesis: 200 samples, hop 100, so a
//! spike on a window boundary is always whole in some window).

use crate::AlgoError;

/// Where a completed window came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowInfo {
    /// Sample index of the window's first raw (uncentred) sample.
    pub first_sample: u64,
    /// Sample index of the window's maximum.
    pub peak_sample: u64,
    /// How far the content moved left to centre the maximum (negative: moved right).
    pub shift: i32,
}

/// Shifts `window` so that its maximum sits at index `len/2` (100 for 200); samples
/// shifted in are 0. Returns (index of the maximum in the original window, shift) with
/// `shift = peak_index - len/2` (positive: content moved left). Ties pick the first
/// maximum; NaNs are never the maximum. If `out` has a different length only the common
/// prefix of both is used.
pub fn centre_on_max(window: &[f32], out: &mut [f32]) -> (usize, i32) {
    let n = window.len().min(out.len());
    if n == 0 {
        return (0, 0);
    }
    let window = &window[..n];
    let out = &mut out[..n];
    let mut peak = 0usize;
    let mut best = f32::NEG_INFINITY;
    for (i, &v) in window.iter().enumerate() {
        if v > best {
            best = v;
            peak = i;
        }
    }
    let centre = n / 2;
    if peak >= centre {
        let s = peak - centre;
        out[..n - s].copy_from_slice(&window[s..]);
        out[n - s..].fill(0.0);
    } else {
        let s = centre - peak;
        out[..s].fill(0.0);
        out[s..].copy_from_slice(&window[..n - s]);
    }
    (peak, peak as i32 - centre as i32)
}

/// Cuts a sample stream into centred windows of `len` samples every `hop` samples.
#[derive(Debug, Clone)]
pub struct Windower {
    len: usize,
    hop: usize,
    ring: Vec<f32>,
    scratch: Vec<f32>,
    /// Ring position the next sample is written to.
    head: usize,
    filled: usize,
    since_emit: usize,
    expected: Option<u64>,
    gaps: u64,
}

/// Largest window [`Windower`] accepts.
pub const MAX_WINDOW_LEN: usize = 4096;

impl Windower {
    /// `2 <= len <= 4096`, `1 <= hop <= len`.
    pub fn new(len: usize, hop: usize) -> Result<Self, AlgoError> {
        if !(2..=MAX_WINDOW_LEN).contains(&len) {
            return Err(AlgoError::invalid(
                "len",
                format!("{len} is outside 2..={MAX_WINDOW_LEN}"),
            ));
        }
        if hop == 0 || hop > len {
            return Err(AlgoError::invalid(
                "hop",
                format!("{hop} is outside 1..={len}"),
            ));
        }
        Ok(Self {
            len,
            hop,
            ring: vec![0.0; len],
            scratch: vec![0.0; len],
            head: 0,
            filled: 0,
            since_emit: 0,
            expected: None,
            gaps: 0,
        })
    }

    /// Window length in samples.
    pub fn window_len(&self) -> usize {
        self.len
    }

    /// Consecutive samples currently buffered (at most the window length).
    pub fn buffered(&self) -> usize {
        self.filled
    }

    pub fn hop(&self) -> usize {
        self.hop
    }

    /// Pushes one sample with its index. Indices must be consecutive; any other index
    /// (a gap or a step back) discards the buffered samples, counts a gap and starts
    /// over from this sample. Once `len` samples are buffered a window completes every
    /// `hop` samples: the centred window is written into `out` and its info returned.
    /// If `out.len() != len` the window is not produced (returns `None`).
    pub fn push(&mut self, sample_index: u64, x: f32, out: &mut [f32]) -> Option<WindowInfo> {
        if let Some(exp) = self.expected {
            if sample_index != exp {
                self.gaps += 1;
                self.filled = 0;
                self.since_emit = 0;
                self.head = 0;
            }
        }
        self.expected = sample_index.checked_add(1);
        self.ring[self.head] = x;
        self.head = (self.head + 1) % self.len;
        let complete = if self.filled < self.len {
            self.filled += 1;
            self.filled == self.len
        } else {
            self.since_emit += 1;
            self.since_emit >= self.hop
        };
        if !complete || out.len() != self.len {
            return None;
        }
        self.since_emit = 0;
        // head is the oldest sample once the ring is full.
        let (newer, older) = self.ring.split_at(self.head);
        self.scratch[..older.len()].copy_from_slice(older);
        self.scratch[older.len()..].copy_from_slice(newer);
        let (peak, shift) = centre_on_max(&self.scratch, out);
        let first_sample = sample_index + 1 - self.len as u64;
        Some(WindowInfo {
            first_sample,
            peak_sample: first_sample + peak as u64,
            shift,
        })
    }

    /// Number of index discontinuities seen.
    pub fn gaps(&self) -> u64 {
        self.gaps
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn centre_moves_late_peak_left_and_pads_zeros() {
        let w: Vec<f32> = (0..10)
            .map(|i| if i == 8 { 9.0 } else { i as f32 * 0.1 + 0.1 })
            .collect();
        let mut out = [f32::NAN; 10];
        let (peak, shift) = centre_on_max(&w, &mut out);
        assert_eq!((peak, shift), (8, 3));
        assert_eq!(out[5], 9.0);
        assert_eq!(out[0], w[3]);
        assert_eq!(&out[7..], &[0.0, 0.0, 0.0]);
    }

    #[test]
    fn centre_moves_early_peak_right() {
        let mut w = [0.5f32; 200];
        w[10] = 4.0;
        let mut out = [f32::NAN; 200];
        let (peak, shift) = centre_on_max(&w, &mut out);
        assert_eq!((peak, shift), (10, -90));
        assert_eq!(out[100], 4.0);
        assert!(out[..90].iter().all(|&v| v == 0.0));
        assert_eq!(out[90], 0.5);
        assert_eq!(out[199], 0.5);
    }

    #[test]
    fn centre_ties_pick_first_and_ignore_nan() {
        let w = [1.0f32, f32::NAN, 3.0, 3.0];
        let mut out = [0.0; 4];
        assert_eq!(centre_on_max(&w, &mut out), (2, 0));
        assert_eq!(out[2], 3.0);
    }

    #[test]
    fn windower_rejects_bad_parameters() {
        assert!(Windower::new(1, 1).is_err());
        assert!(Windower::new(4097, 1).is_err());
        assert!(Windower::new(200, 0).is_err());
        assert!(Windower::new(200, 201).is_err());
        assert!(Windower::new(200, 100).is_ok());
    }

    #[test]
    fn windower_emits_every_hop_after_filling() {
        let mut w = Windower::new(200, 100).unwrap();
        let mut out = vec![0.0f32; 200];
        let mut infos = Vec::new();
        for i in 0..1000u64 {
            // A ramp: the maximum is always the window's last sample.
            if let Some(info) = w.push(i + 50, i as f32, &mut out) {
                assert_eq!(out[100], i as f32);
                assert_eq!(out[99], i as f32 - 1.0);
                assert_eq!(out[101], 0.0);
                infos.push(info);
            }
        }
        let firsts: Vec<u64> = infos.iter().map(|i| i.first_sample).collect();
        assert_eq!(firsts[..3], [50, 150, 250]);
        assert_eq!(infos.len(), 9);
        assert_eq!(infos[0].peak_sample, 249);
        assert_eq!(infos[0].shift, 99);
        assert_eq!(w.gaps(), 0);
    }

    #[test]
    fn windower_gap_resets_buffer() {
        let mut w = Windower::new(4, 2).unwrap();
        let mut out = [0.0f32; 4];
        for i in 0..3u64 {
            assert!(w.push(i, 1.0, &mut out).is_none());
        }
        // Gap: 3 is skipped.
        for i in 4..7u64 {
            assert!(w.push(i, 1.0, &mut out).is_none(), "at {i}");
        }
        let info = w.push(7, 1.0, &mut out).unwrap();
        assert_eq!(info.first_sample, 4);
        assert_eq!(w.gaps(), 1);
        assert_eq!((w.buffered(), w.window_len(), w.hop()), (4, 4, 2));
    }
}
