//! How fast a recording grows, for the disk-space check before a run: an
//! estimate from the configuration, calibrated on measured files, erring
//! towards more (a run refused that would have fitted costs a flag; one that
//! fills the disk loses its end).
//!
//! Measured on the 2-core CI VM, 60 s closed-loop runs at 10 kHz with the robot
//! stage, CDR samples, zstd: config/model.toml 117 kB/s with 2 channels and
//! 157 kB/s with 4 and with 8 (its extra channels are a zero input and copies,
//! which compress); config/sim.toml 103 kB/s (370 MB/h) with 2. A sample of
//! amplifier noise as f32 does not compress below about 3 bytes, so the
//! estimate takes 4 bytes a value (5 in JSON: 445 against 370 MB/h measured)
//! and 40 kB/s for every other topic (events, robot, oscillators, health).
//!
//! The converter's codes (the default encoding) take at most 2 bytes a value
//! for a converter of up to 16 bits before compression, which the estimate
//! takes. Measured the same way with codes: config/model.toml 59 kB/s, config/sim.toml
//! 68 kB/s (2 channels), against the estimate's 80.

use crate::SampleEncoding;

/// Bytes a second every topic but the samples adds (measured: 37 kB/s on
/// config/model.toml, 2 channels).
const OTHER_TOPICS_BYTES_PER_S: f64 = 40_000.0;

/// Estimated bytes a second of a recording of `channels` channels at
/// `sample_rate_hz`.
pub fn estimated_bytes_per_second(
    sample_rate_hz: f64,
    channels: usize,
    encoding: SampleEncoding,
) -> f64 {
    let per_value = match encoding {
        SampleEncoding::Codes => 2.0,
        SampleEncoding::Cdr => 4.0,
        SampleEncoding::Json => 5.0,
    };
    sample_rate_hz.max(0.0) * channels as f64 * per_value + OTHER_TOPICS_BYTES_PER_S
}

/// Free bytes for an unprivileged writer on the filesystem holding `dir`
/// (statvfs: available blocks × fragment size).
pub fn free_bytes(dir: &std::path::Path) -> std::io::Result<u64> {
    use std::os::unix::ffi::OsStrExt as _;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes())
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
    // SAFETY: statvfs writes into the zeroed struct we own; `c` is a valid C string.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(c.as_ptr(), &mut st) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(st.f_bavail as u64 * st.f_frsize as u64)
}

/// How long `free_bytes` last at `bytes_per_s` (s); `None` when nothing is
/// being written.
pub fn time_left_s(free_bytes: u64, bytes_per_s: f64) -> Option<f64> {
    (bytes_per_s > 0.0 && bytes_per_s.is_finite()).then(|| free_bytes as f64 / bytes_per_s)
}

/// Whether `free_bytes` hold a run of `duration_s` at `bytes_per_s`: the bytes
/// it needs when they do not.
pub fn shortfall(free_bytes: u64, bytes_per_s: f64, duration_s: f64) -> Option<u64> {
    let needed = (bytes_per_s * duration_s).ceil();
    (needed > free_bytes as f64).then_some(needed as u64)
}

#[cfg(test)]
#[allow(clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn the_estimate_is_at_least_what_was_measured() {
        // (rate, channels, measured bytes a second), CDR.
        for (rate, channels, measured) in [
            (10_000.0, 2, 117_000.0),
            (10_000.0, 4, 157_000.0),
            (10_000.0, 8, 157_000.0),
            (10_000.0, 2, 103_000.0),
        ] {
            let e = estimated_bytes_per_second(rate, channels, SampleEncoding::Cdr);
            assert!(e >= measured, "{channels} channels: {e} < {measured}");
        }
        // The measured two-channel runs are within 5 % of it: not a blind ceiling.
        let two = estimated_bytes_per_second(10_000.0, 2, SampleEncoding::Cdr);
        assert!(two <= 117_000.0 * 1.05, "{two}");
        let json = estimated_bytes_per_second(10_000.0, 2, SampleEncoding::Json);
        assert!(json > two && json >= 445e6 / 3600.0, "{json}");
        // Codes: at least the measured 59 and 68 kB/s, below the f32 estimate.
        let codes = estimated_bytes_per_second(10_000.0, 2, SampleEncoding::Codes);
        assert!(codes >= 68_000.0 && codes < two, "{codes}");
    }

    #[test]
    fn free_space_is_read_and_lasts_free_over_rate() {
        let dir = tempfile::tempdir().expect("tempdir");
        assert!(free_bytes(dir.path()).expect("statvfs") > 0);
        assert!(free_bytes(&dir.path().join("missing")).is_err());
        assert_eq!(time_left_s(3_600_000, 1000.0), Some(3600.0));
        assert_eq!(time_left_s(5, 0.0), None);
    }

    #[test]
    fn a_run_that_does_not_fit_names_what_it_needs() {
        assert_eq!(shortfall(1_000, 100.0, 10.0), None);
        assert_eq!(shortfall(999, 100.0, 10.0), Some(1_000));
        // An hour at 120 kB/s needs 432 MB.
        assert_eq!(shortfall(400_000_000, 120_000.0, 3600.0), Some(432_000_000));
    }
}
