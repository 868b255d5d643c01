//! Comedi boards through comedilib (loaded at run time, `comedi-sys`).
//!
//! - Hardware timing ([`ComediStream`]): one streaming `comedi_command` on the AI
//!   subdevice (TRIG_TIMER scans at the pipeline rate over the configured channel
//!   list, `CMDF_WAKE_EOS` so a read returns after every scan); the device file is
//!   read by the sampling thread and parsed by [`crate::scan`]. An overrun or an
//!   ended stream is an error.
//! - Software timing ([`ComediTicked`]): one `comedi_data_read` per channel at each of
//!   the caller's deadlines.
//! - The analog output ([`ComediOutput`]): `comedi_data_write` through the AO range,
//!   opened by the injection stage on its own handle.
//! - [`inventory`]: what `hybrot devices` prints.

mod device;

use hybrot_algo::codes::CodeConversion;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use comedi_sys as sys;
use hybrot_config::{AnalogReference, ComediSettings, ComediTiming, Settings};
use hybrot_ipc_schema::MAX_CHANNELS;

use device::{aref_name, aref_value};
pub use device::{
    library_path, ComediError, Converter, Device, Library, RangeInfo, SubdeviceKind,
    DEBIAN_PACKAGE, LIBRARY_ENV,
};

use crate::scan::{SampleWidth, ScanAssembler, ScanBlock};
use crate::{
    AnalogOutput, CardDescription, CardError, OpenedSource, Source, StreamedSource, TickedSource,
};

fn describe(device: &Device) -> Result<CardDescription, ComediError> {
    Ok(CardDescription {
        backend: "comedi",
        board: format!("{} {}", device.driver_name()?, device.board_name()?),
        conversions: Vec::new(),
    })
}

/// One configured input: where it is on the board and how to convert it.
#[derive(Debug, Clone, Copy)]
struct Input {
    channel: u32,
    range: u32,
    aref: AnalogReference,
    converter: Converter,
    /// The converter's codes to volts, as every sample is converted and recorded.
    conversion: CodeConversion,
}

fn open_inputs(
    settings: &ComediSettings,
    pipeline_channels: usize,
) -> Result<(Device, u32, Vec<Input>), ComediError> {
    let lib = Library::load(settings.library.as_deref())?;
    let device = Device::open(&lib, &settings.device)?;
    let subdevice = device.find_subdevice(sys::COMEDI_SUBD_AI, "analog input")?;
    let mut inputs = Vec::with_capacity(settings.inputs.len());
    for (i, input) in settings.inputs.iter().enumerate().take(pipeline_channels) {
        device.check_channel(
            subdevice,
            input.channel,
            input.range,
            input.aref,
            &format!("acquire.card.inputs[{i}]"),
        )?;
        let converter = device.converter(subdevice, input.channel, input.range)?;
        inputs.push(Input {
            channel: input.channel,
            range: input.range,
            aref: input.aref,
            conversion: converter.conversion(device.path())?,
            converter,
        });
    }
    Ok((device, subdevice, inputs))
}

/// Opens a Comedi board's inputs for the acquisition stage (in the configured
/// timing mode). Nothing is written to its outputs.
pub(crate) fn open_source(
    settings: &ComediSettings,
    pipeline: &Settings,
) -> Result<OpenedSource, CardError> {
    let channels = pipeline.pipeline.channels.len();
    let (device, subdevice, inputs) = open_inputs(settings, channels)?;
    let description = CardDescription {
        conversions: inputs.iter().map(|i| Some(i.conversion)).collect(),
        ..describe(&device)?
    };
    for (name, input) in pipeline.pipeline.channels.iter().zip(&inputs) {
        let r = input.converter.range();
        tracing::info!(
            "{name}: {} AI{} range {} [{}, {}] {} aref {}{}",
            device.path(),
            input.channel,
            input.range,
            r.min,
            r.max,
            r.unit,
            aref_name(input.aref),
            if input.converter.soft_calibrated() {
                ", soft-calibrated"
            } else {
                ""
            }
        );
    }
    let source = match settings.timing {
        ComediTiming::Software => Source::Ticked(Box::new(ComediTicked {
            device,
            subdevice,
            inputs,
        })),
        ComediTiming::Hardware => Source::Streamed(Box::new(ComediStream::new(
            device,
            subdevice,
            inputs,
            pipeline.pipeline.sample_period_ns(),
        )?)),
    };
    Ok(OpenedSource {
        description,
        source,
    })
}

/// Checks, before any stage starts, that the board the settings describe can run
/// them: comedilib loads, the device opens, every input channel, range and reference
/// exists, the streaming command (hardware timing) is accepted at the exact rate,
/// and the output channel and range exist. Nothing is started or written.
pub fn preflight(
    settings: &ComediSettings,
    pipeline: &Settings,
) -> Result<CardDescription, ComediError> {
    let (device, subdevice, inputs) = open_inputs(settings, pipeline.pipeline.channels.len())?;
    let description = describe(&device)?;
    if settings.timing == ComediTiming::Hardware {
        // Validates the command (and the rate) without running it.
        drop(ComediStream::new(
            device,
            subdevice,
            inputs,
            pipeline.pipeline.sample_period_ns(),
        )?);
    } else {
        drop(device);
    }
    drop(ComediOutput::open(
        settings,
        pipeline.inject.output_channel,
    )?);
    Ok(description)
}

/// Software timing: the caller's deadline loop asks for one value per input.
pub struct ComediTicked {
    device: Device,
    subdevice: u32,
    inputs: Vec<Input>,
}

impl TickedSource for ComediTicked {
    fn read_tick(&mut self, values: &mut [f32]) -> Result<(), CardError> {
        for (slot, input) in values.iter_mut().zip(&self.inputs) {
            let raw = self.device.data_read(
                self.subdevice,
                input.channel,
                input.range,
                aref_value(input.aref),
            )?;
            *slot = input.conversion.volts(raw);
        }
        Ok(())
    }
}

/// Builds the streaming command: scans every `period_ns` over `chanlist`, forever,
/// waking the reader at the end of every scan.
pub fn stream_command(subdevice: u32, period_ns: u64, chanlist: &mut [u32]) -> sys::comedi_cmd {
    let n = chanlist.len() as u32;
    sys::comedi_cmd {
        subdev: subdevice,
        flags: sys::CMDF_WAKE_EOS,
        start_src: sys::TRIG_NOW,
        start_arg: 0,
        scan_begin_src: sys::TRIG_TIMER,
        scan_begin_arg: period_ns.min(u64::from(u32::MAX)) as u32,
        // Channels converted back to back, as fast as the board goes: the driver
        // picks the convert period (test stage 3/4 fills it in).
        convert_src: sys::TRIG_TIMER,
        convert_arg: 0,
        scan_end_src: sys::TRIG_COUNT,
        scan_end_arg: n,
        stop_src: sys::TRIG_NONE,
        stop_arg: 0,
        chanlist: chanlist.as_mut_ptr(),
        chanlist_len: n,
        data: std::ptr::null_mut(),
        data_len: 0,
    }
}

fn test_stage_name(stage: i32) -> &'static str {
    match stage {
        1 => "unsupported trigger source",
        2 => "incompatible trigger sources",
        3 => "argument out of range",
        4 => "argument adjusted to what the board can do",
        5 => "channel list not supported",
        _ => "unknown",
    }
}

/// Runs `comedi_command_test` until the board accepts the command unchanged, as
/// comedilib's examples do (arguments may be adjusted twice). Returns the command as
/// accepted.
pub fn validate_command(device: &Device, cmd: &mut sys::comedi_cmd) -> Result<(), ComediError> {
    for _ in 0..3 {
        match device.command_test(cmd)? {
            0 => return Ok(()),
            3 | 4 => continue,
            stage => {
                return Err(ComediError::Command {
                    device: device.path().to_string(),
                    stage,
                    what: test_stage_name(stage),
                })
            }
        }
    }
    Err(ComediError::Command {
        device: device.path().to_string(),
        stage: 4,
        what: "arguments still adjusted after three tests",
    })
}

/// Hardware timing: the board's scan clock takes the samples; the reader gets
/// them in blocks with their scan index.
pub struct ComediStream {
    device: Device,
    subdevice: u32,
    inputs: Vec<Input>,
    chanlist: Vec<u32>,
    cmd: sys::comedi_cmd,
    period_ns: u64,
    assembler: ScanAssembler,
    buffer: Vec<u8>,
    fd: i32,
    running: bool,
}

// SAFETY: the raw pointer in `cmd` points into `chanlist`, owned by the same value
// and moved with it (a Vec's heap buffer does not move).
unsafe impl Send for ComediStream {}

impl ComediStream {
    fn new(
        device: Device,
        subdevice: u32,
        inputs: Vec<Input>,
        period_ns: u64,
    ) -> Result<Self, ComediError> {
        let flags = device.subdevice_flags(subdevice)?;
        if flags & (sys::SDF_CMD_READ | sys::SDF_CMD) == 0 {
            return Err(ComediError::Unsupported {
                device: device.path().to_string(),
                what: format!(
                    "subdevice {subdevice} cannot stream (no command support): use \
                     acquire.card.timing = \"software\""
                ),
            });
        }
        let width = if flags & sys::SDF_LSAMPL != 0 {
            SampleWidth::Bits32
        } else {
            SampleWidth::Bits16
        };
        let mut chanlist: Vec<u32> = inputs
            .iter()
            .map(|i| sys::cr_pack(i.channel, i.range, aref_value(i.aref)))
            .collect();
        let mut cmd = stream_command(subdevice, period_ns, &mut chanlist);
        validate_command(&device, &mut cmd)?;
        // The test may have rewritten the pointer's target only, never the pointer;
        // point it at our list again anyway before every use.
        cmd.chanlist = chanlist.as_mut_ptr();
        let accepted = u64::from(cmd.scan_begin_arg);
        if accepted != period_ns {
            return Err(ComediError::Rate {
                device: device.path().to_string(),
                requested_ns: period_ns,
                accepted_ns: accepted,
            });
        }
        let fd = device.fileno()?;
        let channels = inputs.len().min(MAX_CHANNELS);
        let assembler = ScanAssembler::new(channels, width);
        let buffer = vec![0u8; ScanBlock::CAPACITY * assembler.scan_bytes()];
        tracing::info!(
            "{}: streaming {} channels every {} ns (convert every {} ns), buffer {} bytes",
            device.path(),
            channels,
            accepted,
            cmd.convert_arg,
            device.buffer_size(subdevice).unwrap_or(0)
        );
        Ok(Self {
            device,
            subdevice,
            inputs,
            chanlist,
            cmd,
            period_ns: accepted,
            assembler,
            buffer,
            fd,
            running: false,
        })
    }

    fn ended(&self) -> ComediError {
        let flags = self.device.subdevice_flags(self.subdevice).unwrap_or(0);
        let scans = self.assembler.scans();
        let device = self.device.path().to_string();
        if flags & sys::SDF_RUNNING == 0 {
            // A stream set to run forever only stops on an error: in comedi that is
            // a buffer overrun (the stand-in device also ends its stream that way).
            ComediError::Overrun { device, scans }
        } else {
            ComediError::StreamEnded { device, scans }
        }
    }
}

impl StreamedSource for ComediStream {
    fn start(&mut self) -> Result<(), CardError> {
        self.cmd.chanlist = self.chanlist.as_mut_ptr();
        self.device.command(&mut self.cmd)?;
        self.running = true;
        Ok(())
    }

    fn read_scans(&mut self, block: &mut ScanBlock, timeout_ms: i32) -> Result<usize, CardError> {
        let want = self
            .assembler
            .bytes_for(block.room())
            .min(self.buffer.len());
        if want == 0 {
            return Ok(0);
        }
        let mut pfd = libc::pollfd {
            fd: self.fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd.
        let ready = unsafe { libc::poll(&mut pfd, 1, timeout_ms) };
        if ready == 0 {
            return Ok(0);
        }
        if ready < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                return Ok(0);
            }
            return Err(ComediError::Read {
                device: self.device.path().to_string(),
                source: e,
            }
            .into());
        }
        // SAFETY: the buffer has `want` writable bytes.
        let n = unsafe { libc::read(self.fd, self.buffer.as_mut_ptr().cast(), want) };
        if n < 0 {
            let e = std::io::Error::last_os_error();
            return match e.raw_os_error() {
                Some(libc::EINTR) | Some(libc::EAGAIN) => Ok(0),
                // The kernel's word for a buffer overrun.
                Some(libc::EPIPE) => Err(ComediError::Overrun {
                    device: self.device.path().to_string(),
                    scans: self.assembler.scans(),
                }
                .into()),
                _ => Err(ComediError::Read {
                    device: self.device.path().to_string(),
                    source: e,
                }
                .into()),
            };
        }
        if n == 0 {
            self.running = false;
            return Err(self.ended().into());
        }
        let before = block.len;
        let inputs = &self.inputs;
        let bytes = &self.buffer[..n as usize];
        let mut values = [0.0f32; MAX_CHANNELS];
        self.assembler.feed(bytes, |index, raw| {
            for ((slot, input), r) in values.iter_mut().zip(inputs).zip(raw) {
                *slot = input.conversion.volts(*r);
            }
            // Cannot fail: at most `room` scans were read and they are consecutive.
            let _ = block.push(index, &values[..raw.len()]);
        });
        Ok(block.len - before)
    }

    fn scan_period_ns(&self) -> u64 {
        self.period_ns
    }

    fn stop(&mut self) {
        if self.running {
            if let Err(e) = self.device.cancel(self.subdevice) {
                tracing::warn!("{e}");
            }
            self.running = false;
        }
    }
}

impl Drop for ComediStream {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The analog output the injection stage writes: one channel of the board's AO
/// subdevice, on the injection process's own device handle.
pub struct ComediOutput {
    device: Device,
    subdevice: u32,
    channel: u32,
    range: u32,
    aref: u32,
    converter: Converter,
    channels: usize,
}

impl ComediOutput {
    /// Opens `output_channel` of the AO subdevice of the configured board.
    pub fn open(settings: &ComediSettings, output_channel: usize) -> Result<Self, ComediError> {
        let lib = Library::load(settings.library.as_deref())?;
        let device = Device::open(&lib, &settings.device)?;
        let subdevice = device.find_subdevice(sys::COMEDI_SUBD_AO, "analog output")?;
        let channel = u32::try_from(output_channel).unwrap_or(u32::MAX);
        device.check_channel(
            subdevice,
            channel,
            settings.output_range,
            settings.output_aref,
            "inject.output_channel / acquire.card.output_range",
        )?;
        let converter = device.converter(subdevice, channel, settings.output_range)?;
        let channels = device.channel_count(subdevice)? as usize;
        let r = converter.range();
        tracing::info!(
            "output: {} AO{channel} range {} [{}, {}] {}",
            device.path(),
            settings.output_range,
            r.min,
            r.max,
            r.unit
        );
        Ok(Self {
            device,
            subdevice,
            channel,
            range: settings.output_range,
            aref: aref_value(settings.output_aref),
            converter,
            channels,
        })
    }
}

/// Sets every channel of the board's AO subdevice to 0 V, the injection channel
/// (`output_channel`) first, each in `settings.output_range` (range 0 where a channel
/// lacks it). For after the injection stage has stopped (`hybrot zero-output`): a
/// channel that fails does not stop the others, the failures come back with the
/// channels that were zeroed.
pub fn zero_every_output(
    settings: &ComediSettings,
    output_channel: usize,
) -> Result<ZeroedOutputs, CardError> {
    let mut main = ComediOutput::open(settings, output_channel)?;
    main.write(output_channel, 0.0)?;
    let mut report = ZeroedOutputs {
        zeroed: vec![output_channel],
        failed: Vec::new(),
    };
    for channel in (0..main.channels).filter(|&c| c != output_channel) {
        match main.zero_other(channel as u32) {
            Ok(()) => report.zeroed.push(channel),
            Err(e) => report.failed.push((channel, e.into())),
        }
    }
    Ok(report)
}

/// What [`zero_every_output`] did.
#[derive(Debug)]
pub struct ZeroedOutputs {
    /// Channels now at 0 V, the injection channel first.
    pub zeroed: Vec<usize>,
    /// Channels that could not be written, and why.
    pub failed: Vec<(usize, CardError)>,
}

impl ComediOutput {
    fn zero_other(&self, channel: u32) -> Result<(), ComediError> {
        let ranges = self.device.range_count(self.subdevice, channel)?;
        let range = if self.range < ranges { self.range } else { 0 };
        let converter = self.device.converter(self.subdevice, channel, range)?;
        let raw = self.device.from_physical(&converter, 0.0);
        self.device
            .data_write(self.subdevice, channel, range, self.aref, raw)
    }
}

impl AnalogOutput for ComediOutput {
    fn write(&mut self, channel: usize, volts: f32) -> Result<(), CardError> {
        if channel != self.channel as usize {
            return Err(CardError::Channel {
                channel,
                count: self.channels,
            });
        }
        let raw = self.device.from_physical(&self.converter, f64::from(volts));
        self.device
            .data_write(self.subdevice, self.channel, self.range, self.aref, raw)?;
        Ok(())
    }

    fn channels(&self) -> usize {
        self.channels
    }
}

/// One subdevice as `hybrot devices` shows it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SubdeviceInventory {
    pub index: u32,
    pub kind: String,
    pub channels: u32,
    /// Of channel 0 (comedi lets it differ per channel; boards rarely do).
    pub maxdata: u32,
    /// Ranges of channel 0.
    pub ranges: Vec<RangeInfo>,
    /// Supports streaming commands (hardware timing).
    pub commands: bool,
    pub references: Vec<&'static str>,
    pub soft_calibrated: bool,
    /// 32-bit samples in the stream.
    pub long_samples: bool,
}

/// One device as `hybrot devices` shows it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DeviceInventory {
    pub device: String,
    pub driver: String,
    pub board: String,
    pub subdevices: Vec<SubdeviceInventory>,
}

/// Everything Hybrot needs to know of a device, to choose channels and ranges.
pub fn inventory(lib: &Arc<Library>, path: &Path) -> Result<DeviceInventory, ComediError> {
    let device = Device::open(lib, path)?;
    let mut subdevices = Vec::new();
    for index in 0..device.subdevice_count()? {
        let kind = device.subdevice_kind(index)?;
        let flags = device.subdevice_flags(index)?;
        let channels = device.channel_count(index).unwrap_or(0);
        let analog = matches!(
            kind,
            SubdeviceKind::AnalogInput | SubdeviceKind::AnalogOutput
        );
        let (maxdata, ranges) = if channels > 0 && kind != SubdeviceKind::Unused {
            (
                device.maxdata(index, 0).unwrap_or(0),
                if analog {
                    device.ranges(index, 0)?
                } else {
                    device.ranges(index, 0).unwrap_or_default()
                },
            )
        } else {
            (0, Vec::new())
        };
        let references = [
            (sys::SDF_GROUND, "ground"),
            (sys::SDF_COMMON, "common"),
            (sys::SDF_DIFF, "diff"),
        ]
        .into_iter()
        .filter(|(f, _)| flags & f != 0)
        .map(|(_, n)| n)
        .collect();
        subdevices.push(SubdeviceInventory {
            index,
            kind: kind.name(),
            channels,
            maxdata,
            ranges,
            commands: flags & (sys::SDF_CMD | sys::SDF_CMD_READ | sys::SDF_CMD_WRITE) != 0,
            references,
            soft_calibrated: flags & sys::SDF_SOFT_CALIBRATED != 0,
            long_samples: flags & sys::SDF_LSAMPL != 0,
        });
    }
    Ok(DeviceInventory {
        device: device.path().to_string(),
        driver: device.driver_name()?,
        board: device.board_name()?,
        subdevices,
    })
}

/// The Comedi device files present (`/dev/comedi0` …), in numeric order.
pub fn device_files(dev_dir: &Path) -> Vec<PathBuf> {
    let mut found: Vec<(u32, PathBuf)> = std::fs::read_dir(dev_dir)
        .map(|entries| {
            entries
                .flatten()
                .filter_map(|e| {
                    let name = e.file_name().to_string_lossy().into_owned();
                    let n: u32 = name.strip_prefix("comedi")?.parse().ok()?;
                    Some((n, e.path()))
                })
                .collect()
        })
        .unwrap_or_default();
    found.sort();
    found.into_iter().map(|(_, p)| p).collect()
}

#[cfg(test)]
#[allow(clippy::expect_used, clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_stream_command_asks_for_timed_scans_forever_with_a_wake_per_scan() {
        let mut list = vec![
            sys::cr_pack(0, 0, sys::AREF_GROUND),
            sys::cr_pack(1, 2, sys::AREF_DIFF),
        ];
        let cmd = stream_command(0, 100_000, &mut list);
        assert_eq!(cmd.flags & sys::CMDF_WAKE_EOS, sys::CMDF_WAKE_EOS);
        assert_eq!(
            (cmd.start_src, cmd.scan_begin_src),
            (sys::TRIG_NOW, sys::TRIG_TIMER)
        );
        assert_eq!(cmd.scan_begin_arg, 100_000);
        assert_eq!((cmd.scan_end_src, cmd.scan_end_arg), (sys::TRIG_COUNT, 2));
        assert_eq!(cmd.stop_src, sys::TRIG_NONE);
        assert_eq!(cmd.chanlist_len, 2);
    }

    #[test]
    fn device_files_are_found_in_numeric_order() {
        let dir = std::env::temp_dir().join(format!("hybrot-devfiles-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for name in [
            "comedi10",
            "comedi2",
            "comedi0",
            "comedi",
            "ttyS0",
            "comedi1_subd2",
        ] {
            std::fs::write(dir.join(name), b"").unwrap();
        }
        let names: Vec<String> = device_files(&dir)
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["comedi0", "comedi2", "comedi10"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_missing_library_names_the_package_to_install() {
        // Not through the environment variable (tests share the process).
        let lib = Library::load(Some(Path::new("/nonexistent/libcomedi.so.0")));
        if std::env::var_os(LIBRARY_ENV).is_some() {
            return; // the variable wins over the path; nothing to check here
        }
        let err = lib.expect_err("no such library").to_string();
        assert!(err.contains("/nonexistent/libcomedi.so.0"), "{err}");
        assert!(err.contains("apt install libcomedi0"), "{err}");
        assert!(err.contains(LIBRARY_ENV), "{err}");
    }
}
