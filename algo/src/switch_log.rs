//! A sorter's label switches, compactly: (label, sample) at every change of label.
//!
//! An offline re-sort of a long recording keeps one switch per change of label, and a
//! window sorter changes label at most windows (≈ 170,000 switches an hour of the
//! 10 kHz pyloric model): as `(Label, u64)` pairs that is 16 bytes each, the largest
//! array of an evaluation. [`SwitchLog`] stores each switch as one LEB128 varint of
//! the sample's difference to the previous switch (zigzag, wrapping, so any sequence
//! round-trips exactly) shifted left past the label's two bits: 2–3 bytes a switch for
//! switches tens to thousands of samples apart.

use crate::Label;

/// (label, sample) at every change of a label, in the order pushed.
#[derive(Clone, Default, PartialEq, Eq)]
pub struct SwitchLog {
    bytes: Vec<u8>,
    len: usize,
    last: Option<(Label, u64)>,
}

fn zigzag(d: i64) -> u64 {
    ((d << 1) ^ (d >> 63)) as u64
}

fn unzigzag(z: u64) -> i64 {
    ((z >> 1) as i64) ^ -((z & 1) as i64)
}

impl SwitchLog {
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends a switch (any sample: one before the previous one is stored as a
    /// negative difference).
    pub fn push(&mut self, label: Label, sample: u64) {
        let prev = self.last.map_or(0, |(_, s)| s);
        let delta = zigzag(sample.wrapping_sub(prev) as i64);
        let mut v = (u128::from(delta) << 2) | u128::from(label.as_u8() & 3);
        loop {
            let byte = (v & 0x7f) as u8;
            v >>= 7;
            if v == 0 {
                self.bytes.push(byte);
                break;
            }
            self.bytes.push(byte | 0x80);
        }
        self.len += 1;
        self.last = Some((label, sample));
    }

    /// Appends `(label, sample)` unless `label` is the last switch's label: the
    /// run-length step of [`SwitchLog::from_labelled`].
    pub fn push_change(&mut self, label: Label, sample: u64) {
        if self.last.is_none_or(|(l, _)| l != label) {
            self.push(label, sample);
        }
    }

    /// (label, sample) at each change of label in a time-ordered (sample, label)
    /// stream.
    pub fn from_labelled(labelled: impl IntoIterator<Item = (u64, Label)>) -> Self {
        let mut log = Self::new();
        for (sample, label) in labelled {
            log.push_change(label, sample);
        }
        log
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn last(&self) -> Option<(Label, u64)> {
        self.last
    }

    /// Bytes the switches take.
    pub fn encoded_bytes(&self) -> usize {
        self.bytes.len()
    }

    /// The switches in the order pushed.
    pub fn iter(&self) -> Switches<'_> {
        Switches {
            bytes: &self.bytes,
            at: 0,
            prev: 0,
        }
    }

    /// Whether the samples never decrease.
    pub fn is_in_order(&self) -> bool {
        let mut it = self.iter();
        let Some((_, mut prev)) = it.next() else {
            return true;
        };
        it.all(|(_, s)| {
            let ok = s >= prev;
            prev = s;
            ok
        })
    }
}

/// [`SwitchLog::iter`].
#[derive(Clone)]
pub struct Switches<'a> {
    bytes: &'a [u8],
    at: usize,
    prev: u64,
}

impl Iterator for Switches<'_> {
    type Item = (Label, u64);

    fn next(&mut self) -> Option<(Label, u64)> {
        let mut v = 0u128;
        let mut shift = 0u32;
        loop {
            let byte = *self.bytes.get(self.at)?;
            self.at += 1;
            if shift < 128 {
                v |= u128::from(byte & 0x7f) << shift;
            }
            shift += 7;
            if byte & 0x80 == 0 {
                break;
            }
        }
        // Only `push` writes the bytes: the label bits are a label's and the rest
        // fits a u64.
        let label = Label::from_u8((v & 3) as u8).unwrap_or(Label::Noise);
        let sample = self.prev.wrapping_add(unzigzag((v >> 2) as u64) as u64);
        self.prev = sample;
        Some((label, sample))
    }
}

impl<'a> IntoIterator for &'a SwitchLog {
    type Item = (Label, u64);
    type IntoIter = Switches<'a>;
    fn into_iter(self) -> Switches<'a> {
        self.iter()
    }
}

impl FromIterator<(Label, u64)> for SwitchLog {
    fn from_iter<I: IntoIterator<Item = (Label, u64)>>(iter: I) -> Self {
        let mut log = Self::new();
        for (label, sample) in iter {
            log.push(label, sample);
        }
        log
    }
}

impl From<Vec<(Label, u64)>> for SwitchLog {
    fn from(v: Vec<(Label, u64)>) -> Self {
        v.into_iter().collect()
    }
}

impl<const N: usize> From<[(Label, u64); N]> for SwitchLog {
    fn from(v: [(Label, u64); N]) -> Self {
        v.into_iter().collect()
    }
}

impl std::fmt::Debug for SwitchLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

impl PartialEq<[(Label, u64)]> for SwitchLog {
    fn eq(&self, other: &[(Label, u64)]) -> bool {
        self.len == other.len() && self.iter().eq(other.iter().copied())
    }
}

impl PartialEq<Vec<(Label, u64)>> for SwitchLog {
    fn eq(&self, other: &Vec<(Label, u64)>) -> bool {
        *self == other[..]
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn label() -> impl Strategy<Value = Label> {
        (0u8..4).prop_map(|v| Label::from_u8(v).unwrap())
    }

    proptest! {
        #[test]
        fn any_sequence_round_trips(
            switches in proptest::collection::vec((label(), any::<u64>()), 0..200)
        ) {
            let log: SwitchLog = switches.iter().copied().collect();
            prop_assert_eq!(log.len(), switches.len());
            prop_assert_eq!(log.iter().collect::<Vec<_>>(), switches.clone());
            prop_assert_eq!(log.last(), switches.last().copied());
            let sorted = switches.windows(2).all(|w| w[0].1 <= w[1].1);
            prop_assert_eq!(log.is_in_order(), sorted);
        }

        #[test]
        fn from_labelled_keeps_each_change_once(
            labels in proptest::collection::vec(label(), 0..300), start in 0u64..1_000_000
        ) {
            let labelled: Vec<(u64, Label)> =
                labels.iter().enumerate().map(|(i, &l)| (start + i as u64, l)).collect();
            let mut want: Vec<(Label, u64)> = Vec::new();
            for &(s, l) in &labelled {
                if want.last().is_none_or(|&(p, _)| p != l) {
                    want.push((l, s));
                }
            }
            prop_assert_eq!(SwitchLog::from_labelled(labelled), want);
        }
    }

    #[test]
    fn close_switches_take_two_or_three_bytes() {
        // Window sorter switches, 30..3000 samples apart.
        let mut log = SwitchLog::new();
        let mut s = 0u64;
        for i in 0..10_000u64 {
            s += 30 + (i * 7919) % 2970;
            log.push(Label::ALL[(i % 4) as usize], s);
        }
        assert!(
            log.encoded_bytes() <= 3 * log.len(),
            "{}",
            log.encoded_bytes()
        );
        assert!(log.encoded_bytes() >= 2 * log.len());
        // The extremes: a jump over the whole u64 range and back.
        let extremes = [
            (Label::Pd, u64::MAX),
            (Label::Lp, 0),
            (Label::Noise, u64::MAX),
        ];
        let log = SwitchLog::from(extremes);
        assert_eq!(log, extremes.to_vec());
    }
}
