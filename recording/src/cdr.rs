//! The compact encoding of `/acq/samples`: a ROS 2 message (`ros2msg` schema)
//! serialised as little-endian CDR (`cdr` message encoding), which Foxglove and
//! the Python `mcap-ros2-support` package decode without Hybrot.
//!
//! The layout is plain CDR (XCDR1, as ROS 2 writes it): a 4-byte encapsulation
//! header `00 01 00 00` (CDR, little-endian), then the fields in order, each
//! primitive aligned to its own size counted from the end of the header;
//! a sequence or string is a `u32` element count (a string's count includes its
//! terminating NUL) followed by its elements.
//!
//! The decoder checks every count against the bytes that remain before it
//! allocates anything, so a damaged message is an error, never a panic or a
//! huge allocation.

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::records::SamplesRecord;

/// The MCAP schema name of the CDR-encoded samples (ROS 2 `package/msg/Type`).
pub const SAMPLES_SCHEMA_NAME: &str = "hybrot/msg/SamplesRecord";

/// The `ros2msg` definition written as the schema of `/acq/samples`.
pub const SAMPLES_MSG_DEFINITION: &str = "\
# One block of acquired samples (Hybrot /acq/samples).
# Index of the block's first sample at the acquisition rate.
uint64 first_sample
# Samples per channel in the block.
uint32 count
# CLOCK_MONOTONIC ns of the first and of the last sample.
uint64 t_first_ns
uint64 t_acq_ns
# One entry per channel, sorted by name.
hybrot/SampleChannel[] channels
================================================================================
MSG: hybrot/SampleChannel
# Channel name, e.g. extracellular, intracellular.
string name
# The channel's values in volts, in sample order.
float32[] values
";

/// Encapsulation header: representation CDR_LE (0x0001), options 0.
pub(crate) const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Little-endian CDR writer (alignment counted from after the header).
pub(crate) struct Writer<'a> {
    pub(crate) out: &'a mut Vec<u8>,
    pub(crate) base: usize,
}

impl Writer<'_> {
    pub(crate) fn align(&mut self, n: usize) {
        let pos = self.out.len() - self.base;
        let pad = (n - pos % n) % n;
        self.out.extend(std::iter::repeat_n(0u8, pad));
    }
    pub(crate) fn bool(&mut self, v: bool) {
        self.out.push(u8::from(v));
    }
    pub(crate) fn u32(&mut self, v: u32) {
        self.align(4);
        self.out.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn u64(&mut self, v: u64) {
        self.align(8);
        self.out.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn len(&mut self, n: usize) -> Result<(), String> {
        let n = u32::try_from(n).map_err(|_| format!("{n} elements do not fit a CDR sequence"))?;
        self.u32(n);
        Ok(())
    }
    pub(crate) fn string(&mut self, s: &str) -> Result<(), String> {
        if s.as_bytes().contains(&0) {
            return Err(format!("{s:?} contains a NUL byte"));
        }
        self.len(s.len() + 1)?;
        self.out.extend_from_slice(s.as_bytes());
        self.out.push(0);
        Ok(())
    }
    pub(crate) fn f32s(&mut self, values: &[f32]) -> Result<(), String> {
        self.len(values.len())?;
        self.out.reserve(values.len() * 4);
        for v in values {
            self.out.extend_from_slice(&v.to_le_bytes());
        }
        Ok(())
    }
    pub(crate) fn f64(&mut self, v: f64) {
        self.align(8);
        self.out.extend_from_slice(&v.to_le_bytes());
    }
    /// A sequence whose elements are written by `each` (after the count and
    /// the alignment to `align`).
    pub(crate) fn seq<T>(
        &mut self,
        items: impl ExactSizeIterator<Item = T>,
        align: usize,
        mut each: impl FnMut(&mut Vec<u8>, T),
    ) -> Result<(), String> {
        self.len(items.len())?;
        if items.len() > 0 {
            self.align(align);
        }
        for item in items {
            each(self.out, item);
        }
        Ok(())
    }
}

/// Appends the CDR encoding of `r` to `out` (channels in name order). Fails only
/// for a channel name with a NUL byte or more than 4 Gi elements.
pub fn encode_samples(r: &SamplesRecord, out: &mut Vec<u8>) -> Result<(), String> {
    out.extend_from_slice(&CDR_LE);
    let mut w = Writer {
        base: out.len(),
        out,
    };
    w.u64(r.first_sample);
    w.u32(r.count);
    w.u64(r.t_first_ns);
    w.u64(r.t_acq_ns);
    w.len(r.channels.len())?;
    for (name, values) in &r.channels {
        w.string(name)?;
        w.f32s(values)?;
    }
    Ok(())
}

/// Little-endian CDR reader over one message body (after the header).
pub(crate) struct Reader<'a> {
    pub(crate) buf: &'a [u8],
    pub(crate) pos: usize,
}

impl<'a> Reader<'a> {
    pub(crate) fn align(&mut self, n: usize) -> Result<(), String> {
        let pad = (n - self.pos % n) % n;
        self.take(pad).map(|_| ())
    }
    pub(crate) fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }
    pub(crate) fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        if n > self.remaining() {
            return Err(format!(
                "needs {n} bytes at offset {}, {} remain",
                self.pos,
                self.remaining()
            ));
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    /// A bool: one byte, 0 or 1 (anything else is damage).
    pub(crate) fn bool(&mut self) -> Result<bool, String> {
        match self.take(1)? {
            [0] => Ok(false),
            [1] => Ok(true),
            [b] => Err(format!("{b} at offset {} is not a bool", self.pos - 1)),
            _ => Err("a bool takes one byte".into()),
        }
    }
    pub(crate) fn u32(&mut self) -> Result<u32, String> {
        self.align(4)?;
        let mut b = [0u8; 4];
        b.copy_from_slice(self.take(4)?);
        Ok(u32::from_le_bytes(b))
    }
    pub(crate) fn u64(&mut self) -> Result<u64, String> {
        self.align(8)?;
        let mut b = [0u8; 8];
        b.copy_from_slice(self.take(8)?);
        Ok(u64::from_le_bytes(b))
    }
    /// A sequence count whose elements take at least `min_size` bytes each,
    /// checked against what remains.
    pub(crate) fn count(&mut self, min_size: usize) -> Result<usize, String> {
        let n = self.u32()? as usize;
        if n.saturating_mul(min_size) > self.remaining() {
            return Err(format!(
                "a sequence of {n} elements at offset {} is longer than the {} bytes left",
                self.pos,
                self.remaining()
            ));
        }
        Ok(n)
    }
    /// A string's bytes without its NUL terminator.
    pub(crate) fn str_bytes(&mut self) -> Result<&'a [u8], String> {
        let n = self.count(1)?;
        let bytes = self.take(n)?;
        match bytes.split_last() {
            Some((0, s)) => Ok(s),
            // Some writers send an empty string as a count of 0.
            None => Ok(&[]),
            Some(_) => Err("a string is not NUL-terminated".into()),
        }
    }
    /// A float32 sequence, borrowed (the caller copies it where it wants it).
    pub(crate) fn f32_bytes(&mut self) -> Result<&'a [u8], String> {
        let n = self.count(4)?;
        self.take(n * 4)
    }
    pub(crate) fn f64(&mut self) -> Result<f64, String> {
        self.align(8)?;
        let mut b = [0u8; 8];
        b.copy_from_slice(self.take(8)?);
        Ok(f64::from_le_bytes(b))
    }
    /// A sequence of `size`-byte primitives, borrowed (aligned to `size` when
    /// it has elements, as CDR aligns its first element).
    pub(crate) fn prim_bytes(&mut self, size: usize) -> Result<&'a [u8], String> {
        let n = self.count(size)?;
        if n > 0 {
            self.align(size)?;
        }
        // `count` bounded n before the padding; `take` checks it after.
        self.take(n * size)
    }
}

pub(crate) fn push_f32s(out: &mut Vec<f32>, bytes: &[u8]) {
    out.reserve(bytes.len() / 4);
    out.extend(
        bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
    );
}

/// A decoded message, borrowing its channel data from the message bytes.
struct Parsed<'a> {
    first_sample: u64,
    count: u32,
    t_first_ns: u64,
    t_acq_ns: u64,
    /// (name, little-endian f32 bytes), in message order.
    channels: Vec<(&'a [u8], &'a [u8])>,
}

/// The fields every samples message (f32 or codes) opens with.
pub(crate) struct BlockHeader {
    pub(crate) first_sample: u64,
    pub(crate) count: u32,
    pub(crate) t_first_ns: u64,
    pub(crate) t_acq_ns: u64,
}

/// Checks the encapsulation and reads the header; the reader is left at the
/// channel list.
pub(crate) fn parse_header(data: &[u8]) -> Result<(BlockHeader, Reader<'_>), String> {
    let (Some(header), Some(body)) = (data.get(..4), data.get(4..)) else {
        return Err(format!("{} bytes, shorter than the CDR header", data.len()));
    };
    if header[..2] != CDR_LE[..2] {
        return Err(format!(
            "encapsulation {:02x}{:02x} is not little-endian CDR (0001)",
            header[0], header[1]
        ));
    }
    let mut r = Reader { buf: body, pos: 0 };
    let h = BlockHeader {
        first_sample: r.u64()?,
        count: r.u32()?,
        t_first_ns: r.u64()?,
        t_acq_ns: r.u64()?,
    };
    Ok((h, r))
}

/// A block's channel names, `previous`'s allocation when they are the same
/// (no per-block string allocation); a name given twice is an error, as the
/// JSON encoding's map cannot hold one.
pub(crate) fn block_names(
    previous: Option<&Arc<[String]>>,
    names: &[&[u8]],
) -> Result<Arc<[String]>, String> {
    let same = previous.filter(|prev| {
        prev.len() == names.len() && prev.iter().zip(names).all(|(a, b)| a.as_bytes() == *b)
    });
    let names: Arc<[String]> = match same {
        Some(prev) => Arc::clone(prev),
        None => names
            .iter()
            .map(|n| name_str(n).map(str::to_string))
            .collect::<Result<Vec<_>, _>>()?
            .into(),
    };
    let mut sorted: Vec<&String> = names.iter().collect();
    sorted.sort();
    if sorted.windows(2).any(|w| w[0] == w[1]) {
        return Err("a channel name appears twice".into());
    }
    Ok(names)
}

fn parse(data: &[u8]) -> Result<Parsed<'_>, String> {
    let (h, mut r) = parse_header(data)?;
    let BlockHeader {
        first_sample,
        count,
        t_first_ns,
        t_acq_ns,
    } = h;
    // A channel takes at least 8 bytes: the name's count and the values' count.
    let n = r.count(8)?;
    let mut channels = Vec::with_capacity(n);
    for _ in 0..n {
        let name = r.str_bytes()?;
        let values = r.f32_bytes()?;
        channels.push((name, values));
    }
    // A writer may pad the message to a multiple of 4 (or 8) bytes.
    if r.remaining() >= 8 {
        return Err(format!("{} bytes after the message", r.remaining()));
    }
    Ok(Parsed {
        first_sample,
        count,
        t_first_ns,
        t_acq_ns,
        channels,
    })
}

pub(crate) fn name_str(bytes: &[u8]) -> Result<&str, String> {
    std::str::from_utf8(bytes).map_err(|e| format!("a channel name is not UTF-8: {e}"))
}

/// Decodes a CDR `/acq/samples` message into the record the JSON reader gives.
pub fn decode_samples(data: &[u8]) -> Result<SamplesRecord, String> {
    let p = parse(data)?;
    let mut channels = BTreeMap::new();
    for (name, bytes) in p.channels {
        let mut values = Vec::new();
        push_f32s(&mut values, bytes);
        if channels
            .insert(name_str(name)?.to_string(), values)
            .is_some()
        {
            return Err("a channel name appears twice".into());
        }
    }
    Ok(SamplesRecord {
        first_sample: p.first_sample,
        count: p.count,
        t_first_ns: p.t_first_ns,
        t_acq_ns: p.t_acq_ns,
        channels,
    })
}

/// One block of samples in compact form: every channel's values in one `f32`
/// array (channel after channel), the channel names shared between blocks.
#[derive(Debug, Clone, PartialEq)]
pub struct SamplesBlock {
    pub first_sample: u64,
    /// Samples per channel, as recorded.
    pub count: u32,
    /// Acquisition time of the first sample (ns).
    pub t_first_ns: u64,
    /// Acquisition time of the block's last sample (ns).
    pub t_acq_ns: u64,
    /// Channel names in the order of their columns (sorted by name). Consecutive
    /// blocks with the same channels share one allocation.
    pub names: Arc<[String]>,
    /// All values, channel after channel (volts).
    pub values: Vec<f32>,
    /// Where each channel's values end in `values` (one entry per name).
    pub ends: Vec<usize>,
}

impl SamplesBlock {
    /// The values of channel `i` (in `names` order).
    pub fn channel(&self, i: usize) -> Option<&[f32]> {
        let end = *self.ends.get(i)?;
        let start = if i == 0 { 0 } else { self.ends[i - 1] };
        self.values.get(start..end)
    }

    /// The values of the channel called `name`.
    pub fn channel_by_name(&self, name: &str) -> Option<&[f32]> {
        let i = self.names.iter().position(|n| n == name)?;
        self.channel(i)
    }

    /// Drops the first `n` samples of every channel (all of them when `n` is at
    /// least `count`); `t_first_ns` moves to the new first sample, interpolated
    /// between the block's first and last times.
    pub fn skip_front(&mut self, n: usize) {
        let count = self.count as usize;
        let n = n.min(count);
        if n == 0 {
            return;
        }
        if count > 1 {
            let span = self.t_acq_ns.saturating_sub(self.t_first_ns) as f64;
            self.t_first_ns += (span * n as f64 / (count - 1) as f64) as u64;
        }
        let mut values = Vec::with_capacity(self.values.len());
        let mut ends = Vec::with_capacity(self.ends.len());
        for i in 0..self.ends.len() {
            let column = self.channel(i).unwrap_or(&[]);
            values.extend_from_slice(&column[n.min(column.len())..]);
            ends.push(values.len());
        }
        self.values = values;
        self.ends = ends;
        self.first_sample += n as u64;
        self.count -= n as u32;
    }

    /// Converts a decoded record (the JSON encoding's path).
    pub fn from_record(r: SamplesRecord, previous: Option<&Arc<[String]>>) -> Self {
        let names = match previous {
            Some(p) if p.iter().eq(r.channels.keys()) => Arc::clone(p),
            _ => r.channels.keys().cloned().collect(),
        };
        let mut values = Vec::with_capacity(r.channels.values().map(Vec::len).sum());
        let mut ends = Vec::with_capacity(r.channels.len());
        for v in r.channels.into_values() {
            values.extend_from_slice(&v);
            ends.push(values.len());
        }
        Self {
            first_sample: r.first_sample,
            count: r.count,
            t_first_ns: r.t_first_ns,
            t_acq_ns: r.t_acq_ns,
            names,
            values,
            ends,
        }
    }

    /// Back to the record type of [`crate::Recording::samples`].
    pub fn to_record(&self) -> SamplesRecord {
        SamplesRecord {
            first_sample: self.first_sample,
            count: self.count,
            t_first_ns: self.t_first_ns,
            t_acq_ns: self.t_acq_ns,
            channels: (0..self.names.len())
                .map(|i| {
                    (
                        self.names[i].clone(),
                        self.channel(i).unwrap_or(&[]).to_vec(),
                    )
                })
                .collect(),
        }
    }
}

/// Decodes a CDR `/acq/samples` message straight into a [`SamplesBlock`], reusing
/// `previous`'s names when they are the same (no per-block string allocation).
pub fn decode_samples_block(
    data: &[u8],
    previous: Option<&Arc<[String]>>,
) -> Result<SamplesBlock, String> {
    let p = parse(data)?;
    let channel_names: Vec<&[u8]> = p.channels.iter().map(|(n, _)| *n).collect();
    let names = block_names(previous, &channel_names)?;
    let total: usize = p.channels.iter().map(|(_, v)| v.len() / 4).sum();
    let mut values = Vec::with_capacity(total);
    let mut ends = Vec::with_capacity(p.channels.len());
    for (_, bytes) in &p.channels {
        push_f32s(&mut values, bytes);
        ends.push(values.len());
    }
    Ok(SamplesBlock {
        first_sample: p.first_sample,
        count: p.count,
        t_first_ns: p.t_first_ns,
        t_acq_ns: p.t_acq_ns,
        names,
        values,
        ends,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn record() -> SamplesRecord {
        SamplesRecord {
            first_sample: 0x0102_0304_0506_0708,
            count: 3,
            t_first_ns: 11,
            t_acq_ns: 22,
            channels: BTreeMap::from([
                ("ab".to_string(), vec![1.0, -2.5, f32::NAN]),
                ("c".to_string(), vec![0.5, 0.25, f32::INFINITY]),
            ]),
        }
    }

    #[test]
    fn layout_is_little_endian_cdr_with_alignment() {
        let mut out = Vec::new();
        encode_samples(&record(), &mut out).unwrap();
        let mut expected = vec![0, 1, 0, 0];
        expected.extend(0x0102_0304_0506_0708u64.to_le_bytes()); // first_sample @0
        expected.extend(3u32.to_le_bytes()); // count @8
        expected.extend([0; 4]); // pad to 16
        expected.extend(11u64.to_le_bytes()); // t_first_ns @16
        expected.extend(22u64.to_le_bytes()); // t_acq_ns @24
        expected.extend(2u32.to_le_bytes()); // channels @32
        expected.extend(3u32.to_le_bytes()); // "ab\0" @36
        expected.extend(b"ab\0");
        expected.extend([0]); // pad 43 -> 44
        expected.extend(3u32.to_le_bytes()); // values @44
        for v in [1.0f32, -2.5, f32::NAN] {
            expected.extend(v.to_le_bytes());
        }
        expected.extend(2u32.to_le_bytes()); // "c\0" @60
        expected.extend(b"c\0");
        expected.extend([0, 0]); // pad 66 -> 68
        expected.extend(3u32.to_le_bytes());
        for v in [0.5f32, 0.25, f32::INFINITY] {
            expected.extend(v.to_le_bytes());
        }
        assert_eq!(out, expected);
    }

    #[test]
    fn round_trip_keeps_every_bit() {
        let r = record();
        let mut out = Vec::new();
        encode_samples(&r, &mut out).unwrap();
        let back = decode_samples(&out).unwrap();
        assert_eq!(back.first_sample, r.first_sample);
        for (name, v) in &r.channels {
            let got: Vec<u32> = back.channels[name].iter().map(|x| x.to_bits()).collect();
            let want: Vec<u32> = v.iter().map(|x| x.to_bits()).collect();
            assert_eq!(got, want);
        }
        let block = decode_samples_block(&out, None).unwrap();
        assert_eq!(&*block.names, &["ab".to_string(), "c".to_string()]);
        assert_eq!(block.channel_by_name("c").unwrap()[..2], [0.5, 0.25]);
        assert_eq!(block.channel(2), None);
        // The names are shared with the previous block when equal.
        let again = decode_samples_block(&out, Some(&block.names)).unwrap();
        assert!(Arc::ptr_eq(&again.names, &block.names));
        let b2 = SamplesBlock::from_record(r.clone(), Some(&block.names));
        assert!(Arc::ptr_eq(&b2.names, &block.names));
        assert_eq!(b2.to_record().channels["ab"][..2], [1.0, -2.5]);
        // An empty record, and ragged channels, survive too.
        let mut ragged = r.clone();
        ragged.channels.insert("d".into(), vec![]);
        ragged.channels.insert(String::new(), vec![7.0]);
        out.clear();
        encode_samples(&ragged, &mut out).unwrap();
        let back = decode_samples(&out).unwrap();
        assert_eq!(back.channels["d"], Vec::<f32>::new());
        assert_eq!(back.channels[""], vec![7.0]);
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut out = Vec::new();
        encode_samples(&record(), &mut out).unwrap();
        // Every truncation fails (the last channel's values are needed whole).
        for n in 0..out.len() {
            assert!(decode_samples(&out[..n]).is_err(), "cut at {n}");
        }
        // A huge channel count or value count is refused before allocating.
        let mut huge = out.clone();
        huge[36..40].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode_samples(&huge).unwrap_err().contains("longer than"));
        let mut huge = out.clone();
        huge[48..52].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode_samples(&huge).is_err());
        let mut be = out.clone();
        be[1] = 0;
        assert!(decode_samples(&be).unwrap_err().contains("little-endian"));
        let mut nul = out.clone();
        nul[46] = b'x';
        assert!(decode_samples(&nul).unwrap_err().contains("NUL"));
        let mut long = out.clone();
        long.extend([0; 8]);
        assert!(decode_samples(&long).is_err());
        let mut bad = record();
        bad.channels.insert("a\0b".into(), vec![]);
        assert!(encode_samples(&bad, &mut Vec::new()).is_err());
    }
}
