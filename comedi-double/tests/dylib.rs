//! Loads the built `libcomedi_double.so` the way Hybrot does (`comedi_sys::Comedilib`,
//! which resolves every function at once) and drives it through the function
//! pointers, configured by environment variables. One test only: it sets the
//! process environment.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::ffi::CStr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use comedi_sys::*;

fn library_path() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let deps = exe.parent().unwrap();
    [
        deps.join("libcomedi_double.so"),
        deps.join("../libcomedi_double.so"),
    ]
    .into_iter()
    .find(|p| p.exists())
    .expect("libcomedi_double.so next to the test binary")
}

#[test]
fn the_shared_library_exports_the_whole_comedilib_subset() {
    let key = format!("dylib_test_{}", std::process::id());
    std::env::set_var("HYBROT_IPC_PREFIX", &key);
    std::env::remove_var("HYBROT_COMEDI_DOUBLE_INPUTS");
    std::env::set_var("HYBROT_COMEDI_DOUBLE_FAULT", "missing-device");
    let lib = unsafe { Comedilib::new(library_path()) }.expect("every symbol resolves");
    unsafe {
        let it = (lib.comedi_open)(c"/dev/comedi0".as_ptr());
        assert!(it.is_null());
        assert_eq!((lib.comedi_errno)(), libc::ENOENT);
        let text = CStr::from_ptr((lib.comedi_strerror)(libc::ENOENT));
        assert_eq!(text.to_str().unwrap(), "No such file or directory");

        std::env::set_var("HYBROT_COMEDI_DOUBLE_FAULT", "overrun-after=20");
        let it = (lib.comedi_open)(c"/dev/comedi0".as_ptr());
        assert!(!it.is_null());
        let name = CStr::from_ptr((lib.comedi_get_board_name)(it));
        assert_eq!(name.to_str().unwrap(), "hybrot-double");
        let rng = (lib.comedi_get_range)(it, 1, 0, 0);
        let raw = (lib.comedi_from_phys)(-3.0, rng, 65_535);
        assert_eq!((lib.comedi_data_write)(it, 1, 0, 0, AREF_GROUND, raw), 1);
        let mut ai = 0;
        assert_eq!((lib.comedi_data_read)(it, 0, 1, 0, AREF_GROUND, &mut ai), 1);
        let v = (lib.comedi_to_phys)(ai, (lib.comedi_get_range)(it, 0, 1, 0), 65_535);
        assert!((v + 3.0).abs() < 0.001, "{v}");

        let mut list = [cr_pack(0, 0, AREF_GROUND), cr_pack(1, 0, AREF_GROUND)];
        let mut cmd = comedi_cmd {
            subdev: 0,
            flags: 0,
            start_src: TRIG_NOW,
            start_arg: 0,
            scan_begin_src: TRIG_TIMER,
            scan_begin_arg: 100_000,
            convert_src: TRIG_NOW,
            convert_arg: 0,
            scan_end_src: TRIG_COUNT,
            scan_end_arg: 2,
            stop_src: TRIG_NONE,
            stop_arg: 0,
            chanlist: list.as_mut_ptr(),
            chanlist_len: 2,
            data: std::ptr::null_mut(),
            data_len: 0,
        };
        assert_eq!((lib.comedi_command_test)(it, &mut cmd), 0);
        assert_eq!((lib.comedi_command)(it, &mut cmd), 0);
        let fd = (lib.comedi_fileno)(it);
        let mut total = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(3);
        let mut buf = [0u8; 4096];
        loop {
            assert!(Instant::now() < deadline, "no EOF");
            let n = libc::read(fd, buf.as_mut_ptr().cast(), buf.len());
            assert!(n >= 0);
            if n == 0 {
                break;
            }
            total.extend_from_slice(&buf[..n as usize]);
        }
        assert_eq!(total.len(), 20 * 4);
        // AI1 = AO0 = -3 V on every scan.
        for scan in total.chunks_exact(4) {
            let ai1 = u16::from_le_bytes([scan[2], scan[3]]);
            let v =
                (lib.comedi_to_phys)(u32::from(ai1), (lib.comedi_get_range)(it, 0, 1, 0), 65_535);
            assert!((v + 3.0).abs() < 0.001, "{v}");
        }
        let flags = (lib.comedi_get_subdevice_flags)(it, 0) as u32;
        assert_eq!(flags & SDF_RUNNING, 0);
        assert_eq!((lib.comedi_cancel)(it, 0), 0);
        assert_eq!((lib.comedi_close)(it), 0);
    }
    let _ = std::fs::remove_file(format!("/dev/shm/hybrot_comedi_double_{key}"));
}
