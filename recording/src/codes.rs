//! `/acq/samples` as the converter's codes: the `codes` sample encoding, a ROS 2
//! message (`ros2msg` schema [`SAMPLE_CODES_SCHEMA_NAME`]) in little-endian CDR,
//! laid out as [`crate::cdr`] describes.
//!
//! Each channel of a block carries its [`CodeConversion`] and either its codes
//! (`codes` for a converter of up to 16 bits, `wide_codes` above) or, when a value
//! of the block is not a code's value under that conversion (no conversion is
//! known, a replayed f32 recording, a NaN), the volts themselves (`values`). A
//! reader gets back the volts [`CodeConversion::volts`] gives, bit for bit the
//! values the stages saw: the writer stores a code only when it gives exactly the
//! value it replaces. Each message decodes alone; the conversion repeated in every
//! block is part of the per-record overhead, which 50 ms records keep small
//! (docs/performance.md, "Long experiments").

use std::collections::BTreeMap;
use std::sync::Arc;

use hybrot_algo::codes::{CodeConversion, CodeFinder, MAX_COEFFICIENTS};

use crate::cdr::{
    block_names, name_str, parse_header, push_f32s, BlockHeader, SamplesBlock, Writer, CDR_LE,
};
use crate::records::SamplesRecord;

/// The MCAP schema name of the code-encoded samples.
pub const SAMPLE_CODES_SCHEMA_NAME: &str = "hybrot/msg/SampleCodes";

/// The `ros2msg` definition written as the schema of `/acq/samples` in the
/// `codes` encoding.
pub const SAMPLE_CODES_MSG_DEFINITION: &str = "\
# One block of acquired samples as the converter delivered them (Hybrot /acq/samples).
# Index of the block's first sample at the acquisition rate.
uint64 first_sample
# Samples per channel in the block.
uint32 count
# CLOCK_MONOTONIC ns of the first and of the last sample.
uint64 t_first_ns
uint64 t_acq_ns
# One entry per channel, sorted by name.
hybrot/SampleCodeChannel[] channels
================================================================================
MSG: hybrot/SampleCodeChannel
# Channel name, e.g. extracellular, intracellular.
string name
# The converter's largest code (0 when the channel carries values, not codes).
uint32 max_code
# volts = float32(sum over i of coefficients[i] * (code - expansion_origin)^i),
# the sum computed in float64 in the order i = 0, 1, ... (Comedi's comedi_to_physical).
float64 expansion_origin
float64[] coefficients
# Exactly one of the three holds the block's samples: the codes of a converter
# of up to 16 bits, of a wider one, or the volts themselves where a value is not
# a code's (no conversion known, a replayed f32 recording, a NaN).
uint16[] codes
uint32[] wide_codes
float32[] values
";

/// What one encoded block held, for the writer's counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CodesWritten {
    /// Channels written as codes.
    pub coded: usize,
    /// Channels written as volts (no conversion, or a value no code gives).
    pub as_values: usize,
}

/// The codes of `values` under `conversion`, or `None` when one of them is not
/// a code's value.
fn codes_of(finder: &CodeFinder, values: &[f32], codes: &mut Vec<u32>) -> bool {
    codes.clear();
    codes.reserve(values.len());
    for &v in values {
        match finder.code_of(v) {
            Some(c) => codes.push(c),
            None => return false,
        }
    }
    true
}

/// Appends the `codes` encoding of `r` to `out` (channels in name order), each
/// channel coded with its entry in `conversions` where every value is a code's.
/// `scratch` is reused between calls. Fails only for a channel name with a NUL
/// byte or more than 4 Gi elements.
pub fn encode_sample_codes(
    r: &SamplesRecord,
    conversions: &BTreeMap<String, CodeFinder>,
    scratch: &mut Vec<u32>,
    out: &mut Vec<u8>,
) -> Result<CodesWritten, String> {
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
    let mut written = CodesWritten::default();
    for (name, values) in &r.channels {
        w.string(name)?;
        let coded = conversions
            .get(name)
            .filter(|f| codes_of(f, values, scratch))
            .map(CodeFinder::conversion);
        match coded {
            Some(c) => {
                written.coded += 1;
                w.u32(c.max_code);
                w.f64(c.expansion_origin);
                let n = usize::from(c.order) + 1;
                w.seq(c.coefficients[..n].iter(), 8, |o, v| {
                    o.extend_from_slice(&v.to_le_bytes())
                })?;
                if c.max_code <= u32::from(u16::MAX) {
                    w.seq(scratch.iter(), 2, |o, &v| {
                        o.extend_from_slice(&(v as u16).to_le_bytes())
                    })?;
                    w.len(0)?;
                } else {
                    w.len(0)?;
                    w.seq(scratch.iter(), 4, |o, &v| {
                        o.extend_from_slice(&v.to_le_bytes())
                    })?;
                }
                w.len(0)?;
            }
            None => {
                written.as_values += 1;
                w.u32(0);
                w.f64(0.0);
                w.len(0)?;
                w.len(0)?;
                w.len(0)?;
                w.f32s(values)?;
            }
        }
    }
    Ok(written)
}

/// One channel of a parsed message, borrowing its data.
struct ParsedChannel<'a> {
    name: &'a [u8],
    conversion: Option<CodeConversion>,
    codes: &'a [u8],
    wide_codes: &'a [u8],
    values: &'a [u8],
}

impl ParsedChannel<'_> {
    /// Appends the channel's volts to `out`.
    fn push_volts(&self, out: &mut Vec<f32>) -> Result<(), String> {
        let kinds = [
            !self.codes.is_empty(),
            !self.wide_codes.is_empty(),
            !self.values.is_empty(),
        ];
        if kinds.iter().filter(|&&k| k).count() > 1 {
            return Err("a channel carries more than one of codes, wide_codes and values".into());
        }
        if !self.values.is_empty() {
            push_f32s(out, self.values);
            return Ok(());
        }
        let coded = !self.codes.is_empty() || !self.wide_codes.is_empty();
        let Some(conversion) = self.conversion.filter(|_| coded) else {
            return if coded {
                Err("a channel carries codes without a conversion".into())
            } else {
                Ok(())
            };
        };
        if conversion.order == 1 && conversion.expansion_origin == 0.0 {
            // The common case, unrolled: the same f64 operations as `volts`.
            let (c0, c1) = (conversion.coefficients[0], conversion.coefficients[1]);
            let volts = move |code: u32| (c0 + c1 * f64::from(code)) as f32;
            push_codes(out, self.codes, self.wide_codes, volts);
        } else {
            push_codes(out, self.codes, self.wide_codes, |c| conversion.volts(c));
        }
        Ok(())
    }
}

fn push_codes(out: &mut Vec<f32>, codes: &[u8], wide: &[u8], volts: impl Fn(u32) -> f32) {
    out.reserve(codes.len() / 2 + wide.len() / 4);
    out.extend(
        codes
            .chunks_exact(2)
            .map(|b| volts(u32::from(u16::from_le_bytes([b[0], b[1]])))),
    );
    out.extend(
        wide.chunks_exact(4)
            .map(|b| volts(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))),
    );
}

struct Parsed<'a> {
    first_sample: u64,
    count: u32,
    t_first_ns: u64,
    t_acq_ns: u64,
    channels: Vec<ParsedChannel<'a>>,
}

fn parse(data: &[u8]) -> Result<Parsed<'_>, String> {
    let (h, mut r) = parse_header(data)?;
    let BlockHeader {
        first_sample,
        count,
        t_first_ns,
        t_acq_ns,
    } = h;
    // A channel takes at least 40 bytes: name, max code, origin, four counts.
    let n = r.count(40)?;
    let mut channels = Vec::with_capacity(n);
    for _ in 0..n {
        let name = r.str_bytes()?;
        let max_code = r.u32()?;
        let expansion_origin = r.f64()?;
        let coefficient_bytes = r.prim_bytes(8)?;
        let codes = r.prim_bytes(2)?;
        let wide_codes = r.prim_bytes(4)?;
        let values = r.prim_bytes(4)?;
        let conversion = if coefficient_bytes.is_empty() {
            None
        } else {
            if coefficient_bytes.len() / 8 > MAX_COEFFICIENTS {
                return Err(format!(
                    "{} coefficients, more than {MAX_COEFFICIENTS}",
                    coefficient_bytes.len() / 8
                ));
            }
            let coefficients: Vec<f64> = coefficient_bytes
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
                .collect();
            Some(
                CodeConversion::new(max_code, expansion_origin, &coefficients)
                    .map_err(|e| e.to_string())?,
            )
        };
        channels.push(ParsedChannel {
            name,
            conversion,
            codes,
            wide_codes,
            values,
        });
    }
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

/// How many channels of a `codes` message carry codes and how many volts
/// (what a test asks of a file: did the writer find every value's code?).
pub fn coded_channels(data: &[u8]) -> Result<CodesWritten, String> {
    let p = parse(data)?;
    let coded = p
        .channels
        .iter()
        .filter(|c| !c.codes.is_empty() || !c.wide_codes.is_empty())
        .count();
    Ok(CodesWritten {
        coded,
        as_values: p.channels.len() - coded,
    })
}

/// Decodes a `codes` `/acq/samples` message into the record the other encodings give.
pub fn decode_sample_codes(data: &[u8]) -> Result<SamplesRecord, String> {
    let p = parse(data)?;
    let mut channels = BTreeMap::new();
    for c in &p.channels {
        let mut values = Vec::new();
        c.push_volts(&mut values)?;
        if channels
            .insert(name_str(c.name)?.to_string(), values)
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

/// Decodes a `codes` message straight into a [`SamplesBlock`], reusing
/// `previous`'s names when they are the same.
pub fn decode_sample_codes_block(
    data: &[u8],
    previous: Option<&Arc<[String]>>,
) -> Result<SamplesBlock, String> {
    let p = parse(data)?;
    let channel_names: Vec<&[u8]> = p.channels.iter().map(|c| c.name).collect();
    let names = block_names(previous, &channel_names)?;
    // Sized from the bytes present, never from the (untrusted) count field.
    let total: usize = p
        .channels
        .iter()
        .map(|c| c.codes.len() / 2 + c.wide_codes.len() / 4 + c.values.len() / 4)
        .sum();
    let mut values = Vec::with_capacity(total);
    let mut ends = Vec::with_capacity(p.channels.len());
    for c in &p.channels {
        c.push_volts(&mut values)?;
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

    fn finders(c: &BTreeMap<String, CodeConversion>) -> BTreeMap<String, CodeFinder> {
        c.iter()
            .map(|(k, &v)| (k.clone(), CodeFinder::new(v)))
            .collect()
    }

    fn conversion() -> CodeConversion {
        CodeConversion::linear_bits(16, -10.0, 10.0).unwrap()
    }

    fn record(conversion: &CodeConversion) -> SamplesRecord {
        SamplesRecord {
            first_sample: 42,
            count: 3,
            t_first_ns: 11,
            t_acq_ns: 22,
            channels: BTreeMap::from([
                (
                    "coded".to_string(),
                    vec![
                        conversion.volts(0),
                        conversion.volts(32768),
                        conversion.volts(65535),
                    ],
                ),
                ("free".to_string(), vec![0.1, f32::NAN, -2.5]),
            ]),
        }
    }

    fn bits(r: &SamplesRecord) -> BTreeMap<String, Vec<u32>> {
        r.channels
            .iter()
            .map(|(k, v)| (k.clone(), v.iter().map(|x| x.to_bits()).collect()))
            .collect()
    }

    #[test]
    fn codes_and_values_come_back_bit_for_bit() {
        let c = conversion();
        let r = record(&c);
        let conversions = BTreeMap::from([("coded".to_string(), c), ("free".to_string(), c)]);
        let mut out = Vec::new();
        let written =
            encode_sample_codes(&r, &finders(&conversions), &mut Vec::new(), &mut out).unwrap();
        // "free" holds values no code gives: written as volts.
        assert_eq!(
            written,
            CodesWritten {
                coded: 1,
                as_values: 1
            }
        );
        let back = decode_sample_codes(&out).unwrap();
        assert_eq!(back.first_sample, 42);
        assert_eq!(bits(&back), bits(&r));
        let block = decode_sample_codes_block(&out, None).unwrap();
        assert_eq!(bits(&block.to_record()), bits(&r));
        let again = decode_sample_codes_block(&out, Some(&block.names)).unwrap();
        assert!(Arc::ptr_eq(&again.names, &block.names));
    }

    #[test]
    fn a_coded_channel_takes_two_bytes_a_sample() {
        let c = conversion();
        let mut r = record(&c);
        r.channels.remove("free");
        let long: Vec<f32> = (0..1000).map(|i| c.volts(i * 7)).collect();
        r.channels.insert("coded".into(), long);
        r.count = 1000;
        let mut out = Vec::new();
        let conversions = BTreeMap::from([("coded".to_string(), c)]);
        encode_sample_codes(&r, &finders(&conversions), &mut Vec::new(), &mut out).unwrap();
        assert!(out.len() < 2000 + 120, "{} bytes", out.len());
        assert_eq!(bits(&decode_sample_codes(&out).unwrap()), bits(&r));
    }

    #[test]
    fn wide_converters_and_curved_calibrations_round_trip() {
        let wide = CodeConversion::range(-5.0, 5.0, (1 << 18) - 1).unwrap();
        let curved =
            CodeConversion::new(65535, 32768.0, &[0.01, 3.0e-4, 1.0e-12, -2.0e-17]).unwrap();
        let r = SamplesRecord {
            first_sample: 0,
            count: 2,
            t_first_ns: 0,
            t_acq_ns: 0,
            channels: BTreeMap::from([
                ("a".to_string(), vec![wide.volts(0), wide.volts(200_000)]),
                ("b".to_string(), vec![curved.volts(5), curved.volts(60_000)]),
            ]),
        };
        let conversions = BTreeMap::from([("a".to_string(), wide), ("b".to_string(), curved)]);
        let mut out = Vec::new();
        let written =
            encode_sample_codes(&r, &finders(&conversions), &mut Vec::new(), &mut out).unwrap();
        assert_eq!(written.coded, 2);
        assert_eq!(bits(&decode_sample_codes(&out).unwrap()), bits(&r));
    }

    #[test]
    fn damaged_messages_are_errors_not_panics() {
        let c = conversion();
        let conversions = BTreeMap::from([("coded".to_string(), c)]);
        let mut out = Vec::new();
        encode_sample_codes(
            &record(&c),
            &finders(&conversions),
            &mut Vec::new(),
            &mut out,
        )
        .unwrap();
        for n in 0..out.len() {
            assert!(decode_sample_codes(&out[..n]).is_err(), "cut at {n}");
        }
        let mut huge = out.clone();
        huge[36..40].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode_sample_codes(&huge)
            .unwrap_err()
            .contains("longer than"));
        // Flipping any byte never panics.
        for i in 0..out.len() {
            let mut bad = out.clone();
            bad[i] ^= 0xff;
            let _ = decode_sample_codes(&bad);
            let _ = decode_sample_codes_block(&bad, None);
        }
    }
}
