//! `hybrot devices`: the Comedi boards this machine has, so a lab can choose
//! channels and ranges for `[acquire.card]`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use hybrot_cards::comedi::{device_files, inventory, DeviceInventory, Library};

#[derive(Debug, clap::Args)]
pub struct DevicesArgs {
    /// Device file to query (repeatable) [default: every /dev/comedi*].
    #[arg(long)]
    pub device: Vec<PathBuf>,
    /// comedilib to load [default: $HYBROT_COMEDI_LIBRARY, else libcomedi.so.0].
    #[arg(long)]
    pub library: Option<PathBuf>,
    /// Print the inventory as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn devices(args: &DevicesArgs) -> anyhow::Result<ExitCode> {
    // The flag is the most explicit choice: it wins over the environment.
    let loaded = match &args.library {
        Some(path) => Library::load_from(path),
        None => Library::load(None),
    };
    let lib = match loaded {
        Ok(lib) => lib,
        Err(e) => {
            eprintln!("hybrot devices: {e}");
            return Ok(ExitCode::FAILURE);
        }
    };
    let paths = if args.device.is_empty() {
        device_files(Path::new("/dev"))
    } else {
        args.device.clone()
    };
    if paths.is_empty() {
        eprintln!(
            "hybrot devices: no Comedi device files (/dev/comedi*): load the board's kernel \
             module (e.g. `modprobe ni_pcimio`; docs/hardware.md), or name one with --device"
        );
        return Ok(ExitCode::FAILURE);
    }
    let mut found = Vec::new();
    let mut failed = false;
    for path in &paths {
        match inventory(&lib, path) {
            Ok(inv) => found.push(inv),
            Err(e) => {
                eprintln!("hybrot devices: {e}");
                failed = true;
            }
        }
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&found)?);
    } else {
        for inv in &found {
            print!("{}", render(inv, lib.path()));
        }
    }
    Ok(if failed || found.is_empty() {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

fn render(inv: &DeviceInventory, library: &str) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{}: driver {}, board {} (through {library})",
        inv.device, inv.driver, inv.board
    );
    for s in &inv.subdevices {
        let _ = write!(
            out,
            "  subdevice {}: {}, {} channels",
            s.index, s.kind, s.channels
        );
        if s.maxdata > 0 {
            let bits = 32 - s.maxdata.leading_zeros();
            let _ = write!(out, ", maxdata {} ({bits} bit)", s.maxdata);
        }
        if s.commands {
            out.push_str(", streaming commands");
        }
        if !s.references.is_empty() {
            let _ = write!(out, ", aref {}", s.references.join("/"));
        }
        if s.soft_calibrated {
            out.push_str(", soft-calibrated");
        }
        out.push('\n');
        for (i, r) in s.ranges.iter().enumerate() {
            let _ = writeln!(out, "    range {i}: [{}, {}] {}", r.min, r.max, r.unit);
        }
    }
    out
}
