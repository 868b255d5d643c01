//! Tests through the exported functions. Each test opens its devices with its own
//! state key via [`open_with`] (the environment is process-global) and removes its
//! state file at the end. Streams are waited on by condition, with generous timeouts.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::ffi::CStr;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use comedi_sys::*;

use crate::board::{from_phys, linear_to_phys, square_at, SQUARE_HIGH_V, SQUARE_LOW_V};
use crate::device::{open_with, Device};
use crate::errors::errno;
use crate::settings::{Faults, InputMode, Settings};
use crate::shm::SharedState;
use crate::time::monotonic_ns;
use crate::*;

const P_10K: u32 = 100_000;

/// A unique key; its state file is removed on drop.
struct Key(String);

impl Key {
    fn new(tag: &str) -> Key {
        static N: AtomicU32 = AtomicU32::new(0);
        Key(format!(
            "test_{}_{tag}_{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ))
    }
    fn settings(&self) -> Settings {
        Settings {
            key: self.0.clone(),
            ..Settings::default()
        }
    }
}

impl Drop for Key {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(SharedState::path_for(&self.0));
    }
}

fn open(s: Settings) -> *mut comedi_t {
    Box::into_raw(open_with(s, b"/dev/comedi0").expect("open")).cast()
}

fn device<'a>(it: *mut comedi_t) -> &'a Device {
    unsafe { &*it.cast::<Device>() }
}

fn close(it: *mut comedi_t) {
    assert_eq!(unsafe { comedi_close(it) }, 0);
}

fn cmd(chanlist: &mut [u32], period_ns: u32, stop: Option<u32>) -> comedi_cmd {
    comedi_cmd {
        subdev: 0,
        flags: 0,
        start_src: TRIG_NOW,
        start_arg: 0,
        scan_begin_src: TRIG_TIMER,
        scan_begin_arg: period_ns,
        convert_src: TRIG_TIMER,
        convert_arg: 1_000,
        scan_end_src: TRIG_COUNT,
        scan_end_arg: chanlist.len() as u32,
        stop_src: if stop.is_some() {
            TRIG_COUNT
        } else {
            TRIG_NONE
        },
        stop_arg: stop.unwrap_or(0),
        chanlist: chanlist.as_mut_ptr(),
        chanlist_len: chanlist.len() as u32,
        data: std::ptr::null_mut(),
        data_len: 0,
    }
}

fn two_channels() -> [u32; 2] {
    [cr_pack(0, 0, AREF_GROUND), cr_pack(1, 0, AREF_GROUND)]
}

/// Reads from `fd` until `done(bytes so far)`, EOF or `timeout`. Returns the bytes and
/// whether EOF was seen.
fn read_until(fd: i32, timeout: Duration, mut done: impl FnMut(&[u8]) -> bool) -> (Vec<u8>, bool) {
    let deadline = Instant::now() + timeout;
    let mut buf = Vec::new();
    let mut tmp = [0u8; 65536];
    loop {
        if done(&buf) {
            return (buf, false);
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return (buf, false);
        }
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let r = unsafe { libc::poll(&mut pfd, 1, left.as_millis().max(1) as i32) };
        if r <= 0 {
            continue;
        }
        let n = unsafe { libc::read(fd, tmp.as_mut_ptr().cast(), tmp.len()) };
        assert!(n >= 0, "read failed: {}", std::io::Error::last_os_error());
        if n == 0 {
            return (buf, true);
        }
        buf.extend_from_slice(&tmp[..n as usize]);
    }
}

fn scans(bytes: &[u8], nchan: usize) -> Vec<Vec<u16>> {
    bytes
        .chunks_exact(2 * nchan)
        .map(|s| {
            s.chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]))
                .collect()
        })
        .collect()
}

fn volts_pm10(raw: u16) -> f64 {
    linear_to_phys(u32::from(raw), -10.0, 10.0, 65_535)
}

fn raw_pm10(v: f32) -> u16 {
    from_phys(f64::from(v), -10.0, 10.0, 65_535) as u16
}

/// Run lengths of consecutive equal values.
fn runs(values: &[u16]) -> Vec<usize> {
    let mut out = Vec::new();
    let mut n = 0;
    for (i, v) in values.iter().enumerate() {
        if i > 0 && *v != values[i - 1] {
            out.push(n);
            n = 0;
        }
        n += 1;
    }
    out.push(n);
    out
}

#[test]
fn open_close_names_and_subdevices() {
    let key = Key::new("names");
    let it = open(key.settings());
    unsafe {
        let name = |p: *const i8| CStr::from_ptr(p).to_str().unwrap().to_owned();
        assert_eq!(name(comedi_get_driver_name(it)), "comedi_double");
        assert_eq!(name(comedi_get_board_name(it)), "hybrot-double");
        assert_eq!(comedi_get_version_code(it), 0x000700);
        assert_eq!(comedi_get_n_subdevices(it), 3);
        assert_eq!(comedi_get_subdevice_type(it, 0), COMEDI_SUBD_AI as i32);
        assert_eq!(comedi_get_subdevice_type(it, 1), COMEDI_SUBD_AO as i32);
        assert_eq!(comedi_get_subdevice_type(it, 2), COMEDI_SUBD_DIO as i32);
        assert_eq!(comedi_get_subdevice_type(it, 3), -1);
        assert_eq!(comedi_errno(), libc::EINVAL);
        assert_eq!(
            comedi_find_subdevice_by_type(it, COMEDI_SUBD_AO as i32, 0),
            1
        );
        assert_eq!(
            comedi_find_subdevice_by_type(it, COMEDI_SUBD_AI as i32, 1),
            -1
        );
        assert_eq!(
            comedi_find_subdevice_by_type(it, COMEDI_SUBD_DIO as i32, 0),
            2
        );
        let ai = comedi_get_subdevice_flags(it, 0) as u32;
        let want = SDF_READABLE | SDF_GROUND | SDF_COMMON | SDF_DIFF | SDF_CMD | SDF_CMD_READ;
        assert_eq!(ai, want);
        assert_eq!(ai & SDF_LSAMPL, 0);
        assert_eq!(
            comedi_get_subdevice_flags(it, 1) as u32,
            SDF_WRITABLE | SDF_GROUND
        );
        assert_eq!(comedi_get_n_channels(it, 0), 16);
        assert_eq!(comedi_get_n_channels(it, 1), 2);
        assert_eq!(comedi_get_n_channels(it, 2), 8);
        assert_eq!(comedi_get_maxdata(it, 0, 15), 65_535);
        assert_eq!(comedi_get_maxdata(it, 1, 1), 65_535);
        assert_eq!(comedi_get_maxdata(it, 2, 0), 1);
        assert_eq!(comedi_get_maxdata(it, 0, 16), 0);
        assert_eq!(comedi_get_n_ranges(it, 0, 0), 4);
        assert_eq!(comedi_get_n_ranges(it, 1, 0), 2);
        assert_eq!(comedi_get_n_ranges(it, 2, 0), 1);
        let expect = [
            (0, 0, -10.0, 10.0),
            (0, 3, -0.2, 0.2),
            (1, 1, -5.0, 5.0),
            (2, 0, 0.0, 5.0),
        ];
        for (subd, r, min, max) in expect {
            let rng = comedi_get_range(it, subd, 0, r).as_ref().unwrap();
            assert_eq!((rng.min, rng.max, rng.unit), (min, max, UNIT_volt));
        }
        assert!(comedi_get_range(it, 0, 0, 4).is_null());
        assert_eq!(comedi_errno(), libc::EINVAL);
        assert!(comedi_get_range(it, 1, 2, 0).is_null());
        assert!(comedi_get_range(it, 5, 0, 0).is_null());
        assert!(comedi_fileno(it) >= 0);
        assert_eq!(comedi_get_buffer_size(it, 0), 65_536);
        assert_eq!(comedi_get_buffer_contents(it, 0), 0);
        assert!(comedi_get_default_calibration_path(it).is_null());
        assert!(comedi_parse_calibration_file(c"/nope".as_ptr()).is_null());
        assert_eq!(comedi_errno(), libc::ENOENT);
        comedi_cleanup_calibration(std::ptr::null_mut());
    }
    close(it);
    assert_eq!(unsafe { comedi_close(std::ptr::null_mut()) }, -1);
}

#[test]
fn conversions_match_comedilib() {
    let mut rng = comedi_range {
        min: -10.0,
        max: 10.0,
        unit: UNIT_volt,
    };
    unsafe {
        for v in [-9.5, -1.0, 0.0, 0.25, 3.3, 9.99] {
            let raw = comedi_from_phys(v, &mut rng, 65_535);
            let back = comedi_to_phys(raw, &mut rng, 65_535);
            assert!(
                (back - v).abs() <= 20.0 / 65_535.0,
                "{v} -> {raw} -> {back}"
            );
        }
        assert_eq!(comedi_from_phys(0.0, &mut rng, 65_535), 32_768);
        assert_eq!(comedi_from_phys(20.0, &mut rng, 65_535), 65_535);
        assert_eq!(comedi_from_phys(-20.0, &mut rng, 65_535), 0);
        assert_eq!(comedi_from_phys(1.0, std::ptr::null_mut(), 65_535), 0);
        assert!(comedi_to_phys(5, std::ptr::null_mut(), 65_535).is_nan());
        assert!(comedi_to_phys(0, &mut rng, 65_535).is_nan());
        assert!(comedi_to_phys(65_535, &mut rng, 65_535).is_nan());
        let old = comedi_set_global_oor_behavior(COMEDI_OOR_NUMBER);
        assert_eq!(old, COMEDI_OOR_NAN);
        assert_eq!(comedi_to_phys(0, &mut rng, 65_535), -10.0);
        assert_eq!(comedi_to_phys(65_535, &mut rng, 65_535), 10.0);
        assert_eq!(comedi_set_global_oor_behavior(old), COMEDI_OOR_NUMBER);

        // Polynomials: 1 + 2 (x - 3) + 0.5 (x - 3)^2.
        let p = comedi_polynomial_t {
            coefficients: [1.0, 2.0, 0.5, 99.0],
            expansion_origin: 3.0,
            order: 2,
        };
        assert_eq!(comedi_to_physical(5, &p), 1.0 + 4.0 + 2.0);
        assert_eq!(comedi_from_physical(5.0, &p), 7);
        assert_eq!(comedi_from_physical(0.0, &p), 0); // 1 - 6 + 4.5 < 0
        assert!(comedi_to_physical(5, std::ptr::null()).is_nan());
        let bad = comedi_polynomial_t { order: 4, ..p };
        assert!(comedi_to_physical(5, &bad).is_nan());
        assert_eq!(
            comedi_get_softcal_converter(0, 0, 0, 0, std::ptr::null(), std::ptr::null_mut()),
            -1
        );
    }
}

#[test]
fn missing_device_and_bad_path_fail_with_enoent() {
    let key = Key::new("missing");
    let s = Settings {
        faults: Faults {
            missing_device: true,
            ..Faults::default()
        },
        ..key.settings()
    };
    assert_eq!(open_with(s, b"/dev/comedi0").err(), Some(libc::ENOENT));
    // Through the C entry point: a path that is not a comedi device.
    let it = unsafe { comedi_open(c"/tmp/not-a-comedi-device".as_ptr()) };
    assert!(it.is_null());
    assert_eq!(unsafe { comedi_errno() }, libc::ENOENT);
    let text = unsafe { CStr::from_ptr(comedi_strerror(libc::ENOENT)) };
    assert_eq!(text.to_str().unwrap(), "No such file or directory");
    let own = unsafe { CStr::from_ptr(comedi_strerror(crate::errors::EBAD_CT)) };
    assert_eq!(own.to_str().unwrap(), "Bad comedi_t structure");
    // The same pointer every time (cached, valid forever).
    assert_eq!(unsafe { comedi_strerror(libc::ENOENT) }, unsafe {
        comedi_strerror(libc::ENOENT)
    });
}

#[test]
fn bad_range_fault_fails_range_queries() {
    let key = Key::new("badrange");
    let s = Settings {
        faults: Faults {
            bad_range: true,
            ..Faults::default()
        },
        ..key.settings()
    };
    let it = open(s);
    unsafe {
        for subd in 0..3 {
            assert_eq!(comedi_get_n_ranges(it, subd, 0), -1);
            assert_eq!(errno(), libc::EINVAL);
            assert!(comedi_get_range(it, subd, 0, 0).is_null());
            assert_eq!(errno(), libc::EINVAL);
        }
    }
    close(it);
}

#[test]
fn settings_parse_env_values() {
    let vars = [
        ("HYBROT_IPC_PREFIX", "run/1 x"),
        ("HYBROT_COMEDI_DOUBLE_INPUTS", "pyloric"),
        ("HYBROT_COMEDI_DOUBLE_FAULT", "bad-range, overrun-after=7"),
        ("HYBROT_COMEDI_DOUBLE_SEED", "42"),
    ];
    let s = Settings::from_lookup(|n| {
        vars.iter()
            .find(|(k, _)| *k == n)
            .map(|(_, v)| v.to_string())
    })
    .unwrap();
    assert_eq!(s.key, "run_1_x");
    assert_eq!(s.inputs, InputMode::Pyloric);
    assert_eq!(s.seed, 42);
    assert_eq!(
        s.faults,
        Faults {
            missing_device: false,
            bad_range: true,
            overrun_after: Some(7)
        }
    );
    assert_eq!(
        Settings::from_lookup(|_| None).unwrap(),
        Settings::default()
    );
    assert!(
        Settings::from_lookup(|n| (n == "HYBROT_COMEDI_DOUBLE_FAULT").then(|| "nope".into()))
            .is_err()
    );
}

#[test]
fn ao_write_is_seen_on_ai1_of_another_handle() {
    let key = Key::new("loopback");
    let writer = open(key.settings());
    let reader = open(key.settings());
    unsafe {
        let mut ao = *comedi_get_range(writer, 1, 0, 0);
        let raw = comedi_from_phys(2.5, &mut ao, 65_535);
        assert_eq!(comedi_data_write(writer, 1, 0, 0, AREF_GROUND, raw), 1);
        let mut back = 0;
        assert_eq!(comedi_data_read(writer, 1, 0, 0, AREF_GROUND, &mut back), 1);
        assert_eq!(back, raw);
        let mut ai = 0;
        assert_eq!(comedi_data_read(reader, 0, 1, 0, AREF_GROUND, &mut ai), 1);
        let v = linear_to_phys(ai, -10.0, 10.0, 65_535);
        assert!((v - 2.5).abs() <= 20.0 / 65_535.0 + 1e-9, "AI1 = {v}");
        // The ±1 V range clips it.
        assert_eq!(comedi_data_read(reader, 0, 1, 2, AREF_GROUND, &mut ai), 1);
        assert_eq!(ai, 65_535);
        // Bad writes.
        assert_eq!(comedi_data_write(writer, 0, 0, 0, AREF_GROUND, 1), -1);
        assert_eq!(errno(), libc::EINVAL);
        assert_eq!(comedi_data_write(writer, 1, 2, 0, AREF_GROUND, 1), -1);
        assert_eq!(comedi_data_write(writer, 1, 0, 2, AREF_GROUND, 1), -1);
        assert_eq!(comedi_data_write(writer, 1, 0, 0, AREF_GROUND, 70_000), -1);
        // DIO bits.
        assert_eq!(comedi_data_write(writer, 2, 3, 0, AREF_GROUND, 1), 1);
        assert_eq!(comedi_data_read(writer, 2, 3, 0, AREF_GROUND, &mut back), 1);
        assert_eq!(back, 1);
        // AI0 single read is one of the square-wave levels.
        assert_eq!(comedi_data_read(reader, 0, 0, 0, AREF_GROUND, &mut ai), 1);
        assert!(
            ai == u32::from(raw_pm10(SQUARE_HIGH_V)) || ai == u32::from(raw_pm10(SQUARE_LOW_V))
        );
    }
    close(writer);
    close(reader);
}

#[test]
fn command_test_adjusts_and_validates() {
    let key = Key::new("cmdtest");
    let it = open(key.settings());
    let mut list = two_channels();
    unsafe {
        let mut c = cmd(&mut list, 100_003, None);
        assert_eq!(comedi_command_test(it, &mut c), 3);
        assert_eq!(c.scan_begin_arg, 100_000);
        assert_eq!(c.scan_begin_arg % 50, 0);
        assert_eq!(comedi_command_test(it, &mut c), 0);

        let mut c = cmd(&mut list, P_10K, None);
        assert_eq!(comedi_command_test(it, &mut c), 0);
        let mut now = cmd(&mut list, P_10K, None);
        now.convert_src = TRIG_NOW;
        now.convert_arg = 0;
        assert_eq!(comedi_command_test(it, &mut now), 0);

        let mut c = cmd(&mut list, P_10K, None);
        c.scan_end_arg = 3;
        assert_ne!(comedi_command_test(it, &mut c), 0);
        let mut c = cmd(&mut list, P_10K, None);
        c.scan_end_arg = 3;
        assert_eq!(comedi_command(it, &mut c), -1);
        assert_eq!(errno(), libc::EINVAL);

        let mut c = cmd(&mut list, 1_000, None);
        assert_eq!(comedi_command_test(it, &mut c), 3);
        assert_eq!(c.scan_begin_arg, 10_000);

        let mut c = cmd(&mut list, P_10K, None);
        c.start_src = TRIG_EXT;
        assert_eq!(comedi_command_test(it, &mut c), 1);
        let mut c = cmd(&mut list, P_10K, None);
        c.convert_src = TRIG_TIMER | TRIG_NOW;
        assert_eq!(comedi_command_test(it, &mut c), 2);

        let mut bad = [cr_pack(16, 0, AREF_GROUND)];
        let mut c = cmd(&mut bad, P_10K, None);
        assert_eq!(comedi_command_test(it, &mut c), 4);
        let mut bad = [cr_pack(0, 4, AREF_GROUND)];
        let mut c = cmd(&mut bad, P_10K, None);
        assert_eq!(comedi_command_test(it, &mut c), 4);

        let mut c = cmd(&mut list, P_10K, None);
        c.subdev = 1;
        assert_eq!(comedi_command_test(it, &mut c), -1);
        assert_eq!(errno(), libc::EINVAL);
    }
    close(it);
}

/// Starts a 10 kHz stream of AI0/AI1 on `it`; returns (start_ns, period_ns, fd).
fn start_stream(it: *mut comedi_t, list: &mut [u32], stop: Option<u32>) -> (u64, u64, i32) {
    let mut c = cmd(list, P_10K, stop);
    assert_eq!(
        unsafe { comedi_command(it, &mut c) },
        0,
        "errno {}",
        errno()
    );
    let (start, period) = device(it).stream_timing().unwrap();
    (start, period, unsafe { comedi_fileno(it) })
}

#[test]
fn stream_follows_the_square_wave() {
    let key = Key::new("square");
    let it = open(key.settings());
    let mut list = two_channels();
    let fd_before = unsafe { comedi_fileno(it) };
    let (start, period, fd) = start_stream(it, &mut list, None);
    assert_eq!(fd, fd_before);
    let flags = unsafe { comedi_get_subdevice_flags(it, 0) } as u32;
    assert_ne!(flags & SDF_RUNNING, 0);
    assert_ne!(flags & SDF_BUSY, 0);
    let want = 3_000;
    let (bytes, eof) = read_until(fd, Duration::from_secs(3), |b| b.len() >= 4 * want);
    assert!(!eof);
    let s = scans(&bytes, 2);
    assert!(s.len() >= want, "only {} scans", s.len());
    let epoch = device(it).shm.epoch_ns();
    for (k, scan) in s.iter().enumerate() {
        let t = start + k as u64 * period;
        assert_eq!(
            scan[0],
            raw_pm10(square_at(t, epoch, 10_000_000)),
            "scan {k}"
        );
        assert_eq!(scan[1], raw_pm10(0.0), "AI1 scan {k}");
    }
    let ai0: Vec<u16> = s.iter().map(|x| x[0]).collect();
    let r = runs(&ai0);
    assert!(r.len() >= 50);
    assert!(r[1..r.len() - 1].iter().all(|&n| n == 50), "runs {r:?}");
    unsafe {
        assert_eq!(comedi_cancel(it, 0), 0);
        assert_eq!(
            comedi_get_subdevice_flags(it, 0) as u32 & (SDF_RUNNING | SDF_BUSY),
            0
        );
        assert_eq!(comedi_fileno(it), fd);
    }
    // After a cancel the fd reads EOF (no stream).
    let (_, eof) = read_until(fd, Duration::from_secs(2), |_| false);
    assert!(eof);
    close(it);
}

#[test]
fn reader_stall_loses_no_scans() {
    let key = Key::new("stall");
    let it = open(key.settings());
    let mut list = two_channels();
    let (start, period, fd) = start_stream(it, &mut list, None);
    std::thread::sleep(Duration::from_millis(200));
    let (bytes, eof) = read_until(fd, Duration::from_secs(2), |b| {
        let elapsed = monotonic_ns() - start;
        (b.len() / 4) as f64 >= 0.95 * elapsed as f64 / period as f64
    });
    assert!(!eof);
    let s = scans(&bytes, 2);
    let elapsed = monotonic_ns() - start;
    assert!(
        s.len() as f64 >= 0.95 * elapsed as f64 / period as f64 && s.len() >= 1_900,
        "{} scans after {elapsed} ns",
        s.len()
    );
    let epoch = device(it).shm.epoch_ns();
    for (k, scan) in s.iter().enumerate() {
        let t = start + k as u64 * period;
        assert_eq!(
            scan[0],
            raw_pm10(square_at(t, epoch, 10_000_000)),
            "scan {k}"
        );
    }
    close(it);
}

#[test]
fn overrun_after_fault_ends_the_stream_after_n_scans() {
    let key = Key::new("overrun");
    let s = Settings {
        faults: Faults {
            overrun_after: Some(100),
            ..Faults::default()
        },
        ..key.settings()
    };
    let it = open(s);
    let mut list = two_channels();
    let (_, _, fd) = start_stream(it, &mut list, None);
    let (bytes, eof) = read_until(fd, Duration::from_secs(3), |_| false);
    assert!(eof, "no EOF");
    assert_eq!(bytes.len(), 100 * 4);
    let flags = unsafe { comedi_get_subdevice_flags(it, 0) } as u32;
    assert_eq!(flags & SDF_RUNNING, 0);
    assert_ne!(flags & SDF_BUSY, 0);
    assert!(device(it).overrun());
    // A new command after the end works without an explicit cancel.
    let (_, _, fd2) = start_stream(it, &mut list, None);
    assert_eq!(fd2, fd);
    let (bytes, eof) = read_until(fd, Duration::from_secs(3), |_| false);
    assert!(eof);
    assert_eq!(bytes.len(), 400);
    close(it);
}

#[test]
fn full_buffer_overruns_and_reader_sees_eof() {
    let key = Key::new("fullbuf");
    let s = Settings {
        buffer_bytes: 4096,
        ..key.settings()
    };
    let it = open(s);
    let mut list = two_channels();
    let (_, _, fd) = start_stream(it, &mut list, None);
    let size = unsafe { comedi_get_buffer_size(it, 0) };
    assert!(size >= 4096);
    // Don't read: the buffer fills in ~0.1 s.
    let deadline = Instant::now() + Duration::from_secs(3);
    while unsafe { comedi_get_subdevice_flags(it, 0) } as u32 & SDF_RUNNING != 0 {
        assert!(Instant::now() < deadline, "no overrun");
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(device(it).overrun());
    let queued = unsafe { comedi_get_buffer_contents(it, 0) };
    assert!(queued > 0 && queued <= size, "{queued}");
    let (bytes, eof) = read_until(fd, Duration::from_secs(3), |_| false);
    assert!(eof);
    assert_eq!(bytes.len(), queued as usize);
    assert_eq!(bytes.len() % 4, 0);
    close(it);
}

#[test]
fn stop_count_ends_with_eof_and_busy_stream_refuses_a_command() {
    let key = Key::new("stopcount");
    let it = open(key.settings());
    let mut list = two_channels();
    let (_, _, fd) = start_stream(it, &mut list, Some(250));
    let (bytes, eof) = read_until(fd, Duration::from_secs(3), |_| false);
    assert!(eof);
    assert_eq!(bytes.len(), 250 * 4);
    assert!(!device(it).overrun());
    // Busy while running.
    start_stream(it, &mut list, None);
    let mut c = cmd(&mut list, P_10K, None);
    assert_eq!(unsafe { comedi_command(it, &mut c) }, -1);
    assert_eq!(errno(), libc::EBUSY);
    close(it);
}

#[test]
fn ao_history_is_sampled_as_of_each_scan() {
    let key = Key::new("history");
    let it = open(key.settings());
    let ao = open(key.settings());
    unsafe {
        assert_eq!(comedi_data_write(ao, 1, 0, 0, AREF_GROUND, 32_768), 1);
    }
    let mut list = two_channels();
    let (start, period, fd) = start_stream(it, &mut list, None);
    let (mut bytes, _) = read_until(fd, Duration::from_secs(2), |b| b.len() >= 4 * 50);
    let t_before = monotonic_ns();
    let one_volt = from_phys(1.0, -10.0, 10.0, 65_535);
    unsafe {
        assert_eq!(comedi_data_write(ao, 1, 0, 0, AREF_GROUND, one_volt), 1);
    }
    let t_after = monotonic_ns();
    let need = ((t_after + 10_000_000 - start) / period) as usize + 1;
    let (more, _) = read_until(fd, Duration::from_secs(3), |b| {
        bytes.len() + b.len() >= 4 * need
    });
    bytes.extend(more);
    let s = scans(&bytes, 2);
    assert!(s.len() >= need, "{} < {need}", s.len());
    let (mut before, mut after) = (0, 0);
    for (k, scan) in s.iter().enumerate() {
        let t = start + k as u64 * period;
        let v = volts_pm10(scan[1]);
        if t < t_before {
            assert!(v.abs() < 0.01, "scan {k} before the write: {v}");
            before += 1;
        } else if t > t_after {
            assert!((v - 1.0).abs() < 0.01, "scan {k} after the write: {v}");
            after += 1;
        }
    }
    assert!(before >= 50 && after >= 90, "{before} / {after}");
    close(it);
    close(ao);
}

#[test]
fn pyloric_stream_and_single_reads() {
    let key = Key::new("pyloric");
    let s = Settings {
        inputs: InputMode::Pyloric,
        ..key.settings()
    };
    let it = open(s);
    unsafe {
        let mut raw = 0;
        assert_eq!(comedi_data_read(it, 0, 1, 0, AREF_GROUND, &mut raw), 1);
        let v = linear_to_phys(raw, -10.0, 10.0, 65_535);
        assert!((v + 0.6).abs() < 0.2, "intracellular at rest {v}");
        assert_eq!(comedi_data_read(it, 0, 5, 0, AREF_GROUND, &mut raw), 1);
        assert_eq!(raw, 32_768);
        // Too slow a scan for the generator is adjusted.
        let mut list = two_channels();
        let mut c = cmd(&mut list, 2_000_000, None);
        assert_eq!(comedi_command_test(it, &mut c), 3);
        assert_eq!(c.scan_begin_arg, 1_000_000);
    }
    let mut list = two_channels();
    let (_, _, fd) = start_stream(it, &mut list, None);
    let want = 2_500; // 0.25 s: the first LP burst starts at 0.05 s
    let (bytes, _) = read_until(fd, Duration::from_secs(3), |b| b.len() >= 4 * want);
    let s = scans(&bytes, 2);
    assert!(s.len() >= want);
    let ext: Vec<f64> = s.iter().map(|x| volts_pm10(x[0])).collect();
    let intra: Vec<f64> = s.iter().map(|x| volts_pm10(x[1])).collect();
    let max_ext = ext.iter().cloned().fold(f64::MIN, f64::max);
    assert!(max_ext > 0.5, "no LP spike: max {max_ext}");
    let mean_intra = intra.iter().sum::<f64>() / intra.len() as f64;
    assert!(
        (mean_intra + 0.6).abs() < 0.1,
        "intracellular mean {mean_intra}"
    );
    close(it);
}

#[test]
fn read_fd_keeps_its_file_description_across_commands() {
    let key = Key::new("epoll");
    let it = open(key.settings());
    let fd = unsafe { comedi_fileno(it) };
    unsafe {
        let fl = libc::fcntl(fd, libc::F_GETFL);
        assert_eq!(libc::fcntl(fd, libc::F_SETFL, fl | libc::O_NONBLOCK), 0);
    }
    let ep = unsafe { libc::epoll_create1(libc::EPOLL_CLOEXEC) };
    assert!(ep >= 0);
    let mut ev = libc::epoll_event {
        events: libc::EPOLLIN as u32,
        u64: 7,
    };
    assert_eq!(
        unsafe { libc::epoll_ctl(ep, libc::EPOLL_CTL_ADD, fd, &mut ev) },
        0
    );
    let mut list = two_channels();
    for round in 0..2 {
        start_stream(it, &mut list, Some(10));
        let mut out = [libc::epoll_event { events: 0, u64: 0 }];
        let n = unsafe { libc::epoll_wait(ep, out.as_mut_ptr(), 1, 2_000) };
        assert_eq!(n, 1, "round {round}: epoll saw nothing");
        let (bytes, eof) = read_until(fd, Duration::from_secs(3), |_| false);
        assert!(eof);
        assert_eq!(bytes.len(), 40, "round {round}");
        assert_eq!(unsafe { comedi_fileno(it) }, fd);
        assert_ne!(
            unsafe { libc::fcntl(fd, libc::F_GETFL) } & libc::O_NONBLOCK,
            0
        );
    }
    unsafe { libc::close(ep) };
    close(it);
}

/// Not a check: prints how late scans arrive (read time − t_k of the newest scan in
/// each read). `cargo test --release -p comedi-double -- --ignored --nocapture`.
#[test]
#[ignore = "a report, not a check: prints how late scans arrive (with --nocapture)"]
fn delivery_latency_report() {
    let key = Key::new("latency");
    let it = open(key.settings());
    let mut list = two_channels();
    let (start, period, fd) = start_stream(it, &mut list, Some(20_000));
    let mut lat = Vec::new();
    let mut got = 0u64;
    let mut buf = [0u8; 65536];
    loop {
        let n = unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) };
        let now = monotonic_ns();
        if n <= 0 {
            break;
        }
        got += n as u64 / 4;
        lat.push(now.saturating_sub(start + (got - 1) * period));
    }
    lat.sort_unstable();
    let q = |p: f64| lat[((lat.len() - 1) as f64 * p) as usize] / 1000;
    println!(
        "{got} scans in {} reads; latency µs p50 {} p99 {} max {}",
        lat.len(),
        q(0.5),
        q(0.99),
        q(1.0)
    );
    close(it);
}
