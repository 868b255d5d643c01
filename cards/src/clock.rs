//! The time of a hardware scan, derived from the board's scan clock.
//!
//! A streaming board numbers its scans; scan `i` was sampled at `start + i × period`
//! of the board's clock. Software only sees when a scan *arrived* (CLOCK_MONOTONIC
//! after the read returned), which is the sample time plus a delivery delay that is
//! usually a few µs and, after a stall of the reader, anything up to the buffer's
//! length. [`ScanClock`] stamps each scan with its sample time instead, from a line
//! `t(i) = a + i × (period + s)` that lies under every arrival:
//!
//! - The rate: every `window` scans (a second, say) the earliest arrival of the
//!   window, relative to the nominal grid, is kept; a least-squares line through
//!   these window minima gives the board clock's drift `s` against CLOCK_MONOTONIC
//!   ([`ScanClock::drift_ppm`]), once [`MIN_WINDOWS_FOR_RATE`] windows exist. Minima
//!   of windows, not single arrivals, so that stalls do not tilt it.
//! - The offset `a`: the lowest of the recent window minima under that rate, and any
//!   arrival that would come before its own stamp moves it down at once (re-anchoring).
//!   Stamps are therefore the sample time plus the smallest delivery delay seen
//!   recently: the true delay of the board is not knowable from software.
//! - A scan read more than one period after its stamp counts as late
//!   ([`ScanClock::late_scans`]); it keeps the stamp of when it was sampled.
//!
//! Pure code: arrival times are passed in.

use std::collections::VecDeque;

/// Windows needed before the drift is estimated (until then: the nominal rate).
pub const MIN_WINDOWS_FOR_RATE: usize = 3;
/// Window minima the offset is taken from.
const RECENT_WINDOWS: usize = 10;
/// Drifts beyond this are not believed (the board would be running at another
/// rate than it accepted): the clock keeps the nominal rate and reports the drift.
const MAX_BELIEVED_DRIFT_PPM: f64 = 1000.0;

/// Scan index ↔ CLOCK_MONOTONIC time of one stream.
#[derive(Debug, Clone)]
pub struct ScanClock {
    period_ns: f64,
    window: u64,
    /// Origin of the regression (index, offset), for precision.
    origin: Option<(u64, f64)>,
    /// Sums over window minima of x = index − origin, y = offset − origin offset.
    n: f64,
    sx: f64,
    sy: f64,
    sxx: f64,
    sxy: f64,
    recent: VecDeque<(u64, f64)>,
    current: Option<(u64, f64)>,
    window_start: u64,
    /// Drift, ns per scan.
    slope: f64,
    measured_drift_ppm: f64,
    /// Offset of scan 0 relative to `origin`'s offset (ns).
    intercept: Option<f64>,
    reanchors: u64,
    late_scans: u64,
    last_stamp: Option<u64>,
    max_delay_ns: u64,
}

impl ScanClock {
    /// `period_ns`: the scan period the board accepted; `window_scans`: how often
    /// the rate is re-measured (e.g. one second of scans).
    pub fn new(period_ns: u64, window_scans: u64) -> Self {
        Self {
            period_ns: period_ns.max(1) as f64,
            window: window_scans.max(1),
            origin: None,
            n: 0.0,
            sx: 0.0,
            sy: 0.0,
            sxx: 0.0,
            sxy: 0.0,
            recent: VecDeque::with_capacity(RECENT_WINDOWS + 1),
            current: None,
            window_start: 0,
            slope: 0.0,
            measured_drift_ppm: 0.0,
            intercept: None,
            reanchors: 0,
            late_scans: 0,
            last_stamp: None,
            max_delay_ns: 0,
        }
    }

    /// Offset of an arrival from the nominal grid, relative to the origin.
    fn offset(&self, index: u64, arrival_ns: u64) -> f64 {
        let (i0, o0) = self.origin.unwrap_or((index, 0.0));
        let nominal = arrival_ns as f64 - (index as f64 - i0 as f64) * self.period_ns;
        nominal - o0
    }

    fn residual(&self, index: u64, offset: f64) -> f64 {
        let i0 = self.origin.map_or(index, |o| o.0);
        offset - self.slope * (index as f64 - i0 as f64)
    }

    fn predict(&self, index: u64) -> Option<f64> {
        let (i0, o0) = self.origin?;
        let x = index as f64 - i0 as f64;
        Some(o0 + self.intercept? + x * (self.period_ns + self.slope))
    }

    /// Notes that scans up to `newest_index` (`scans` of them in this read) had
    /// arrived by `arrival_ns`.
    pub fn observe(&mut self, newest_index: u64, scans: usize, arrival_ns: u64) {
        if self.origin.is_none() {
            self.origin = Some((newest_index, arrival_ns as f64));
            self.window_start = newest_index;
        }
        let offset = self.offset(newest_index, arrival_ns);
        let r = self.residual(newest_index, offset);
        match self.intercept {
            None => self.intercept = Some(r),
            Some(a) if r < a => {
                self.intercept = Some(r);
                self.reanchors += 1;
            }
            Some(a) => {
                let delay = r - a;
                self.max_delay_ns = self.max_delay_ns.max(delay as u64);
                let periods = delay / self.period_ns;
                if periods > 1.0 {
                    // Every scan of this read that is more than a period old came late.
                    self.late_scans += (periods.floor() as u64).min(scans as u64);
                }
            }
        }
        match self.current {
            Some((_, best)) if best <= offset => {}
            _ => self.current = Some((newest_index, offset)),
        }
        if newest_index.saturating_sub(self.window_start) >= self.window {
            self.close_window();
            self.window_start = newest_index;
        }
    }

    fn close_window(&mut self) {
        let Some((index, offset)) = self.current.take() else {
            return;
        };
        let x = (index - self.origin.map_or(index, |o| o.0)) as f64;
        self.n += 1.0;
        self.sx += x;
        self.sy += offset;
        self.sxx += x * x;
        self.sxy += x * offset;
        self.recent.push_back((index, offset));
        if self.recent.len() > RECENT_WINDOWS {
            self.recent.pop_front();
        }
        if self.n >= MIN_WINDOWS_FOR_RATE as f64 {
            let denom = self.n * self.sxx - self.sx * self.sx;
            if denom > 0.0 {
                let slope = (self.n * self.sxy - self.sx * self.sy) / denom;
                self.measured_drift_ppm = slope / self.period_ns * 1e6;
                if self.measured_drift_ppm.abs() <= MAX_BELIEVED_DRIFT_PPM {
                    self.slope = slope;
                }
            }
        }
        // The lowest recent window minimum under the current rate; it may move the
        // stamps later (a drifting clock, or an early minimum that aged out).
        let best = self
            .recent
            .iter()
            .map(|&(i, o)| self.residual(i, o))
            .fold(f64::INFINITY, f64::min);
        if best.is_finite() {
            if self.intercept.is_some_and(|a| (a - best).abs() > 1_000.0) {
                self.reanchors += 1;
            }
            self.intercept = Some(best);
        }
    }

    /// The sample time of scan `index` (CLOCK_MONOTONIC ns). Stamps never go
    /// backwards for increasing indices, even across a re-anchoring.
    pub fn stamp(&mut self, index: u64) -> u64 {
        let t = self.predict(index).unwrap_or(0.0).max(0.0) as u64;
        let t = match self.last_stamp {
            Some(last) if t <= last => last + 1,
            _ => t,
        };
        self.last_stamp = Some(t);
        t
    }

    /// Board clock rate against CLOCK_MONOTONIC, parts per million (positive: the
    /// board's scans are further apart than nominal); 0 until measured.
    pub fn drift_ppm(&self) -> f64 {
        self.measured_drift_ppm
    }

    /// Scan period in use (ns): nominal plus the believed drift.
    pub fn period_ns(&self) -> f64 {
        self.period_ns + self.slope
    }

    pub fn reanchors(&self) -> u64 {
        self.reanchors
    }

    /// Scans read more than one period after they were sampled.
    pub fn late_scans(&self) -> u64 {
        self.late_scans
    }

    /// Longest delay between a scan's stamp and its arrival (ns).
    pub fn max_delay_ns(&self) -> u64 {
        self.max_delay_ns
    }
}

#[cfg(test)]
#[allow(clippy::expect_used, clippy::unwrap_used)]
mod tests {
    use super::*;

    const P: u64 = 100_000;

    #[test]
    fn stamps_follow_the_scan_clock_not_the_read_time() {
        let mut c = ScanClock::new(P, 10_000);
        let start = 1_000_000_000;
        c.observe(0, 1, start + 3_000);
        // A stalled reader gets scans 1..=2000 only 200 ms later, in one read.
        c.observe(2000, 2000, start + 2000 * P + 200_000_000);
        assert_eq!(c.stamp(0), start + 3_000);
        assert_eq!(c.stamp(1000), start + 3_000 + 1000 * P);
        assert_eq!(c.stamp(2000), start + 3_000 + 2000 * P);
        assert!(c.late_scans() >= 1999, "late: {}", c.late_scans());
        assert!(c.max_delay_ns() >= 199_000_000);
    }

    #[test]
    fn an_earlier_arrival_moves_the_anchor_back() {
        let mut c = ScanClock::new(P, 10_000);
        c.observe(0, 1, 1_000_050_000); // first read 50 µs late
        c.observe(10, 10, 1_000_000_000 + 10 * P + 2_000); // this one only 2 µs
        assert_eq!(c.reanchors(), 1);
        assert_eq!(c.stamp(10), 1_000_000_000 + 10 * P + 2_000);
    }

    #[test]
    fn a_drifting_board_clock_is_measured_and_followed() {
        // The board's period is 100 µs + 50 ppm, with a delivery delay between 2
        // and 40 µs and a stall now and then.
        let true_period = P as f64 * (1.0 + 50e-6);
        let mut c = ScanClock::new(P, 10_000);
        let start = 5_000_000_000.0;
        let mut worst_error = 0.0f64;
        for i in 0..200_000u64 {
            let jitter = 2_000.0 + ((i * 7919) % 38) as f64 * 1_000.0;
            let stall = if i % 25_000 == 1_000 { 150e6 } else { 0.0 };
            let sampled = start + i as f64 * true_period;
            c.observe(i, 1, (sampled + jitter + stall) as u64);
            if i > 50_000 {
                let err = c.stamp(i) as f64 - sampled;
                worst_error = worst_error.max(err.abs());
            }
        }
        assert!(
            (c.drift_ppm() - 50.0).abs() < 1.0,
            "drift {}",
            c.drift_ppm()
        );
        // Without following the drift the error would reach 50 ppm × 20 s = 1 ms.
        assert!(worst_error < 50_000.0, "worst stamp error {worst_error} ns");
    }

    #[test]
    fn windows_of_late_deliveries_do_not_tilt_the_clock() {
        // An exact board clock; every other second the reader never gets a scan
        // sooner than 80 µs after it was taken (a busy core), otherwise 2 µs.
        let mut c = ScanClock::new(P, 10_000);
        let start = 7_000_000_000u64;
        let mut worst = 0i64;
        for i in 0..300_000u64 {
            let floor = if (i / 10_000) % 2 == 1 { 80_000 } else { 2_000 };
            let delay = floor + (i * 7919) % 20_000;
            c.observe(i, 1, start + i * P + delay);
            if i > 20_000 {
                worst = worst.max((c.stamp(i) as i64 - (start + i * P) as i64).abs());
            }
        }
        assert!(c.drift_ppm().abs() < 5.0, "drift {}", c.drift_ppm());
        assert!(worst < 10_000, "worst stamp error {worst} ns");
    }

    #[test]
    fn stamps_never_go_backwards() {
        let mut c = ScanClock::new(P, 100);
        let mut last = 0;
        for i in 0..10_000u64 {
            let delay = if i % 37 == 0 { 1_000 } else { 30_000 };
            c.observe(i, 1, 1_000_000 + i * P + delay);
            let s = c.stamp(i);
            assert!(s > last || i == 0, "scan {i}: {s} after {last}");
            last = s;
        }
    }
}
