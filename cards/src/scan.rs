//! Scans as a streaming board delivers them: raw samples (`sampl_t`, 16 bit, or
//! `lsampl_t`, 32 bit, in the machine's byte order), interleaved in channel-list
//! order, cut at arbitrary byte boundaries by `read()`. Pure code: bytes in, scans out.

use hybrot_ipc_schema::{MAX_BLOCK_SAMPLES, MAX_CHANNELS};

/// Width of one raw sample in the device's byte stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SampleWidth {
    /// `sampl_t` (unsigned 16 bit): most boards.
    Bits16,
    /// `lsampl_t` (unsigned 32 bit): subdevices flagged `SDF_LSAMPL`.
    Bits32,
}

impl SampleWidth {
    pub fn bytes(self) -> usize {
        match self {
            SampleWidth::Bits16 => 2,
            SampleWidth::Bits32 => 4,
        }
    }
}

/// Reassembles whole scans from a byte stream. A scan split across two reads is
/// kept until its last byte arrives; the scan counter is the hardware scan index
/// (the first scan of the stream is 0).
#[derive(Debug, Clone)]
pub struct ScanAssembler {
    channels: usize,
    width: SampleWidth,
    pending: [u8; 4 * MAX_CHANNELS],
    pending_len: usize,
    scans: u64,
}

impl ScanAssembler {
    /// `channels` is clamped to 1..=[`MAX_CHANNELS`].
    pub fn new(channels: usize, width: SampleWidth) -> Self {
        Self {
            channels: channels.clamp(1, MAX_CHANNELS),
            width,
            pending: [0; 4 * MAX_CHANNELS],
            pending_len: 0,
            scans: 0,
        }
    }

    /// Bytes in one scan.
    pub fn scan_bytes(&self) -> usize {
        self.channels * self.width.bytes()
    }

    /// Scans completed so far (= the index of the next scan).
    pub fn scans(&self) -> u64 {
        self.scans
    }

    /// Bytes of an incomplete scan held back.
    pub fn pending_bytes(&self) -> usize {
        self.pending_len
    }

    /// The most bytes to read next so that at most `scans` whole scans complete.
    pub fn bytes_for(&self, scans: usize) -> usize {
        (scans * self.scan_bytes()).saturating_sub(self.pending_len)
    }

    fn decode(&self, bytes: &[u8], raw: &mut [u32; MAX_CHANNELS]) {
        let w = self.width.bytes();
        for (c, slot) in raw.iter_mut().take(self.channels).enumerate() {
            let b = &bytes[c * w..(c + 1) * w];
            *slot = match self.width {
                SampleWidth::Bits16 => u32::from(u16::from_ne_bytes([b[0], b[1]])),
                SampleWidth::Bits32 => u32::from_ne_bytes([b[0], b[1], b[2], b[3]]),
            };
        }
    }

    /// Feeds bytes read from the device; calls `on_scan(index, raw)` for every scan
    /// completed, with the raw value of each channel in channel-list order.
    pub fn feed(&mut self, mut bytes: &[u8], mut on_scan: impl FnMut(u64, &[u32])) {
        let scan_bytes = self.scan_bytes();
        let mut raw = [0u32; MAX_CHANNELS];
        if self.pending_len > 0 {
            let take = (scan_bytes - self.pending_len).min(bytes.len());
            self.pending[self.pending_len..self.pending_len + take].copy_from_slice(&bytes[..take]);
            self.pending_len += take;
            bytes = &bytes[take..];
            if self.pending_len < scan_bytes {
                return;
            }
            let pending = self.pending;
            self.decode(&pending[..scan_bytes], &mut raw);
            on_scan(self.scans, &raw[..self.channels]);
            self.scans += 1;
            self.pending_len = 0;
        }
        let mut chunks = bytes.chunks_exact(scan_bytes);
        for chunk in &mut chunks {
            self.decode(chunk, &mut raw);
            on_scan(self.scans, &raw[..self.channels]);
            self.scans += 1;
        }
        let rest = chunks.remainder();
        self.pending[..rest.len()].copy_from_slice(rest);
        self.pending_len = rest.len();
    }
}

/// Consecutive scans of every input, in volts, starting at hardware scan
/// `first_index`.
#[derive(Debug, Clone)]
pub struct ScanBlock {
    pub first_index: u64,
    pub len: usize,
    pub values: [[f32; MAX_CHANNELS]; MAX_BLOCK_SAMPLES],
}

impl Default for ScanBlock {
    fn default() -> Self {
        Self {
            first_index: 0,
            len: 0,
            values: [[0.0; MAX_CHANNELS]; MAX_BLOCK_SAMPLES],
        }
    }
}

impl ScanBlock {
    pub const CAPACITY: usize = MAX_BLOCK_SAMPLES;

    pub fn clear(&mut self) {
        self.len = 0;
    }

    pub fn room(&self) -> usize {
        Self::CAPACITY - self.len
    }

    /// Appends scan `index`; returns false (and keeps nothing) when the block is
    /// full or `index` does not follow the block's last scan.
    pub fn push(&mut self, index: u64, values: &[f32]) -> bool {
        if self.len == Self::CAPACITY
            || (self.len > 0 && index != self.first_index + self.len as u64)
        {
            return false;
        }
        if self.len == 0 {
            self.first_index = index;
        }
        let row = &mut self.values[self.len];
        for (slot, v) in row.iter_mut().zip(values) {
            *slot = *v;
        }
        self.len += 1;
        true
    }

    /// Index of the newest scan, if any.
    pub fn last_index(&self) -> Option<u64> {
        (self.len > 0).then(|| self.first_index + self.len as u64 - 1)
    }
}

#[cfg(test)]
#[allow(clippy::expect_used, clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn stream16(scans: &[[u16; 3]]) -> Vec<u8> {
        scans
            .iter()
            .flat_map(|s| s.iter().flat_map(|v| v.to_ne_bytes()))
            .collect()
    }

    #[test]
    fn interleaved_16_bit_samples_come_out_as_scans_in_channel_order() {
        let bytes = stream16(&[[1, 2, 3], [4, 5, 6]]);
        let mut a = ScanAssembler::new(3, SampleWidth::Bits16);
        let mut got = Vec::new();
        a.feed(&bytes, |i, raw| got.push((i, raw.to_vec())));
        assert_eq!(got, vec![(0, vec![1, 2, 3]), (1, vec![4, 5, 6])]);
        assert_eq!(a.scans(), 2);
        assert_eq!(a.pending_bytes(), 0);
    }

    #[test]
    fn a_scan_split_across_reads_is_held_until_complete() {
        let bytes = stream16(&[[10, 20, 30], [40, 50, 60]]);
        let mut a = ScanAssembler::new(3, SampleWidth::Bits16);
        let mut got = Vec::new();
        a.feed(&bytes[..5], |i, raw| got.push((i, raw.to_vec())));
        assert!(got.is_empty());
        assert_eq!(a.pending_bytes(), 5);
        assert_eq!(a.bytes_for(1), 1);
        a.feed(&bytes[5..7], |i, raw| got.push((i, raw.to_vec())));
        assert_eq!(got, vec![(0, vec![10, 20, 30])]);
        a.feed(&bytes[7..], |i, raw| got.push((i, raw.to_vec())));
        assert_eq!(got.len(), 2);
        assert_eq!(got[1], (1, vec![40, 50, 60]));
    }

    #[test]
    fn thirty_two_bit_samples_keep_their_full_width() {
        let bytes: Vec<u8> = [0x0001_0002u32, 0xffff_fffe]
            .iter()
            .flat_map(|v| v.to_ne_bytes())
            .collect();
        let mut a = ScanAssembler::new(2, SampleWidth::Bits32);
        let mut got = Vec::new();
        a.feed(&bytes, |_, raw| got.push(raw.to_vec()));
        assert_eq!(got, vec![vec![0x0001_0002, 0xffff_fffe]]);
    }

    #[test]
    fn a_block_holds_consecutive_scans_only() {
        let mut b = ScanBlock::default();
        assert!(b.push(7, &[1.0, 2.0]));
        assert!(b.push(8, &[3.0, 4.0]));
        assert!(!b.push(10, &[5.0, 6.0]), "a gap must not be stored");
        assert_eq!((b.first_index, b.len, b.last_index()), (7, 2, Some(8)));
        assert_eq!(b.values[1][..2], [3.0, 4.0]);
        for i in 9..(7 + ScanBlock::CAPACITY as u64) {
            assert!(b.push(i, &[0.0]));
        }
        assert!(!b.push(7 + ScanBlock::CAPACITY as u64, &[0.0]), "full");
    }

    proptest! {
        /// However the byte stream is cut, every scan comes out once, in order,
        /// with its index and values.
        #[test]
        fn any_cutting_of_the_stream_yields_the_same_scans(
            scans in proptest::collection::vec(proptest::array::uniform3(any::<u16>()), 0..60),
            cuts in proptest::collection::vec(0usize..400, 0..20),
        ) {
            let bytes = stream16(&scans);
            let mut points: Vec<usize> = cuts.into_iter().map(|c| c.min(bytes.len())).collect();
            points.push(0);
            points.push(bytes.len());
            points.sort_unstable();
            let mut a = ScanAssembler::new(3, SampleWidth::Bits16);
            let mut got = Vec::new();
            for w in points.windows(2) {
                a.feed(&bytes[w[0]..w[1]], |i, raw| got.push((i, [raw[0] as u16, raw[1] as u16, raw[2] as u16])));
            }
            let want: Vec<(u64, [u16; 3])> = scans.iter().enumerate().map(|(i, s)| (i as u64, *s)).collect();
            prop_assert_eq!(got, want);
            prop_assert_eq!(a.pending_bytes(), 0);
        }
    }
}
