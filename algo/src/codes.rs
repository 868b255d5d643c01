//! A converter's codes and the volts they stand for.
//!
//! A card's converter delivers integer codes (0..=`max_code`); what the stages see
//! is each code converted to volts. [`CodeConversion`] is that conversion, with the
//! semantics of Comedi's `comedi_polynomial_t` (its soft calibration):
//! `volts = Σ coefficients[i] · (code − expansion_origin)^i`, evaluated in `f64` in
//! that order (as `comedi_to_physical` does), then rounded to `f32`. A plain range
//! is the polynomial of order 1. Every producer of samples (the Comedi card, the
//! simulated cards' virtual converter, an imported ABF file) converts through it,
//! and the recorder stores the code that gives back the same `f32` exactly
//! ([`CodeConversion::code_of`]), so a recording of codes is lossless with respect
//! to what the stages saw. Readers in other languages reproduce the value with the
//! same float64 operations and one rounding to float32.

use serde::{Deserialize, Serialize};

use crate::AlgoError;

/// Most coefficients a conversion has (Comedi's `COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS`).
pub const MAX_COEFFICIENTS: usize = 4;

/// Widest converter: 32-bit codes (Comedi's `lsampl_t`).
pub const MAX_CODE_BITS: u32 = 32;

/// Codes → volts for one channel (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CodeConversion {
    /// The largest code the converter delivers (Comedi's `maxdata`: 65535 for 16 bits).
    pub max_code: u32,
    /// The code the polynomial is expanded around.
    pub expansion_origin: f64,
    /// Coefficients of `(code − expansion_origin)^0, ^1, ...`; those past `order` are 0.
    pub coefficients: [f64; MAX_COEFFICIENTS],
    /// The polynomial's order (0..=3).
    pub order: u8,
}

impl CodeConversion {
    /// A linear converter: code 0 is `min_v`, each code `(max_v − min_v) / 2^bits`
    /// more (so a symmetric range has 0 V exactly at code `2^(bits−1)`, and the top
    /// code is one step below `max_v`, as on a bipolar board).
    pub fn linear_bits(bits: u32, min_v: f64, max_v: f64) -> Result<Self, AlgoError> {
        if !(1..=MAX_CODE_BITS).contains(&bits) {
            return Err(AlgoError::invalid(
                "conversion",
                format!("converter bits {bits}: expected 1..={MAX_CODE_BITS}"),
            ));
        }
        if !(min_v.is_finite() && max_v.is_finite() && max_v > min_v) {
            return Err(AlgoError::invalid(
                "conversion",
                format!(
                    "converter range [{min_v}, {max_v}]: expected finite limits, min below max"
                ),
            ));
        }
        let steps = (1u64 << bits) as f64;
        Self::new(
            ((1u64 << bits) - 1) as u32,
            0.0,
            &[min_v, (max_v - min_v) / steps],
        )
    }

    /// `comedi_to_phys`'s mapping of a range: code 0 is `min_v`, `max_code` is `max_v`.
    pub fn range(min_v: f64, max_v: f64, max_code: u32) -> Result<Self, AlgoError> {
        if !(min_v.is_finite() && max_v.is_finite() && max_v > min_v && max_code > 0) {
            return Err(AlgoError::invalid(
                "conversion",
                format!(
                    "converter range [{min_v}, {max_v}] with max code {max_code}: expected finite \
                 limits, min below max, and a max code above 0"
                ),
            ));
        }
        Self::new(
            max_code,
            0.0,
            &[min_v, (max_v - min_v) / f64::from(max_code)],
        )
    }

    /// A polynomial (Comedi's soft calibration), checked: 1 to 4 finite
    /// coefficients, a finite origin, and a polynomial that is not constant.
    pub fn new(
        max_code: u32,
        expansion_origin: f64,
        coefficients: &[f64],
    ) -> Result<Self, AlgoError> {
        let bad = |why: &str| {
            AlgoError::invalid(
                "conversion",
                format!(
                "code conversion (origin {expansion_origin}, coefficients {coefficients:?}): {why}"
            ),
            )
        };
        if coefficients.is_empty() || coefficients.len() > MAX_COEFFICIENTS {
            return Err(bad("expected 1 to 4 coefficients"));
        }
        if !expansion_origin.is_finite() || coefficients.iter().any(|c| !c.is_finite()) {
            return Err(bad("expected finite numbers"));
        }
        if coefficients.iter().skip(1).all(|&c| c == 0.0) {
            return Err(bad("a constant polynomial maps every code to one value"));
        }
        let mut c = [0.0; MAX_COEFFICIENTS];
        c[..coefficients.len()].copy_from_slice(coefficients);
        Ok(Self {
            max_code,
            expansion_origin,
            coefficients: c,
            order: (coefficients.len() - 1) as u8,
        })
    }

    /// Checks a conversion read from a file or a message (as [`CodeConversion::new`] does).
    pub fn validated(self) -> Result<Self, AlgoError> {
        let n = usize::from(self.order) + 1;
        if n > MAX_COEFFICIENTS {
            return Err(AlgoError::invalid(
                "conversion",
                format!("code conversion of order {}: expected 0..=3", self.order),
            ));
        }
        Self::new(
            self.max_code,
            self.expansion_origin,
            &self.coefficients[..n],
        )
    }

    /// Bits a code needs (16 for `max_code` 65535).
    pub fn bits(&self) -> u32 {
        32 - self.max_code.leading_zeros()
    }

    /// The value of `code`, in f64, before the rounding to f32.
    fn exact(&self, code: f64) -> f64 {
        let x = code - self.expansion_origin;
        let mut value = 0.0;
        let mut term = 1.0;
        for &c in &self.coefficients[..=usize::from(self.order).min(MAX_COEFFICIENTS - 1)] {
            value += c * term;
            term *= x;
        }
        value
    }

    /// The volts `code` stands for (rounded once, from f64 to f32).
    pub fn volts(&self, code: u32) -> f32 {
        self.exact(f64::from(code)) as f32
    }

    /// The code nearest to `volts` in 0..=max_code, as the converter would
    /// deliver it for that input (clipped at the ends of its range).
    pub fn nearest_code(&self, volts: f64) -> u32 {
        let guess = self.solve(volts);
        if guess.is_nan() {
            return 0;
        }
        let top = f64::from(self.max_code);
        let c = guess.round().clamp(0.0, top) as u32;
        // The rounded guess of a curved polynomial may be one off: take the
        // closer neighbour.
        let mut best = c;
        let mut best_err = (self.exact(f64::from(c)) - volts).abs();
        for d in [c.saturating_sub(1), c.saturating_add(1).min(self.max_code)] {
            let err = (self.exact(f64::from(d)) - volts).abs();
            if err < best_err {
                best = d;
                best_err = err;
            }
        }
        best
    }

    /// What a converter with this conversion reads for an input of `volts`: the
    /// nearest code's value.
    pub fn quantise(&self, volts: f32) -> f32 {
        self.volts(self.nearest_code(f64::from(volts)))
    }

    /// The code whose [`CodeConversion::volts`] is exactly `value` (bit for bit),
    /// or `None` when no code in 0..=max_code gives it (a value that did not come
    /// through this conversion).
    pub fn code_of(&self, value: f32) -> Option<u32> {
        if !value.is_finite() {
            return None;
        }
        let guess = self.solve(f64::from(value));
        if !guess.is_finite() {
            return None;
        }
        let top = f64::from(self.max_code);
        // Clamped, not refused: where the converter is finer than f32, the
        // value of code 0 may solve to a code a little below 0.
        let c = guess.round().clamp(0.0, top) as i64;
        for d in [0i64, -1, 1, -2, 2] {
            let code = c + d;
            if (0..=i64::from(self.max_code)).contains(&code) {
                let code = code as u32;
                if self.volts(code).to_bits() == value.to_bits() {
                    return Some(code);
                }
            }
        }
        None
    }

    /// The (real) code whose exact value is `volts`: the linear solution,
    /// refined by Newton's method for a curved polynomial.
    pub(crate) fn solve(&self, volts: f64) -> f64 {
        let slope = |x: f64| {
            let mut d = 0.0;
            let mut term = 1.0;
            for (i, &c) in self.coefficients[..=usize::from(self.order).min(MAX_COEFFICIENTS - 1)]
                .iter()
                .enumerate()
                .skip(1)
            {
                d += c * i as f64 * term;
                term *= x;
            }
            d
        };
        let c1 = self.coefficients[1];
        let mut x = if c1 != 0.0 {
            (volts - self.coefficients[0]) / c1
        } else {
            f64::from(self.max_code) / 2.0 - self.expansion_origin
        };
        if self.order > 1 {
            for _ in 0..8 {
                let d = slope(x);
                if d == 0.0 || !d.is_finite() {
                    break;
                }
                let step = (self.exact(x + self.expansion_origin) - volts) / d;
                x -= step;
                if step.abs() < 1e-6 {
                    break;
                }
            }
        }
        x + self.expansion_origin
    }
}

/// Most codes [`CodeFinder`] keeps a table for (16 bits: 256 kB of `f32`).
const TABLE_CODES: u32 = 1 << 16;

/// [`CodeConversion::code_of`] for every value of a recording: the same code
/// for every value (the same guess, the same neighbours tried in the same
/// order), checked against a table of each code's volts instead of evaluating
/// the polynomial per candidate. The recorder turns every sample back into its
/// code, so this is its largest per-sample cost (docs/performance.md, "Replay
/// speed"). Converters wider than 16 bits fall back to the conversion.
#[derive(Debug, Clone, PartialEq)]
pub struct CodeFinder {
    conversion: CodeConversion,
    /// `volts(code)` for every code, when there are at most [`TABLE_CODES`].
    volts: Vec<f32>,
}

impl CodeFinder {
    pub fn new(conversion: CodeConversion) -> Self {
        let volts = if conversion.max_code < TABLE_CODES {
            (0..=conversion.max_code)
                .map(|c| conversion.volts(c))
                .collect()
        } else {
            Vec::new()
        };
        Self { conversion, volts }
    }

    pub fn conversion(&self) -> &CodeConversion {
        &self.conversion
    }

    /// Exactly [`CodeConversion::code_of`].
    #[inline]
    pub fn code_of(&self, value: f32) -> Option<u32> {
        if self.volts.is_empty() {
            return self.conversion.code_of(value);
        }
        if !value.is_finite() {
            return None;
        }
        let guess = self.conversion.solve(f64::from(value));
        if !guess.is_finite() {
            return None;
        }
        // `code_of` rounds half away from zero and then clamps; clamped first,
        // the guess is >= 0, where adding 0.5 and truncating is that rounding
        // (and a guess outside the range lands on the same end code).
        let top = f64::from(self.conversion.max_code);
        let c = (guess.clamp(0.0, top) + 0.5) as i64;
        let bits = value.to_bits();
        for d in [0i64, -1, 1, -2, 2] {
            if let Some(&v) = usize::try_from(c + d).ok().and_then(|i| self.volts.get(i)) {
                if v.to_bits() == bits {
                    return Some((c + d) as u32);
                }
            }
        }
        None
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_bipolar_16_bit_converter_has_zero_at_the_middle_code() {
        let c = CodeConversion::linear_bits(16, -10.0, 10.0).unwrap();
        assert_eq!(c.max_code, 65535);
        assert_eq!(c.bits(), 16);
        assert_eq!(c.volts(0), -10.0);
        assert_eq!(c.volts(32768), 0.0);
        assert_eq!(c.volts(65535), (10.0 - 20.0 / 65536.0) as f32);
        assert_eq!(c.nearest_code(0.0), 32768);
        // Clipped at both ends, as the board would.
        assert_eq!(c.nearest_code(-50.0), 0);
        assert_eq!(c.nearest_code(50.0), 65535);
        assert_eq!(c.quantise(0.1), c.volts(c.nearest_code(0.1)));
        assert!((c.quantise(0.1) - 0.1).abs() <= 10.0 / 65536.0);
    }

    #[test]
    fn comedi_ranges_map_the_ends_to_code_0_and_maxdata() {
        let c = CodeConversion::range(-5.0, 5.0, 4095).unwrap();
        assert_eq!(c.volts(0), -5.0);
        assert_eq!(c.volts(4095), 5.0);
        assert_eq!(c.bits(), 12);
    }

    #[test]
    fn values_that_no_code_gives_have_no_code() {
        let c = CodeConversion::linear_bits(16, -10.0, 10.0).unwrap();
        assert_eq!(c.code_of(0.1), None);
        assert_eq!(c.code_of(f32::NAN), None);
        assert_eq!(c.code_of(f32::INFINITY), None);
        assert_eq!(c.code_of(11.0), None);
        assert_eq!(c.code_of(-10.5), None);
        assert_eq!(c.code_of(c.volts(123)), Some(123));
    }

    #[test]
    fn bad_conversions_are_refused() {
        assert!(CodeConversion::linear_bits(0, -1.0, 1.0).is_err());
        assert!(CodeConversion::linear_bits(33, -1.0, 1.0).is_err());
        assert!(CodeConversion::linear_bits(16, 1.0, 1.0).is_err());
        assert!(CodeConversion::linear_bits(16, f64::NAN, 1.0).is_err());
        assert!(CodeConversion::range(-1.0, 1.0, 0).is_err());
        assert!(CodeConversion::new(100, 0.0, &[]).is_err());
        assert!(CodeConversion::new(100, 0.0, &[1.0, 2.0, 3.0, 4.0, 5.0]).is_err());
        assert!(CodeConversion::new(100, 0.0, &[1.0]).is_err());
        assert!(CodeConversion::new(100, 0.0, &[1.0, 0.0, 0.0]).is_err());
        assert!(CodeConversion::new(100, f64::INFINITY, &[1.0, 1.0]).is_err());
        let mut c = CodeConversion::range(-1.0, 1.0, 100).unwrap();
        c.order = 7;
        assert!(c.validated().is_err());
    }

    /// A `bits` converter over `lo..lo + width`, and one with a calibration's
    /// curvature (up to 1 % of the range across it, `bow`) expanded around `origin`.
    fn linear_and_curved(
        bits: u32,
        lo: f64,
        width: f64,
        bow: f64,
        origin: f64,
    ) -> (CodeConversion, CodeConversion) {
        let linear = CodeConversion::linear_bits(bits, lo, lo + width).unwrap();
        let top = f64::from(linear.max_code);
        let curved = CodeConversion::new(
            linear.max_code,
            origin,
            &[lo, width / top, bow * width / (top * top)],
        )
        .unwrap();
        (linear, curved)
    }

    proptest! {
        /// Every code of a converter comes back from its value, and the code
        /// found gives exactly that value (a curved calibration included).
        #[test]
        fn every_value_of_a_code_gives_back_a_code_with_the_same_value(
            bits in 8u32..=24,
            lo in -20.0f64..0.0,
            width in 0.01f64..40.0,
            bow in -0.01f64..0.01,
            origin in 0.0f64..1000.0,
            frac in 0.0f64..1.0,
        ) {
            let (linear, curved) = linear_and_curved(bits, lo, width, bow, origin);
            let code = (frac * f64::from(linear.max_code)).round() as u32;
            for c in [linear, curved] {
                for code in [0, code, c.max_code] {
                    let v = c.volts(code);
                    let back = c.code_of(v);
                    prop_assert!(back.is_some(), "code {code} value {v} not found for {c:?}");
                    prop_assert_eq!(c.volts(back.unwrap_or(0)).to_bits(), v.to_bits());
                }
            }
        }

        /// The table finds the code `code_of` finds, for values of codes (where a
        /// converter finer than f32 gives one value to several codes, the same one
        /// of them), values between codes, outside the range and not finite.
        #[test]
        fn the_finder_finds_what_code_of_finds(
            bits in 4u32..=17,
            lo in -20.0f64..0.0,
            width in 1e-6f64..40.0,
            bow in -0.01f64..0.01,
            origin in 0.0f64..1000.0,
            codes in proptest::collection::vec(0.0f64..1.0, 1..40),
            nudges in proptest::collection::vec(-3i32..=3, 1..40),
            other in proptest::num::f32::ANY,
        ) {
            let (linear, curved) = linear_and_curved(bits, lo, width, bow, origin);
            let top = f64::from(linear.max_code);
            for c in [linear, curved] {
                let finder = CodeFinder::new(c);
                let mut values = vec![other, f32::NAN, f32::INFINITY, f32::NEG_INFINITY,
                                      (lo - 1.0) as f32, (lo + width + 1.0) as f32];
                for (&f, &n) in codes.iter().zip(nudges.iter().cycle()) {
                    let v = c.volts((f * top).round() as u32);
                    values.push(v);
                    // Neighbouring f32 values: most are no code's value.
                    values.push(f32::from_bits(v.to_bits().wrapping_add_signed(n)));
                }
                for v in values {
                    prop_assert_eq!(finder.code_of(v), c.code_of(v), "value {} under {:?}", v, c);
                }
            }
        }

        #[test]
        fn quantised_values_are_values_of_codes(v in -30.0f32..30.0) {
            let c = CodeConversion::linear_bits(16, -10.0, 10.0).unwrap();
            let q = c.quantise(v);
            prop_assert!(c.code_of(q).is_some());
            if (-10.0..10.0).contains(&v) {
                prop_assert!((q - v).abs() <= 20.0 / 65536.0 * 0.5001 + 1e-6);
            }
        }
    }
}
