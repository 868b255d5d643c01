//! A square wave defined on sample indices, exact over arbitrarily long runs (used for
//! the DAQ pass-through latency test: 100 Hz, 50 % duty at 10 kHz).

use hybrot_algo::AlgoError;

/// Rates are held as integer micro-hertz so that the phase of sample `i` is computed
/// exactly from `i·frequency mod rate` and never accumulates rounding drift.
const SCALE: f64 = 1e6;

/// The loopback test's wave, and the keys of the configuration's
/// `[acquire.square]` (beside the card's wiring, `output_channel` and
/// `wired_input`): deserialized straight into this struct, checked by
/// [`Self::validate`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SquareParams {
    pub frequency_hz: f64,
    /// Fraction of each period at `high_v`.
    pub duty: f64,
    pub low_v: f32,
    pub high_v: f32,
}

impl Default for SquareParams {
    /// 100 Hz, 50 % duty, 0 → 1 V.
    fn default() -> Self {
        Self {
            frequency_hz: 100.0,
            duty: 0.5,
            low_v: 0.0,
            high_v: 1.0,
        }
    }
}

impl SquareParams {
    /// A wave the loopback can time at `sample_rate_hz`: a frequency in (0,
    /// rate / 2] (two samples a period at least), a duty in (0, 1) and two
    /// distinct finite levels (both edges occur).
    pub fn validate(&self, sample_rate_hz: f64) -> Result<(), AlgoError> {
        let nyquist = sample_rate_hz / 2.0;
        if !(self.frequency_hz.is_finite()
            && self.frequency_hz > 0.0
            && self.frequency_hz <= nyquist)
        {
            return Err(AlgoError::invalid(
                "frequency_hz",
                format!(
                    "{} is outside (0, {nyquist}] Hz (half the sample rate)",
                    self.frequency_hz
                ),
            ));
        }
        if !(self.duty > 0.0 && self.duty < 1.0) {
            return Err(AlgoError::invalid(
                "duty",
                format!("{} is outside (0, 1)", self.duty),
            ));
        }
        for (name, v) in [("low_v", self.low_v), ("high_v", self.high_v)] {
            if !v.is_finite() {
                return Err(AlgoError::invalid(name, format!("{v} is not finite")));
            }
        }
        if self.low_v == self.high_v {
            return Err(AlgoError::invalid(
                "high_v/low_v",
                format!("both levels are {} V: the wave has no edge", self.high_v),
            ));
        }
        Ok(())
    }

    /// The wave at `sample_rate_hz`.
    pub fn wave(&self, sample_rate_hz: f64) -> Result<SquareWave, AlgoError> {
        self.validate(sample_rate_hz)?;
        SquareWave::new(
            sample_rate_hz,
            self.frequency_hz,
            self.duty,
            self.low_v,
            self.high_v,
        )
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SquareWave {
    rate_uhz: u128,
    freq_uhz: u128,
    duty: f64,
    low_v: f32,
    high_v: f32,
}

impl SquareWave {
    /// `sample_rate_hz` in (0, 1e9], `frequency_hz` in (0, rate] (both resolved to
    /// 1 µHz), `duty` in [0, 1], finite levels.
    pub fn new(
        sample_rate_hz: f64,
        frequency_hz: f64,
        duty: f64,
        low_v: f32,
        high_v: f32,
    ) -> Result<Self, AlgoError> {
        if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0 && sample_rate_hz <= 1e9) {
            return Err(AlgoError::invalid(
                "sample_rate_hz",
                format!("{sample_rate_hz} is outside (0, 1e9]"),
            ));
        }
        let rate_uhz = (sample_rate_hz * SCALE).round() as u128;
        let freq_ok =
            frequency_hz.is_finite() && frequency_hz > 0.0 && frequency_hz <= sample_rate_hz;
        let freq_uhz = if freq_ok {
            (frequency_hz * SCALE).round() as u128
        } else {
            0
        };
        if freq_uhz == 0 {
            return Err(AlgoError::invalid(
                "frequency_hz",
                format!("{frequency_hz} is outside [1e-6, sample_rate_hz]"),
            ));
        }
        if !(0.0..=1.0).contains(&duty) {
            return Err(AlgoError::invalid(
                "duty",
                format!("{duty} is outside [0, 1]"),
            ));
        }
        if !(low_v.is_finite() && high_v.is_finite()) {
            return Err(AlgoError::invalid("low_v/high_v", "levels must be finite"));
        }
        Ok(Self {
            rate_uhz,
            freq_uhz,
            duty,
            low_v,
            high_v,
        })
    }

    /// `high_v` when `(i mod period) < duty·period`, else `low_v`.
    pub fn value(&self, sample_index: u64) -> f32 {
        // (i mod P) < duty·P  with P = rate/f   ⇔   (i·f mod rate) < duty·rate.
        let phase = (u128::from(sample_index) * self.freq_uhz) % self.rate_uhz;
        if (phase as f64) < self.duty * self.rate_uhz as f64 {
            self.high_v
        } else {
            self.low_v
        }
    }

    /// Period in samples (may be fractional).
    pub fn period_samples(&self) -> f64 {
        self.rate_uhz as f64 / self.freq_uhz as f64
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn hundred_hz_at_ten_khz_is_fifty_high_fifty_low() {
        let w = SquareWave::new(10_000.0, 100.0, 0.5, 0.0, 1.0).unwrap();
        assert_eq!(w.period_samples(), 100.0);
        for i in 0..1000u64 {
            let expect = if i % 100 < 50 { 1.0 } else { 0.0 };
            assert_eq!(w.value(i), expect, "sample {i}");
        }
        // No drift after a day of samples.
        let day = 10_000u64 * 86_400;
        assert_eq!(w.value(day + 49), 1.0);
        assert_eq!(w.value(day + 50), 0.0);
    }

    #[test]
    fn fractional_period_keeps_exact_average_duty() {
        // 3 Hz at 10 kHz: period 3333.33 samples.
        let w = SquareWave::new(10_000.0, 3.0, 0.25, -1.0, 1.0).unwrap();
        let n = 30_000u64; // exactly 9 periods
        let high = (0..n).filter(|&i| w.value(i) == 1.0).count();
        assert_eq!(high, 7_500);
        assert!((w.period_samples() - 10_000.0 / 3.0).abs() < 1e-9);
    }

    #[test]
    fn duty_extremes() {
        let lo = SquareWave::new(1000.0, 10.0, 0.0, 0.0, 1.0).unwrap();
        assert!((0..500).all(|i| lo.value(i) == 0.0));
        let hi = SquareWave::new(1000.0, 10.0, 1.0, 0.0, 1.0).unwrap();
        assert!((0..500).all(|i| hi.value(i) == 1.0));
    }

    #[test]
    fn rejects_bad_parameters() {
        assert!(SquareWave::new(0.0, 1.0, 0.5, 0.0, 1.0).is_err());
        assert!(SquareWave::new(1000.0, 0.0, 0.5, 0.0, 1.0).is_err());
        assert!(SquareWave::new(1000.0, 2000.0, 0.5, 0.0, 1.0).is_err());
        assert!(SquareWave::new(1000.0, 10.0, 1.5, 0.0, 1.0).is_err());
        assert!(SquareWave::new(1000.0, 10.0, 0.5, f32::NAN, 1.0).is_err());
        assert!(SquareWave::new(1000.0, f64::NAN, 0.5, 0.0, 1.0).is_err());
    }
}
