//! The window stage's algorithm: z-scores every channel (the [`Normaliser`]'s
//! calibration first, nothing emitted meanwhile) and cuts analysis windows from
//! one channel ([`Windower`]). The live `hybrot-window` stage pushes its samples
//! through [`FrontEnd::push_sample`]; offline training and evaluation run whole
//! recordings through [`FrontEnd::replay`], which is the same call in a loop.

use crate::window::MAX_WINDOW_LEN;
use crate::{AlgoError, Normaliser, WindowInfo, Windower};

/// What the window stage does, as numbers: the configuration's `[window]`
/// resolves to this (its ranges are [`Self::validate`]'s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrontEndSettings {
    /// The pipeline's rate.
    pub sample_rate_hz: f64,
    /// The pipeline's channels.
    pub channels: usize,
    /// Samples the normaliser calibrates over before anything is emitted.
    pub calibration_samples: u64,
    pub window_samples: usize,
    /// Samples between the starts of consecutive windows.
    pub hop_samples: usize,
    /// Index of the channel that is windowed (the extracellular electrode).
    pub window_channel: usize,
}

impl FrontEndSettings {
    /// Every field's range, the one place it is written; a refusal names the
    /// field (two, `a/b`, for a rule between them).
    pub fn validate(&self) -> Result<(), AlgoError> {
        if self.window_channel >= self.channels {
            return Err(AlgoError::invalid(
                "window_channel",
                format!(
                    "channel {} does not exist ({} channels)",
                    self.window_channel, self.channels
                ),
            ));
        }
        if self.calibration_samples == 0 {
            return Err(AlgoError::invalid(
                "calibration_samples",
                "0: expected at least one sample",
            ));
        }
        if self.window_samples < 2 {
            return Err(AlgoError::invalid(
                "window_samples",
                format!("{}: expected at least 2 samples", self.window_samples),
            ));
        }
        if self.window_samples > MAX_WINDOW_LEN {
            return Err(AlgoError::invalid(
                "window_samples",
                format!(
                    "{}: expected at most {MAX_WINDOW_LEN} samples",
                    self.window_samples
                ),
            ));
        }
        if self.hop_samples == 0 {
            return Err(AlgoError::invalid(
                "hop_samples",
                "0: expected at least 1 sample",
            ));
        }
        if self.hop_samples > self.window_samples {
            return Err(AlgoError::invalid(
                "hop_samples/window_samples",
                format!(
                    "a hop of {} samples: expected at most window_samples = {} (a longer hop \
                     would skip samples)",
                    self.hop_samples, self.window_samples
                ),
            ));
        }
        Ok(())
    }
}

/// Windows in arrival order, stored flat.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WindowSet {
    pub window_len: usize,
    /// `len() × window_len` centred samples.
    pub values: Vec<f32>,
    /// The sample each window's maximum came from (the time its label speaks for).
    pub peak_samples: Vec<u64>,
    /// The newest sample of each window (when the live stage could publish it).
    pub end_samples: Vec<u64>,
}

impl WindowSet {
    pub fn len(&self) -> usize {
        self.peak_samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.peak_samples.is_empty()
    }

    pub fn window(&self, i: usize) -> &[f32] {
        &self.values[i * self.window_len..(i + 1) * self.window_len]
    }

    /// The window's maximum, which centring put at `len / 2`.
    pub fn peak_value(&self, i: usize) -> f32 {
        self.window(i)[self.window_len / 2]
    }
}

/// Normalised samples and windows of a whole recording.
#[derive(Debug, Clone, Default)]
pub struct Replayed {
    /// Sample index of each normalised sample (calibration samples are not emitted).
    pub samples: Vec<u64>,
    /// `z[channel][i]` for `samples[i]`.
    pub z: Vec<Vec<f32>>,
    pub windows: WindowSet,
}

/// The window stage's algorithm in one struct.
#[derive(Debug, Clone)]
pub struct FrontEnd {
    settings: FrontEndSettings,
    normaliser: Normaliser,
    windower: Windower,
}

impl FrontEnd {
    pub fn new(settings: FrontEndSettings) -> Result<Self, AlgoError> {
        settings.validate()?;
        Ok(Self {
            settings,
            normaliser: Normaliser::new(settings.channels, settings.calibration_samples)?,
            windower: Windower::new(settings.window_samples, settings.hop_samples)?,
        })
    }

    pub fn settings(&self) -> &FrontEndSettings {
        &self.settings
    }

    /// One raw sample of every channel (`x`), index `index`: its z-scores go to
    /// `z` and, when a window completes, the window to `window` (of the
    /// configured length). `None` while the normaliser calibrates (nothing is
    /// emitted), else whether a window completed. The live stage and
    /// [`FrontEnd::replay`] both call exactly this.
    pub fn push_sample(
        &mut self,
        index: u64,
        x: &[f32],
        z: &mut [f32],
        window: &mut [f32],
    ) -> Option<Option<WindowInfo>> {
        if !self.normaliser.push(x, z) {
            return None;
        }
        Some(
            self.windower
                .push(index, z[self.settings.window_channel], window),
        )
    }

    /// The normaliser's calibration, once complete (saved for a restart).
    pub fn calibration(&self) -> Option<crate::normalise::Calibration> {
        self.normaliser.calibration()
    }

    /// Takes over a calibration [`FrontEnd::calibration`] gave.
    pub fn restore_calibration(&mut self, calibration: &crate::normalise::Calibration) -> bool {
        self.normaliser.restore_calibration(calibration)
    }

    /// Mean and standard deviation of channel `c` (after calibration).
    pub fn channel_stats(&self, c: usize) -> (f64, f64) {
        (self.normaliser.mean(c), self.normaliser.std_dev(c))
    }

    /// Runs a recording through the front end. `channels[c][i]` is the raw value of
    /// channel `c` at `sample_index[i]`; gaps in the indices restart the window, as
    /// they do live.
    pub fn replay(
        mut self,
        sample_index: &[u64],
        channels: &[Vec<f32>],
    ) -> Result<Replayed, AlgoError> {
        let n_ch = self.settings.channels;
        if channels.len() != n_ch || channels.iter().any(|c| c.len() != sample_index.len()) {
            return Err(AlgoError::invalid(
                "channels",
                format!(
                    "replay needs {n_ch} channels of {} samples each",
                    sample_index.len()
                ),
            ));
        }
        let len = self.settings.window_samples;
        let mut out = Replayed {
            z: vec![Vec::with_capacity(sample_index.len()); n_ch],
            windows: WindowSet {
                window_len: len,
                ..WindowSet::default()
            },
            ..Replayed::default()
        };
        let mut x = vec![0.0f32; n_ch];
        let mut z = vec![0.0f32; n_ch];
        let mut window = vec![0.0f32; len];
        for (i, &index) in sample_index.iter().enumerate() {
            for (xc, column) in x.iter_mut().zip(channels) {
                *xc = column[i];
            }
            let Some(completed) = self.push_sample(index, &x, &mut z, &mut window) else {
                continue;
            };
            out.samples.push(index);
            for (column, &zc) in out.z.iter_mut().zip(&z) {
                column.push(zc);
            }
            if let Some(info) = completed {
                out.windows.values.extend_from_slice(&window);
                out.windows.peak_samples.push(info.peak_sample);
                out.windows.end_samples.push(index);
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn settings() -> FrontEndSettings {
        FrontEndSettings {
            sample_rate_hz: 10_000.0,
            channels: 2,
            calibration_samples: 100,
            window_samples: 20,
            hop_samples: 10,
            window_channel: 0,
        }
    }

    #[test]
    fn validate_names_the_field_out_of_range_and_new_refuses_the_same() {
        let named = |s: FrontEndSettings| match s.validate() {
            Err(AlgoError::InvalidParameter { name, .. }) => name,
            Ok(()) => "accepted",
        };
        let d = settings();
        let cases = [
            (d, "accepted"),
            (
                FrontEndSettings {
                    window_channel: 2,
                    ..d
                },
                "window_channel",
            ),
            (
                FrontEndSettings {
                    calibration_samples: 0,
                    ..d
                },
                "calibration_samples",
            ),
            (
                FrontEndSettings {
                    window_samples: 1,
                    hop_samples: 1,
                    ..d
                },
                "window_samples",
            ),
            (
                FrontEndSettings {
                    window_samples: MAX_WINDOW_LEN + 1,
                    ..d
                },
                "window_samples",
            ),
            (
                FrontEndSettings {
                    hop_samples: 0,
                    ..d
                },
                "hop_samples",
            ),
            (
                FrontEndSettings {
                    hop_samples: 21,
                    ..d
                },
                "hop_samples/window_samples",
            ),
            (
                FrontEndSettings {
                    hop_samples: 20,
                    ..d
                },
                "accepted",
            ),
        ];
        for (s, expected) in cases {
            assert_eq!(named(s), expected, "{s:?}");
            assert_eq!(FrontEnd::new(s).is_ok(), expected == "accepted", "{s:?}");
        }
    }

    fn signal(n: usize) -> (Vec<u64>, Vec<Vec<f32>>) {
        let idx: Vec<u64> = (0..n as u64).collect();
        let a: Vec<f32> = (0..n).map(|i| ((i * 7919) % 13) as f32 / 13.0).collect();
        let b: Vec<f32> = (0..n).map(|i| ((i * 104_729) % 11) as f32 / 11.0).collect();
        (idx, vec![a, b])
    }

    #[test]
    #[allow(clippy::needless_range_loop)] // `i` is also the sample index
    fn replay_matches_the_algorithms_used_one_by_one() {
        let (idx, ch) = signal(400);
        let r = FrontEnd::new(settings())
            .unwrap()
            .replay(&idx, &ch)
            .unwrap();
        let mut norm = Normaliser::new(2, 100).unwrap();
        let mut win = Windower::new(20, 10).unwrap();
        let (mut z, mut w) = ([0.0f32; 2], [0.0f32; 20]);
        let mut windows = 0;
        let mut emitted = 0;
        for i in 0..400 {
            if norm.push(&[ch[0][i], ch[1][i]], &mut z) {
                assert_eq!(r.z[0][emitted], z[0]);
                assert_eq!(r.z[1][emitted], z[1]);
                assert_eq!(r.samples[emitted], i as u64);
                emitted += 1;
                if let Some(info) = win.push(i as u64, z[0], &mut w) {
                    assert_eq!(r.windows.window(windows), &w);
                    assert_eq!(r.windows.peak_samples[windows], info.peak_sample);
                    assert_eq!(r.windows.end_samples[windows], i as u64);
                    windows += 1;
                }
            }
        }
        assert_eq!(emitted, 300);
        assert_eq!(r.windows.len(), windows);
        assert_eq!(windows, (300 - 20) / 10 + 1);
    }

    #[test]
    fn replay_rejects_ragged_input_and_bad_channel() {
        let (idx, mut ch) = signal(50);
        ch[1].pop();
        assert!(FrontEnd::new(settings())
            .unwrap()
            .replay(&idx, &ch)
            .is_err());
        let bad = FrontEndSettings {
            window_channel: 2,
            ..settings()
        };
        assert!(FrontEnd::new(bad).is_err());
    }
}
