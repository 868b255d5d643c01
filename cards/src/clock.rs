//! The time of a hardware scan, derived from the board's scan clock.
//!
//! A streaming board numbers its scans; scan `i` was sampled at `start + i × period`
//! of the board's clock. Software only sees when a scan *arrived* (CLOCK_MONOTONIC
//! after the read returned), which is the sample time plus a delivery delay that is
//! usually a few µs and, after a stall of the reader, anything up to the buffer's
//! length. [`ScanClock`] stamps each scan with its sample time instead:
//!
//! - The anchor is the lowest-delay observation seen: an arrival earlier than the
//!   time the clock would give means the anchor was late, so it moves to that arrival
//!   at once. Stamps are therefore the sample time plus the smallest delivery delay
//!   observed (not knowable from software; a few µs on this machine's stand-in).
//! - Every `window` scans the lowest-delay observation of that window is compared
//!   with the first window's, which measures the board clock's rate against
//!   CLOCK_MONOTONIC ([`ScanClock::drift_ppm`]); the clock then re-anchors on it and
//!   uses the measured rate, so a drifting board clock does not accumulate an error.
//! - A scan read more than one period after its stamp counts as late
//!   ([`ScanClock::late_scans`]); it keeps the stamp of when it was sampled.
//!
//! Pure code: arrival times are passed in.

/// Scan index ↔ CLOCK_MONOTONIC time of one stream.
#[derive(Debug, Clone)]
pub struct ScanClock {
    nominal_period_ns: f64,
    period_ns: f64,
    window: u64,
    anchor: Option<Observation>,
    /// The first window's best observation: the baseline of the drift.
    baseline: Option<Observation>,
    window_start: u64,
    window_best: Option<(Observation, f64)>,
    drift_ppm: f64,
    reanchors: u64,
    late_scans: u64,
    last_stamp: Option<u64>,
    max_delay_ns: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Observation {
    index: u64,
    t_ns: f64,
}

/// Measured rates further than this from the nominal one are not believed (the
/// board would be running at another rate than it accepted): the clock keeps the
/// nominal rate and reports the drift.
const MAX_BELIEVED_DRIFT_PPM: f64 = 1000.0;

impl ScanClock {
    /// `period_ns`: the scan period the board accepted; `window_scans`: how often
    /// the rate is re-measured (e.g. one second of scans).
    pub fn new(period_ns: u64, window_scans: u64) -> Self {
        let p = period_ns.max(1) as f64;
        Self {
            nominal_period_ns: p,
            period_ns: p,
            window: window_scans.max(1),
            anchor: None,
            baseline: None,
            window_start: 0,
            window_best: None,
            drift_ppm: 0.0,
            reanchors: 0,
            late_scans: 0,
            last_stamp: None,
            max_delay_ns: 0,
        }
    }

    fn predict(&self, index: u64) -> Option<f64> {
        self.anchor
            .map(|a| a.t_ns + (index as f64 - a.index as f64) * self.period_ns)
    }

    /// Notes that scans up to `newest_index` (and `scans` of them in this read) had
    /// arrived by `arrival_ns`.
    pub fn observe(&mut self, newest_index: u64, scans: usize, arrival_ns: u64) {
        let arrival = arrival_ns as f64;
        let obs = Observation {
            index: newest_index,
            t_ns: arrival,
        };
        let Some(predicted) = self.predict(newest_index) else {
            self.anchor = Some(obs);
            self.window_start = newest_index;
            self.window_best = Some((obs, 0.0));
            return;
        };
        let delay = arrival - predicted;
        if delay < 0.0 {
            self.anchor = Some(obs);
            self.reanchors += 1;
        }
        let delay = delay.max(0.0);
        self.max_delay_ns = self.max_delay_ns.max(delay as u64);
        // Every scan of this read that is more than a period old arrived late.
        let late_limit = delay / self.period_ns;
        if late_limit > 1.0 {
            self.late_scans += (late_limit.floor() as u64).min(scans as u64);
        }
        match self.window_best {
            Some((_, best)) if best <= delay => {}
            _ => self.window_best = Some((obs, delay)),
        }
        if newest_index.saturating_sub(self.window_start) >= self.window {
            self.close_window();
            self.window_start = newest_index;
        }
    }

    fn close_window(&mut self) {
        let Some((best, _)) = self.window_best.take() else {
            return;
        };
        match self.baseline {
            None => self.baseline = Some(best),
            Some(base) if best.index > base.index => {
                let measured = (best.t_ns - base.t_ns) / (best.index - base.index) as f64;
                self.drift_ppm = (measured / self.nominal_period_ns - 1.0) * 1e6;
                if self.drift_ppm.abs() <= MAX_BELIEVED_DRIFT_PPM {
                    self.period_ns = measured;
                }
                // Re-anchor on the best observation of the window just closed.
                if self.anchor != Some(best) {
                    self.anchor = Some(best);
                    self.reanchors += 1;
                }
            }
            Some(_) => {}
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
    /// board's scans are further apart than nominal).
    pub fn drift_ppm(&self) -> f64 {
        self.drift_ppm
    }

    /// Scan period in use (ns): the measured one once believed.
    pub fn period_ns(&self) -> f64 {
        self.period_ns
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
            if i > 30_000 {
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
