//! `comedi-double`: a simulated Comedi DAQ board behind comedilib's C ABI.
//!
//! Built as a `cdylib`, `target/release/libcomedi_double.so` exports every function of
//! `comedi_sys::Comedilib` with exactly comedilib's C signature, so Hybrot's comedi
//! backend loads it in place of `libcomedi.so.0` (config `library = ...` or
//! `HYBROT_COMEDI_LIBRARY`) and runs its real code path without hardware.
//!
//! # The board
//! Driver `comedi_double`, board `hybrot-double`, version code 0.7.0, any device path
//! starting with `/dev/comedi`:
//! - subdevice 0, AI: 16 channels, 16 bit (`sampl_t` in the stream), ranges ±10 V,
//!   ±5 V, ±1 V, ±0.2 V, ground/common/diff references, streaming commands;
//! - subdevice 1, AO: 2 channels, 16 bit, ±10 V and ±5 V;
//! - subdevice 2, DIO: 8 channels (bits kept per handle), one range 0..5 V.
//!
//! Input signals (values are clamped to the requested range and quantised):
//! - `square` (default): AI0 a 0 V / 1 V square wave, 50 % duty, high first, in phase
//!   with the board epoch; AI1 = the AO0 voltage in effect at the sample's time
//!   (loopback). Other channels 0 V.
//! - `pyloric`: AI0 / AI1 = extracellular / PD intracellular trace of
//!   [`hybrot_preparation::PyloricGenerator`] (parameters as `config/sim.toml`), sampled at the
//!   stream's scan rate (single reads: `HYBROT_COMEDI_DOUBLE_RATE_HZ`, one generator per
//!   handle stepped to the current time); the current injected into PD is AO0's
//!   voltage at each sample's time × `HYBROT_COMEDI_DOUBLE_NA_PER_VOLT`.
//!
//! AO writes go to a shared-memory file, `/dev/shm/hybrot_comedi_double_<key>` (see
//! [`shm`]), so the process that writes AO and the process that streams AI (each
//! opened the device separately) see one board. It holds the board epoch (board time
//! 0, set by the first opener) and the last 1024 writes per AO channel with their
//! times, so AI1 of every scan is "AO0 as of that scan", even for scans written late.
//!
//! # Streams
//! `comedi_command` on AI accepts `start_src` TRIG_NOW, `scan_begin_src` TRIG_TIMER
//! (multiples of 50 ns, >= 10 µs), `convert_src` TRIG_TIMER or TRIG_NOW, `scan_end_src`
//! TRIG_COUNT (= channel list length), `stop_src` TRIG_NONE or TRIG_COUNT. The device's
//! fd (`comedi_fileno`, the read end of a pipe whose number never changes) delivers
//! interleaved little-endian `sampl_t` scans in channel-list order. Scan `k` has sample
//! time `t_k = stream_start + k·P`, `stream_start` being CLOCK_MONOTONIC at
//! `comedi_command`, and is written at `t_k` (a stalled writer catches up with every
//! missed scan, each with its own value). The end of a stream — stop count reached,
//! buffer (pipe) overrun, the `overrun-after` fault — closes the write end: the reader
//! drains what is left and then reads EOF; `comedi_get_subdevice_flags` then lacks
//! SDF_RUNNING (SDF_BUSY stays until `comedi_cancel` or the next command).
//! `comedi_cancel` stops the stream and discards unread data; before the first command
//! and after a cancel the fd reads EOF. The fd is one pipe for the device's lifetime:
//! each stream writes through a new write end opened via `/proc/self/fd`, so an epoll
//! registration or O_NONBLOCK set on it survives commands. A new command discards data
//! left from the last stream; while a stream runs it fails with EBUSY. Note: `comedi_command_test` returns 3 for any adjusted argument
//! (including timer rounding, which the kernel reports as 4) and 4 for a bad channel
//! list (kernel: 5).
//!
//! # Environment (read at each `comedi_open`)
//! | variable | default | meaning |
//! |---|---|---|
//! | `HYBROT_IPC_PREFIX` | `default` | key of the shared state file (sanitised to `[A-Za-z0-9_.-]`) |
//! | `HYBROT_COMEDI_DOUBLE_INPUTS` | `square` | `square` or `pyloric` |
//! | `HYBROT_COMEDI_DOUBLE_SQUARE_HZ` | `100` | square-wave frequency |
//! | `HYBROT_COMEDI_DOUBLE_RATE_HZ` | `10000` | pyloric rate for single reads |
//! | `HYBROT_COMEDI_DOUBLE_SEED` | `1` | pyloric generator seed |
//! | `HYBROT_COMEDI_DOUBLE_NA_PER_VOLT` | `10` | nA injected per AO0 volt (pyloric) |
//! | `HYBROT_COMEDI_DOUBLE_BUFFER_BYTES` | `65536` | stream buffer (pipe) size |
//! | `HYBROT_COMEDI_DOUBLE_FAULT` | none | comma list: `missing-device`, `bad-range`, `overrun-after=N` |
//!
//! A malformed value makes `comedi_open` fail with EINVAL (and a line on stderr).
//! Errors are reported like comedilib: a failing call returns -1 / NULL and sets a
//! per-thread error read by `comedi_errno`; `comedi_strerror` gives its text.

pub mod board;
pub mod device;
pub mod errors;
pub mod settings;
pub mod shm;
pub mod stream;
pub mod time;

mod ffi;
pub use ffi::*;

pub use device::{open_with, Device};
pub use settings::{Faults, InputMode, Settings};

#[cfg(test)]
mod tests;
