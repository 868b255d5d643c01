//! Axon Binary Format 1.x (`ABF `) and 2.x (`ABF2`) files, gap-free and episodic,
//! int16 or float32 samples.
//!
//! Written from pyABF's reader (swharden/pyABF, MIT; `abf1/headerV1.py`,
//! `abf2/*.py`, `abf.py`) and checked against it on the pyABF test files
//! (`recording/tests/import.rs`, `scripts/check_abf.py`): the same channel order,
//! names, units, sample rate, sweep count and scaled values. Values are in the ADC
//! channel's unit (`mV`, `pA`...), scaled as pyABF does:
//! `raw / instrument scale / signal gain / programmable gain [/ telegraph gain]
//! × ADC range / ADC resolution + instrument offset − signal offset`.
//!
//! Sweeps: a gap-free file (operation mode 3) is one sweep. Episodic files are split
//! evenly into `episodes` sweeps (as pyABF does). Sweep k starts at sample
//! `k × max(sweep length, round(episode start-to-start × rate))` (ABF 2; ABF 1: the
//! sweep length), so a pause between sweeps is a gap in the sample index; the
//! sweeps are also listed in the import metadata. Event-driven variable-length
//! files (operation mode 1) are refused (their sweeps need the synch array).
//!
//! Every offset and length read from the file is checked against the file's size
//! before it is used; the only allocations sized from the file are the sample
//! arrays, after the data section has been found to lie inside the file.
//! [`parse_abf_header`] reads the header alone (the bytes before the data
//! section) and gives the data's [`AbfLayout`], so that a long file's samples can
//! be decoded block by block ([`super::Imported::abf_blocks`]) instead of at once.

use hybrot_algo::codes::CodeConversion;
use std::collections::BTreeMap;

use super::{Channel, ImportError, Imported, SourceFormat, Sweep};

const BLOCK: u64 = 512;
/// ABF files have at most 16 ADC channels.
const MAX_CHANNELS: usize = 16;

/// Bounds-checked little-endian reads that name the offset in their error.
/// `data` is the file's first bytes (all of them, or its header before the data
/// section when the samples are streamed); ranges are checked against the
/// file's length `len`.
struct Bytes<'a> {
    data: &'a [u8],
    file: &'a str,
    len: u64,
}

impl<'a> Bytes<'a> {
    fn err(&self, offset: u64, reason: impl Into<String>) -> ImportError {
        ImportError::Abf {
            file: self.file.to_string(),
            offset,
            reason: reason.into(),
        }
    }

    /// That `len` bytes at `offset` lie inside the file.
    fn check(&self, offset: u64, len: u64, what: &str) -> Result<u64, ImportError> {
        match offset.checked_add(len) {
            Some(end) if end <= self.len => Ok(end),
            _ => Err(self.err(
                offset,
                format!(
                    "{what}: {len} bytes at byte {offset} go past the end of the file \
                     ({} bytes)",
                    self.len
                ),
            )),
        }
    }

    fn slice(&self, offset: u64, len: u64, what: &str) -> Result<&'a [u8], ImportError> {
        let end = self.check(offset, len, what)?;
        if end > self.data.len() as u64 {
            return Err(ImportError::AbfHeaderAfterData {
                file: self.file.to_string(),
                offset,
            });
        }
        Ok(&self.data[offset as usize..end as usize])
    }

    fn array<const N: usize>(&self, offset: u64, what: &str) -> Result<[u8; N], ImportError> {
        let s = self.slice(offset, N as u64, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    fn i16(&self, offset: u64, what: &str) -> Result<i16, ImportError> {
        Ok(i16::from_le_bytes(self.array(offset, what)?))
    }

    fn u16(&self, offset: u64, what: &str) -> Result<u16, ImportError> {
        Ok(u16::from_le_bytes(self.array(offset, what)?))
    }

    fn i32(&self, offset: u64, what: &str) -> Result<i32, ImportError> {
        Ok(i32::from_le_bytes(self.array(offset, what)?))
    }

    fn u32(&self, offset: u64, what: &str) -> Result<u32, ImportError> {
        Ok(u32::from_le_bytes(self.array(offset, what)?))
    }

    fn i64(&self, offset: u64, what: &str) -> Result<i64, ImportError> {
        Ok(i64::from_le_bytes(self.array(offset, what)?))
    }

    fn f32(&self, offset: u64, what: &str) -> Result<f32, ImportError> {
        Ok(f32::from_le_bytes(self.array(offset, what)?))
    }

    /// A fixed-width ASCII field as pyABF reads it (non-ASCII bytes dropped, NULs and
    /// surrounding whitespace trimmed).
    fn ascii(&self, offset: u64, len: u64, what: &str) -> Result<String, ImportError> {
        Ok(clean_ascii(self.slice(offset, len, what)?))
    }
}

fn clean_ascii(bytes: &[u8]) -> String {
    let s: String = bytes
        .iter()
        .filter(|b| b.is_ascii())
        .map(|&b| b as char)
        .collect();
    s.trim_matches(|c: char| c == '\0' || c.is_whitespace())
        .to_string()
}

/// Channel scaling: value = raw × gain + offset.
#[derive(Debug, Clone, Copy)]
struct Scale {
    gain: f64,
    offset: f64,
}

/// What both header versions provide.
struct Header {
    version: String,
    operation_mode: i16,
    episodes: u64,
    /// Interleaved points in the data section, all channels.
    points: u64,
    data_start: u64,
    /// 0 = int16, 1 = float32.
    data_format: u16,
    rate_hz: f64,
    /// Start-to-start interval of episodes (s), 0 when unknown.
    episode_interval_s: f64,
    names: Vec<String>,
    units: Vec<String>,
    scales: Vec<Scale>,
    metadata: BTreeMap<String, String>,
}

/// Reads an ABF 1.x or 2.x file (see the module docs), every sample decoded.
pub fn parse_abf(data: &[u8], file: &str) -> Result<Imported, ImportError> {
    let b = Bytes {
        data,
        file,
        len: data.len() as u64,
    };
    let (mut imported, layout) = build(&b, header(&b)?)?;
    let raw = b.slice(layout.data_start, layout.bytes(), "data section")?;
    imported.data = (0..layout.decode.len())
        .map(|_| Vec::with_capacity(layout.frames))
        .collect();
    layout.decode_frames(raw, &mut imported.data);
    Ok(imported)
}

/// Where the data section of an ABF file starts, from its first bytes (`None`
/// when they are too short or not ABF): the header lies before it.
pub fn data_section_start(head: &[u8]) -> Option<u64> {
    let at = |o: usize| head.get(o..o + 4).and_then(|b| b.try_into().ok());
    match head.get(..4)? {
        b"ABF2" => Some(u64::from(u32::from_le_bytes(at(76 + 16 * 10)?)) * BLOCK),
        b"ABF " => Some(u64::try_from(i32::from_le_bytes(at(40)?)).ok()? * BLOCK),
        _ => None,
    }
}

/// An ABF file's header parsed from `head` (its first bytes, up to the data
/// section at least) and the file's length: the recording with no samples in
/// `data`, and where the samples are. [`ImportError::AbfHeaderAfterData`] when
/// a header field lies past `head` (a file whose sections follow its data).
pub fn parse_abf_header(
    head: &[u8],
    file_len: u64,
    file: &str,
) -> Result<(Imported, AbfLayout), ImportError> {
    let b = Bytes {
        data: head,
        file,
        len: file_len,
    };
    build(&b, header(&b)?)
}

fn header(b: &Bytes<'_>) -> Result<Header, ImportError> {
    let magic = b.array::<4>(0, "file signature")?;
    match &magic {
        b"ABF2" => header_v2(b),
        b"ABF " => header_v1(b),
        _ => Err(b.err(
            0,
            format!(
                "not an ABF file (signature {:?})",
                String::from_utf8_lossy(&magic)
            ),
        )),
    }
}

/// How a channel's points become values.
#[derive(Debug, Clone, Copy)]
enum Decode {
    Float,
    Code(CodeConversion),
    Scaled(Scale),
}

/// Where an ABF file's samples lie and how each becomes a value: what
/// [`parse_abf`] decodes at once and a streaming import frame by frame.
#[derive(Debug, Clone)]
pub struct AbfLayout {
    /// Byte offset of the first frame.
    pub data_start: u64,
    /// Frames (one point per channel) that make whole sweeps.
    pub frames: usize,
    point_size: usize,
    decode: Vec<Decode>,
}

impl AbfLayout {
    /// Bytes of one frame.
    pub fn frame_bytes(&self) -> usize {
        self.point_size * self.decode.len()
    }

    /// Bytes of the frames used.
    pub fn bytes(&self) -> u64 {
        self.frames as u64 * self.frame_bytes() as u64
    }

    /// Channel `c`'s value in `frame` (one frame's bytes).
    pub fn value(&self, frame: &[u8], c: usize) -> f32 {
        let at = c * self.point_size;
        match self.decode[c] {
            Decode::Float => {
                f32::from_le_bytes([frame[at], frame[at + 1], frame[at + 2], frame[at + 3]])
            }
            Decode::Code(conversion) => {
                let raw = i16::from_le_bytes([frame[at], frame[at + 1]]);
                conversion.volts((i32::from(raw) + 32768) as u32)
            }
            Decode::Scaled(s) => {
                let raw = i16::from_le_bytes([frame[at], frame[at + 1]]);
                (f64::from(raw) * s.gain + s.offset) as f32
            }
        }
    }

    /// Appends every whole frame of `raw` to the channels' arrays (one per channel).
    fn decode_frames(&self, raw: &[u8], out: &mut [Vec<f32>]) {
        for frame in raw.chunks_exact(self.frame_bytes()).take(self.frames) {
            for (c, column) in out.iter_mut().enumerate() {
                column.push(self.value(frame, c));
            }
        }
    }
}

fn unsupported(b: &Bytes<'_>, reason: String) -> ImportError {
    ImportError::AbfUnsupported {
        file: b.file.to_string(),
        reason,
    }
}

/// A channel's scaling fields as the header gives them.
struct RawScale {
    inst_scale: f32,
    signal_gain: f32,
    prog_gain: f32,
    /// The telegraph's additional gain, when the telegraph is enabled.
    telegraph: Option<f32>,
    range: f32,
    resolution: i32,
    inst_offset: f32,
    signal_offset: f32,
}

/// pyABF's scaling; a zero or non-finite factor is an error at `at`.
fn scale_of(b: &Bytes<'_>, at: u64, r: RawScale) -> Result<Scale, ImportError> {
    let mut gain = 1.0f64;
    for (v, what) in [
        (r.inst_scale, "instrument scale factor"),
        (r.signal_gain, "signal gain"),
        (r.prog_gain, "programmable gain"),
    ]
    .into_iter()
    .chain(r.telegraph.map(|t| (t, "telegraph gain")))
    {
        let v = f64::from(v);
        if !(v.is_finite() && v != 0.0) {
            return Err(b.err(at, format!("{what} is {v}: the values cannot be scaled")));
        }
        gain /= v;
    }
    if r.resolution <= 0 || !r.range.is_finite() {
        return Err(b.err(
            at,
            format!(
                "ADC range {} / resolution {}: the values cannot be scaled",
                r.range, r.resolution
            ),
        ));
    }
    gain *= f64::from(r.range);
    gain /= f64::from(r.resolution);
    let offset = f64::from(r.inst_offset) - f64::from(r.signal_offset);
    if !offset.is_finite() {
        return Err(b.err(at, "channel offset is not finite"));
    }
    Ok(Scale { gain, offset })
}

/// `YYYYMMDD` and milliseconds since midnight as `YYYY-MM-DDTHH:MM:SS.mmm`.
fn date_time(date: u64, ms: u64) -> String {
    let (y, m, d) = (date / 10_000, date / 100 % 100, date % 100);
    let (h, min, s, milli) = (ms / 3_600_000, ms / 60_000 % 60, ms / 1000 % 60, ms % 1000);
    format!("{y:04}-{m:02}-{d:02}T{h:02}:{min:02}:{s:02}.{milli:03}")
}

/// The protocol's name as pyABF gives it: the file stem of a `.pro` path, else "None".
fn protocol_name(path: &str) -> String {
    if path.to_ascii_lowercase().ends_with(".pro") {
        let name = path.rsplit(['\\', '/']).next().unwrap_or(path);
        name.get(..name.len().saturating_sub(4))
            .unwrap_or(name)
            .to_string()
    } else {
        "None".into()
    }
}

fn header_v1(b: &Bytes<'_>) -> Result<Header, ImportError> {
    let version_f = b.f32(4, "file version")?;
    // pyABF: the digits of int(version × 1000), dot-separated (1.83 → 1.8.3.0).
    let digits = ((f64::from(version_f) * 1000.0) as i64).to_string();
    let version = digits
        .chars()
        .map(String::from)
        .collect::<Vec<_>>()
        .join(".");
    let operation_mode = b.i16(8, "operation mode")?;
    let acq_length = b.i32(10, "acquisition length")?;
    let points_ignored = b.i16(14, "points ignored")?;
    let episodes = b.i32(16, "episodes")?;
    let start_date = b.i32(20, "start date")?;
    let start_time_s = b.i32(24, "start time")?;
    let data_ptr = b.i32(40, "data section pointer")?;
    let data_format = b.i16(100, "data format")?;
    let n_channels = b.i16(120, "ADC channel count")?;
    let interval_us = b.f32(122, "ADC sample interval")?;
    let adc_range = b.f32(244, "ADC range")?;
    let adc_resolution = b.i32(252, "ADC resolution")?;
    let creator = b.ascii(294, 16, "creator")?;
    let start_ms = b.i16(366, "start milliseconds")?;
    let comment_old = b.ascii(310, 56, "file comment")?;
    let protocol_path = b.ascii(4898, 256, "protocol path")?;
    let comment_new = b.ascii(5154, 128, "file comment")?;

    if n_channels <= 0 || n_channels as usize > MAX_CHANNELS {
        return Err(b.err(120, format!("{n_channels} ADC channels (expected 1 to 16)")));
    }
    let n = n_channels as usize;
    if acq_length < 0 || episodes < 0 || data_ptr < 0 || points_ignored < 0 {
        return Err(b.err(10, "negative length, episode count or data pointer"));
    }
    let interval = f64::from(interval_us);
    if !(interval.is_finite() && interval > 0.0) {
        return Err(b.err(122, format!("sample interval {interval} µs")));
    }
    let rate_hz = 1e6 / interval / n as f64;
    let data_format = u16::try_from(data_format).unwrap_or(u16::MAX);
    let point_size = if data_format == 1 { 4 } else { 2 };

    let mut names = Vec::with_capacity(n);
    let mut units = Vec::with_capacity(n);
    let mut scales = Vec::with_capacity(n);
    let mut metadata = BTreeMap::new();
    for i in 0..n {
        let seq_at = 410 + 2 * i as u64;
        let physical = b.i16(seq_at, "ADC sampling sequence")?;
        if !(0..MAX_CHANNELS as i16).contains(&physical) {
            return Err(b.err(
                seq_at,
                format!("ADC sampling sequence names channel {physical}"),
            ));
        }
        let p = physical as u64;
        names.push(or_question(b.ascii(
            442 + 10 * p,
            10,
            "ADC channel name",
        )?));
        units.push(or_question(b.ascii(602 + 8 * p, 8, "ADC units")?));
        let telegraph_on = b.i16(4512 + 2 * p, "telegraph enable")? == 1;
        let telegraph = if telegraph_on {
            Some(b.f32(4576 + 4 * p, "telegraph gain")?)
        } else {
            None
        };
        let scale = scale_of(
            b,
            922 + 4 * p,
            RawScale {
                inst_scale: b.f32(922 + 4 * p, "instrument scale factor")?,
                signal_gain: b.f32(1050 + 4 * p, "signal gain")?,
                prog_gain: b.f32(730 + 4 * p, "programmable gain")?,
                telegraph,
                range: adc_range,
                resolution: adc_resolution,
                inst_offset: b.f32(986 + 4 * p, "instrument offset")?,
                signal_offset: b.f32(1114 + 4 * p, "signal offset")?,
            },
        )?;
        metadata.insert(format!("abf_channel.{i}.adc"), physical.to_string());
        metadata.insert(format!("abf_channel.{i}.gain"), scale.gain.to_string());
        metadata.insert(format!("abf_channel.{i}.offset"), scale.offset.to_string());
        if let Some(t) = telegraph {
            metadata.insert(format!("abf_channel.{i}.telegraph_gain"), t.to_string());
        }
        scales.push(scale);
    }
    let comment = if comment_new.is_empty() {
        comment_old
    } else {
        comment_new
    };
    let creation = if start_date > 0 {
        date_time(
            start_date as u64,
            (start_time_s.max(0) as u64) * 1000 + start_ms.max(0) as u64,
        )
    } else {
        String::new()
    };
    metadata.insert("abf_creator".into(), creator);
    metadata.insert("abf_comment".into(), comment);
    metadata.insert("abf_protocol".into(), protocol_name(&protocol_path));
    metadata.insert("abf_protocol_path".into(), protocol_path);
    metadata.insert("abf_creation_date".into(), creation);
    metadata.insert("abf_adc_range".into(), adc_range.to_string());
    metadata.insert("abf_adc_resolution".into(), adc_resolution.to_string());
    Ok(Header {
        version,
        operation_mode,
        episodes: episodes as u64,
        points: acq_length as u64,
        data_start: data_ptr as u64 * BLOCK + points_ignored as u64 * point_size,
        data_format,
        rate_hz,
        episode_interval_s: 0.0,
        names,
        units,
        scales,
        metadata,
    })
}

fn or_question(s: String) -> String {
    if s.is_empty() {
        "?".into()
    } else {
        s
    }
}

/// An ABF 2 section pointer: (byte start, entry size, entry count), the whole
/// section checked to lie inside the file.
fn section(b: &Bytes<'_>, at: u64, name: &str) -> Result<(u64, u64, u64), ImportError> {
    let block = u64::from(b.u32(at, name)?);
    let size = u64::from(b.u32(at + 4, name)?);
    let count = b.i64(at + 8, name)?;
    let count =
        u64::try_from(count).map_err(|_| b.err(at + 8, format!("{name}: {count} entries")))?;
    let start = block
        .checked_mul(BLOCK)
        .ok_or_else(|| b.err(at, format!("{name}: block {block} overflows")))?;
    let total = size.checked_mul(count).ok_or_else(|| {
        b.err(
            at + 4,
            format!("{name}: {count} entries of {size} bytes overflow"),
        )
    })?;
    b.check(start, total, name)?;
    Ok((start, size, count))
}

fn header_v2(b: &Bytes<'_>) -> Result<Header, ImportError> {
    let v = b.array::<4>(4, "file version")?;
    let version = format!("{}.{}.{}.{}", v[3], v[2], v[1], v[0]);
    let episodes = u64::from(b.u32(12, "episodes")?);
    let start_date = u64::from(b.u32(16, "start date")?);
    let start_ms = u64::from(b.u32(20, "start time")?);
    let data_format = b.u16(30, "data format")?;
    let creator_index = b.u32(60, "creator name index")?;
    let protocol_index = b.u32(72, "protocol path index")?;

    let (proto, proto_size, proto_count) = section(b, 76, "protocol section")?;
    if proto_count < 1 || proto_size < 136 {
        return Err(b.err(76, "the protocol section is missing or too short"));
    }
    let operation_mode = b.i16(proto, "operation mode")?;
    let interval_us = f64::from(b.f32(proto + 2, "ADC sequence interval")?);
    let episode_interval_s = f64::from(b.f32(proto + 62, "episode start-to-start")?);
    let adc_range = b.f32(proto + 110, "ADC range")?;
    let adc_resolution = b.i32(proto + 118, "ADC resolution")?;
    let comment_index = b.i32(proto + 132, "file comment index")?;
    if !(interval_us.is_finite() && interval_us > 0.0) {
        return Err(b.err(proto + 2, format!("sample interval {interval_us} µs")));
    }

    let strings = indexed_strings(b)?;
    let string = |i: i64| -> String {
        usize::try_from(i)
            .ok()
            .and_then(|i| strings.get(i))
            .cloned()
            .unwrap_or_default()
    };

    let (adc, adc_size, adc_count) = section(b, 92, "ADC section")?;
    if adc_count == 0 || adc_count as usize > MAX_CHANNELS {
        return Err(b.err(92, format!("{adc_count} ADC channels (expected 1 to 16)")));
    }
    if adc_size < 82 {
        return Err(b.err(
            96,
            format!("ADC entries of {adc_size} bytes (expected ≥ 82)"),
        ));
    }
    let n = adc_count as usize;
    let mut names = Vec::with_capacity(n);
    let mut units = Vec::with_capacity(n);
    let mut scales = Vec::with_capacity(n);
    let mut metadata = BTreeMap::new();
    for i in 0..n {
        let e = adc + i as u64 * adc_size;
        let adc_num = b.i16(e, "ADC number")?;
        let telegraph_on = b.i16(e + 2, "telegraph enable")? == 1;
        let telegraph = if telegraph_on {
            Some(b.f32(e + 6, "telegraph gain")?)
        } else {
            None
        };
        let scale = scale_of(
            b,
            e,
            RawScale {
                inst_scale: b.f32(e + 40, "instrument scale factor")?,
                signal_gain: b.f32(e + 48, "signal gain")?,
                prog_gain: b.f32(e + 28, "programmable gain")?,
                telegraph,
                range: adc_range,
                resolution: adc_resolution,
                inst_offset: b.f32(e + 44, "instrument offset")?,
                signal_offset: b.f32(e + 52, "signal offset")?,
            },
        )?;
        names.push(or_question(string(i64::from(
            b.i32(e + 74, "channel name index")?,
        ))));
        units.push(or_question(string(i64::from(
            b.i32(e + 78, "units index")?,
        ))));
        metadata.insert(format!("abf_channel.{i}.adc"), adc_num.to_string());
        metadata.insert(format!("abf_channel.{i}.gain"), scale.gain.to_string());
        metadata.insert(format!("abf_channel.{i}.offset"), scale.offset.to_string());
        metadata.insert(
            format!("abf_channel.{i}.lowpass_hz"),
            b.f32(e + 56, "lowpass filter")?.to_string(),
        );
        if let Some(t) = telegraph {
            metadata.insert(format!("abf_channel.{i}.telegraph_gain"), t.to_string());
        }
        scales.push(scale);
    }

    let (data_start, point_size, points) = section(b, 236, "data section")?;
    let expected = if data_format == 1 { 4 } else { 2 };
    if point_size != expected {
        return Err(b.err(
            240,
            format!(
                "data points of {point_size} bytes, but data format {data_format} means {expected}"
            ),
        ));
    }
    let protocol_path = string(i64::from(protocol_index));
    metadata.insert("abf_creator".into(), string(i64::from(creator_index)));
    metadata.insert("abf_comment".into(), string(i64::from(comment_index)));
    metadata.insert("abf_protocol".into(), protocol_name(&protocol_path));
    metadata.insert("abf_protocol_path".into(), protocol_path);
    metadata.insert(
        "abf_creation_date".into(),
        if start_date > 0 {
            date_time(start_date, start_ms)
        } else {
            String::new()
        },
    );
    metadata.insert("abf_adc_range".into(), adc_range.to_string());
    metadata.insert("abf_adc_resolution".into(), adc_resolution.to_string());
    metadata.insert(
        "abf_episode_start_to_start_s".into(),
        episode_interval_s.to_string(),
    );
    Ok(Header {
        version,
        operation_mode,
        episodes,
        points,
        data_start,
        data_format,
        rate_hz: 1e6 / interval_us,
        episode_interval_s,
        names,
        units,
        scales,
        metadata,
    })
}

/// The ABF 2 strings section's indexed strings, as pyABF splits them: the first
/// string block from its last `\0\0` on, split at `\0`, the first piece dropped;
/// `µ` becomes `u`.
fn indexed_strings(b: &Bytes<'_>) -> Result<Vec<String>, ImportError> {
    let (start, size, count) = section(b, 220, "strings section")?;
    if count == 0 || size == 0 {
        return Ok(Vec::new());
    }
    let raw = b.slice(start, size, "strings section")?;
    let from = raw.windows(2).rposition(|w| w == [0, 0]).unwrap_or(0);
    let tail = &raw[from..];
    Ok(tail
        .split(|&c| c == 0)
        .skip(1)
        .map(|s| {
            let s: Vec<u8> = s
                .iter()
                .map(|&c| if c == 0xb5 { b'u' } else { c })
                .collect();
            String::from_utf8_lossy(&s).trim().to_string()
        })
        .collect())
}

fn build(b: &Bytes<'_>, h: Header) -> Result<(Imported, AbfLayout), ImportError> {
    let n = h.names.len();
    if !(h.rate_hz.is_finite() && h.rate_hz > 0.0 && h.rate_hz <= super::MAX_RATE_HZ) {
        return Err(b.err(0, format!("sample rate {} Hz", h.rate_hz)));
    }
    if h.data_format > 1 {
        return Err(unsupported(b, format!("data format {}", h.data_format)));
    }
    if h.operation_mode == 1 {
        return Err(unsupported(
            b,
            "event-driven variable-length sweeps (operation mode 1)".into(),
        ));
    }
    let point_size: u64 = if h.data_format == 1 { 4 } else { 2 };
    let bytes_len = h
        .points
        .checked_mul(point_size)
        .ok_or_else(|| b.err(0, format!("{} data points overflow", h.points)))?;
    b.check(h.data_start, bytes_len, "data section")?;
    if !h.points.is_multiple_of(n as u64) {
        return Err(b.err(
            h.data_start,
            format!(
                "{} data points are not a multiple of {n} channels",
                h.points
            ),
        ));
    }
    let per_channel = (h.points / n as u64) as usize;
    let gap_free = h.operation_mode == 3;
    let sweep_count = if gap_free { 1 } else { h.episodes.max(1) };
    if sweep_count > per_channel.max(1) as u64 {
        return Err(b.err(
            16,
            format!("{sweep_count} sweeps for {per_channel} samples per channel"),
        ));
    }
    let sweep_len = per_channel / sweep_count as usize;
    // Points past the last whole sweep (pyABF ignores them too).
    let used = sweep_len * sweep_count as usize;
    let interval_samples = (h.episode_interval_s * h.rate_hz).round();
    let stride = if interval_samples.is_finite() && interval_samples > sweep_len as f64 {
        (interval_samples as u64).min(u64::MAX / sweep_count.max(1))
    } else {
        sweep_len as u64
    };
    let sweeps: Vec<Sweep> = (0..sweep_count)
        .map(|k| Sweep {
            first_sample: k * stride,
            len: sweep_len,
        })
        .collect();
    // int16 samples: code = raw + 32768 under a polynomial around 32768, so that
    // the value is offset + gain × raw in f64 as before, and the recording can
    // store the file's own integers.
    let conversions: Vec<Option<CodeConversion>> = (0..n)
        .map(|c| {
            let s = h.scales.get(c)?;
            (h.data_format != 1)
                .then(|| CodeConversion::new(65535, 32768.0, &[s.offset, s.gain]).ok())
                .flatten()
        })
        .collect();
    let decode = (0..n)
        .map(
            |c| match (h.data_format, conversions.get(c).copied().flatten()) {
                (1, _) => Ok(Decode::Float),
                (_, Some(conversion)) => Ok(Decode::Code(conversion)),
                (_, None) => h
                    .scales
                    .get(c)
                    .map(|s| Decode::Scaled(*s))
                    .ok_or_else(|| b.err(0, format!("channel {c} has no scaling"))),
            },
        )
        .collect::<Result<Vec<Decode>, ImportError>>()?;
    let layout = AbfLayout {
        data_start: h.data_start,
        frames: used,
        point_size: point_size as usize,
        decode,
    };
    let mut metadata = h.metadata;
    metadata.insert("abf_version".into(), h.version.clone());
    metadata.insert("abf_operation_mode".into(), h.operation_mode.to_string());
    metadata.insert(
        "abf_mode".into(),
        if gap_free { "gap-free" } else { "episodic" }.into(),
    );
    metadata.insert("abf_sweep_count".into(), sweep_count.to_string());
    metadata.insert("abf_sweep_length".into(), sweep_len.to_string());
    metadata.insert(
        "abf_data_format".into(),
        if h.data_format == 1 {
            "float32"
        } else {
            "int16"
        }
        .into(),
    );
    metadata.insert("abf_sample_rate_hz".into(), h.rate_hz.to_string());
    for (i, (name, unit)) in h.names.iter().zip(&h.units).enumerate() {
        metadata.insert(format!("abf_channel.{i}.name"), name.clone());
        metadata.insert(format!("abf_channel.{i}.unit"), unit.clone());
    }
    let mut channels: Vec<Channel> = Vec::with_capacity(n);
    for (i, (name, unit)) in h.names.iter().zip(&h.units).enumerate() {
        let name = super::unique_name(name, i, &channels);
        channels.push(Channel {
            name,
            unit: unit.clone(),
            source_index: i,
            conversion: conversions.get(i).copied().flatten(),
        });
    }
    Ok((
        Imported {
            format: SourceFormat::Abf,
            sample_rate_hz: h.rate_hz,
            channels,
            data: Vec::new(),
            sweeps,
            metadata,
        },
        layout,
    ))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn not_abf_and_truncated_headers_are_errors() {
        assert!(matches!(
            parse_abf(b"", "x.abf"),
            Err(ImportError::Abf { offset: 0, .. })
        ));
        assert!(matches!(
            parse_abf(b"RIFF0000", "x.abf"),
            Err(ImportError::Abf { offset: 0, .. })
        ));
        let e = parse_abf(b"ABF2\0\0\0\x02", "x.abf").unwrap_err();
        assert!(e.to_string().starts_with("x.abf: byte 12:"), "{e}");
        let e = parse_abf(b"ABF \0\0\0\0", "x.abf").unwrap_err();
        assert!(matches!(e, ImportError::Abf { .. }), "{e}");
    }

    #[test]
    fn dates_and_protocols() {
        assert_eq!(date_time(20161222, 53_987_945), "2016-12-22T14:59:47.945");
        assert_eq!(protocol_name("C:\\proto\\IV steps.pro"), "IV steps");
        assert_eq!(protocol_name(""), "None");
    }
}
