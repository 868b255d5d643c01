//! `hybrot import` and the importers (`hybrot_recording::import`): pyABF agreement on
//! the shared ABF files, byte mutations of every importer (never a panic), and the real
//! `hybrot` binary end to end (the MCAP read back, exit codes).
//!
//! The reference files are in `../shared/data` beside the checkout (see its README):
//! a test that needs one (or python3 with pyabf) is `#[ignore = "needs ..."]`, so a
//! plain `cargo test` counts it as ignored; `--include-ignored` (CI, the README's
//! test command) runs it, and a missing prerequisite fails it. The CLI tests need a
//! built `hybrot` (`cargo build --release -p hybrot` first).

#![allow(clippy::expect_used, clippy::unwrap_used)] // tests fail loudly by design

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use hybrot_recording::import::{
    abf::{data_section_start, parse_abf},
    import, import_abf_header, import_text_header, ImportError, ImportOptions, SourceFormat,
    DEFAULT_BLOCK,
};
use hybrot_recording::read_recording_strict;

const ABF_FILES: [&str; 3] = [
    "16d22006_kim_gapfree.abf",
    "18425108_abf1.abf",
    "05210017_vc_abf1.abf",
];
const GNB_CSV: &str = "gnb-interplay/example_var_exp1.csv";

/// Fails the test: a prerequisite it is `#[ignore]`d for is missing.
fn needs(what: &str) -> ! {
    panic!("needs {what}")
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn shared(rel: &str) -> PathBuf {
    let p = repo().join("../shared/data").join(rel);
    if !p.exists() {
        needs(&format!(
            "{} (../shared/data beside the checkout)",
            p.display()
        ));
    }
    p
}

fn hybrot_bin() -> PathBuf {
    // target/<profile>/deps/<this test> → target/<profile>/hybrot
    let exe = std::env::current_exe().unwrap_or_default();
    let bin = exe
        .parent()
        .and_then(Path::parent)
        .map(|d| d.join("hybrot"))
        .unwrap_or_default();
    if !bin.exists() {
        needs(&format!(
            "{} built (cargo build --release -p hybrot)",
            bin.display()
        ));
    }
    bin
}

fn close(a: f32, b: f64, scale: f64) -> bool {
    (f64::from(a) - b).abs() <= 2e-6 * b.abs() + 1e-6 * scale
}

#[test]
#[ignore = "needs ../shared/data and python3 with pyabf: cargo test -- --include-ignored"]
fn pyabf_agrees_on_the_shared_abf_files() {
    let has_pyabf = Command::new("python3")
        .args(["-c", "import pyabf"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !has_pyabf {
        needs("python3 with pyabf (pip install pyabf)");
    }
    for name in ABF_FILES {
        let path = shared(&format!("abf/{name}"));
        let out = Command::new("python3")
            .arg(repo().join("scripts/check_abf.py"))
            .arg(&path)
            .output()
            .expect("python3");
        assert!(
            out.status.success(),
            "check_abf.py {name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let py: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
        let ours = parse_abf(&std::fs::read(&path).unwrap(), name).expect(name);
        let names: Vec<String> = ours.channels.iter().map(|c| c.name.clone()).collect();
        let units: Vec<String> = ours.channels.iter().map(|c| c.unit.clone()).collect();
        assert_eq!(py["channel_count"], ours.channels.len(), "{name}");
        assert_eq!(py["names"], serde_json::json!(names), "{name}");
        assert_eq!(py["units"], serde_json::json!(units), "{name}");
        assert_eq!(
            py["abf_version"],
            ours.metadata["abf_version"].as_str(),
            "{name}"
        );
        assert_eq!(
            py["protocol"],
            ours.metadata["abf_protocol"].as_str(),
            "{name}"
        );
        assert_eq!(
            py["creation_date"],
            ours.metadata["abf_creation_date"].as_str(),
            "{name}"
        );
        // pyABF truncates the rate to an integer.
        let rate = py["sample_rate_hz"].as_f64().unwrap();
        assert!(
            (ours.sample_rate_hz - rate).abs() < 1.0,
            "{name}: {} vs {rate}",
            ours.sample_rate_hz
        );
        assert_eq!(py["sweep_count"], ours.sweeps.len(), "{name}");
        let sweep_len = py["sweep_length"].as_u64().unwrap() as usize;
        let sweeps = py["sweeps"].as_array().unwrap();
        let mut compared = 0usize;
        for (k, sweep) in sweeps.iter().enumerate() {
            assert_eq!(ours.sweeps[k].len, sweep_len, "{name} sweep {k}");
            for (c, values) in sweep.as_array().unwrap().iter().enumerate() {
                let values: Vec<f64> = values
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect();
                assert_eq!(values.len(), sweep_len, "{name} sweep {k} channel {c}");
                let scale = values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let ours_sweep = &ours.data[c][k * sweep_len..(k + 1) * sweep_len];
                for (i, (&a, &b)) in ours_sweep.iter().zip(&values).enumerate() {
                    assert!(
                        close(a, b, scale),
                        "{name} sweep {k} channel {c} sample {i}: ours {a}, pyABF {b}"
                    );
                }
                compared += values.len();
            }
        }
        println!(
            "{name}: ABF {}, {} channels {names:?} {units:?}, {} Hz, {} sweeps of {sweep_len}: \
             {compared} values agree with pyABF {}",
            ours.metadata["abf_version"],
            ours.channels.len(),
            ours.sample_rate_hz,
            ours.sweeps.len(),
            py["pyabf_version"]
        );
    }
}

/// An ABF file imported from its header alone, its blocks read from `bytes`
/// as `hybrot import` streams them from the file.
fn streamed_abf(
    bytes: &[u8],
    options: &ImportOptions,
) -> Result<
    (
        hybrot_recording::import::Imported,
        Vec<hybrot_recording::SamplesRecord>,
    ),
    ImportError,
> {
    let start = data_section_start(&bytes[..bytes.len().min(512)]).unwrap_or(0);
    let head = &bytes[..(start as usize).min(bytes.len())];
    let (imported, layout) = import_abf_header(head, bytes.len() as u64, "s.abf", options)?;
    let blocks = imported
        .abf_blocks(
            std::io::Cursor::new(bytes.to_vec()),
            layout,
            DEFAULT_BLOCK,
            "s.abf",
        )
        .collect::<Result<Vec<_>, _>>()?;
    Ok((imported, blocks))
}

#[test]
#[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
fn streamed_abf_blocks_are_the_whole_files_blocks() {
    for name in ABF_FILES {
        let path = shared(&format!("abf/{name}"));
        let bytes = std::fs::read(&path).unwrap();
        let two = parse_abf(&bytes, name).unwrap().channels.len() > 1;
        let options = [
            ImportOptions::default(),
            ImportOptions {
                // Reordered and renamed channels, and a rate over the header's.
                channels: Some(if two {
                    vec![("b".into(), 1), ("a".into(), 0)]
                } else {
                    vec![("a".into(), 0)]
                }),
                rate_hz: Some(5000.0),
                ..ImportOptions::default()
            },
        ];
        for options in &options {
            let whole = import(&bytes, "s.abf", options).unwrap();
            let expected: Vec<_> = whole.sample_blocks(DEFAULT_BLOCK).collect();
            let (header, blocks) = streamed_abf(&bytes, options).unwrap();
            assert!(
                header.data.is_empty(),
                "{name}: no samples decoded up front"
            );
            assert_eq!(blocks.len(), expected.len(), "{name}");
            assert!(blocks == expected, "{name}: {options:?}");
            assert_eq!(header.sweeps, whole.sweeps, "{name}");
            assert_eq!(header.metadata, whole.metadata, "{name}");
            assert_eq!(header.run_info(name), whole.run_info(name), "{name}");
            assert_eq!(
                header.import_metadata(name),
                whole.import_metadata(name),
                "{name}"
            );
        }
        // A file cut inside its data section is refused from its header.
        let start = data_section_start(&bytes).unwrap() as usize;
        let cut = &bytes[..start + 10];
        assert!(matches!(
            streamed_abf(cut, &ImportOptions::default()),
            Err(ImportError::Abf { .. })
        ));
    }
}

/// A text import read the streamed way: a first pass (two when column 0 may
/// be time) for the header and row count, then the blocks, from `bytes`
/// opened afresh each time as a file would be.
fn streamed_text(
    bytes: &[u8],
    format: SourceFormat,
    options: &ImportOptions,
    block: usize,
) -> Result<
    (
        hybrot_recording::import::Imported,
        Vec<hybrot_recording::SamplesRecord>,
        usize,
    ),
    ImportError,
> {
    let mut opened = 0;
    let (imported, layout) = import_text_header(
        || {
            opened += 1;
            Ok(std::io::BufReader::with_capacity(
                64,
                std::io::Cursor::new(bytes),
            ))
        },
        format,
        "t.csv",
        options,
    )?;
    let blocks = imported
        .text_blocks(std::io::Cursor::new(bytes), &layout, block, "t.csv")
        .collect::<Result<Vec<_>, _>>()?;
    Ok((imported, blocks, opened))
}

/// The streamed import of `bytes` is the whole-file import: the same
/// recording, the same blocks, or the same error.
fn assert_streamed_text_is_whole(bytes: &[u8], format: SourceFormat, options: &ImportOptions) {
    let whole_options = ImportOptions {
        format: Some(format),
        ..options.clone()
    };
    let whole = import(bytes, "t.csv", &whole_options);
    for block in [1, 7, DEFAULT_BLOCK] {
        let streamed = streamed_text(bytes, format, options, block);
        match (&whole, streamed) {
            (Ok(whole), Ok((header, blocks, opened))) => {
                assert!(header.data.is_empty(), "no samples kept up front");
                assert!(opened <= 2, "{opened} passes");
                let expected: Vec<_> = whole.sample_blocks(block).collect();
                assert_eq!(blocks.len(), expected.len());
                assert!(blocks == expected, "{options:?}, block {block}");
                assert_eq!(header.channels, whole.channels);
                assert_eq!(header.sweeps, whole.sweeps);
                assert_eq!(header.metadata, whole.metadata);
                assert_eq!(header.sample_rate_hz, whole.sample_rate_hz);
                assert_eq!(header.run_info("t.csv"), whole.run_info("t.csv"));
                assert_eq!(
                    header.import_metadata("t.csv"),
                    whole.import_metadata("t.csv")
                );
            }
            (Err(w), Err(s)) => assert_eq!(w.to_string(), s.to_string()),
            (w, s) => panic!(
                "whole {:?} but streamed {:?}",
                w.as_ref().map(|_| "ok"),
                s.map(|_| "ok")
            ),
        }
    }
}

#[test]
fn streamed_text_is_the_whole_files_import_and_errors() {
    let rate = ImportOptions {
        rate_hz: Some(10_000.0),
        ..ImportOptions::default()
    };
    let cases: &[(&[u8], SourceFormat, &ImportOptions)] = &[
        // Header with units, a named time column in ms, CRLF, comments, blanks.
        (
            b"# exported\r\ntime_ms,Vm (mV),I [pA]\r\n0,1.5,2\r\n\r\n0.1,-1,3\r\n% note\r\n0.2,4e-3,\"5\"\r\n",
            SourceFormat::Csv,
            &ImportOptions::default(),
        ),
        // No header, a uniform first column from one step: time.
        (b"0.001 1\n0.002 2\n0.003 3\n0.004 4\n", SourceFormat::Csv, &ImportOptions::default()),
        // No header, not uniform: every column is data, so the rate is needed.
        (b"0 1\n0.5 2\n0.6 3\n", SourceFormat::Csv, &rate),
        (b"0 1\n0.5 2\n0.6 3\n", SourceFormat::Csv, &ImportOptions::default()),
        // .dat: whitespace, never a header; a BOM; no newline at the end.
        ("\u{feff}1 2 3\n4 5 6".as_bytes(), SourceFormat::Dat, &rate),
        // Semicolons with decimal commas; --channels reordered and renamed.
        (
            b"a;b;c\n1,5;2;3\n4;5,25;6\n",
            SourceFormat::Csv,
            &ImportOptions {
                channels: Some(vec![("z".into(), 2), ("x".into(), 0)]),
                rate_hz: Some(2000.0),
                ..ImportOptions::default()
            },
        ),
        // Errors, at the same line and column either way.
        (b"t,v\n0,1\n0.1,2\n0.5,3\n", SourceFormat::Csv, &ImportOptions::default()),
        (b"t,v\n0,1\n", SourceFormat::Csv, &ImportOptions::default()),
        (b"t,v\n0,1\n0,2\n", SourceFormat::Csv, &ImportOptions::default()),
        (b"a,b\n1,2\n3\n", SourceFormat::Csv, &rate),
        (b"a,b\n1,2\n3,x\n", SourceFormat::Csv, &rate),
        (b"a,b\n1,2\n3,\n", SourceFormat::Csv, &rate),
        (b"a,b\n1,\xff\n", SourceFormat::Csv, &rate),
        (b"\xef\xbb\xbfa,\xc3\n", SourceFormat::Csv, &rate),
        (b"a,b\n", SourceFormat::Csv, &rate),
        (b"# only\n\n", SourceFormat::Csv, &rate),
        (b"", SourceFormat::Csv, &rate),
        (b"time,v\n0,1\n1,2\n", SourceFormat::Csv, &ImportOptions { rate_hz: Some(-1.0), ..ImportOptions::default() }),
        (b"time\n0\n1\n", SourceFormat::Csv, &ImportOptions::default()),
        (
            b"a,b\n1,2\n",
            SourceFormat::Csv,
            &ImportOptions {
                channels: Some(vec![("z".into(), 5)]),
                rate_hz: Some(100.0),
                ..ImportOptions::default()
            },
        ),
    ];
    for (bytes, format, options) in cases {
        assert_streamed_text_is_whole(bytes, *format, options);
    }
}

#[test]
#[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
fn streamed_text_is_the_whole_import_of_every_shared_text_file() {
    let rate = ImportOptions {
        rate_hz: Some(10_000.0),
        ..ImportOptions::default()
    };
    for (name, format) in [
        (GNB_CSV, SourceFormat::Csv),
        ("gnb-interplay/example_sync_exp1.csv", SourceFormat::Csv),
        (
            "gnb-burst-reset/intervals_two_cycles.csv",
            SourceFormat::Dat,
        ),
        (
            "gnb-burst-reset/intervals_two_cycles.csv",
            SourceFormat::Csv,
        ),
        (
            "gnb-burst-reset/derived_sim_noIext_cycles.csv",
            SourceFormat::Csv,
        ),
    ] {
        let bytes = std::fs::read(shared(name)).unwrap();
        assert_streamed_text_is_whole(&bytes, format, &rate);
        // The real file imports (not only agrees on an error).
        assert!(
            streamed_text(&bytes, format, &rate, DEFAULT_BLOCK).is_ok(),
            "{name} as {format:?}"
        );
    }
}

#[test]
#[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
fn episodic_abf_sweeps_are_marked() {
    let path = shared("abf/05210017_vc_abf1.abf");
    let imp = parse_abf(&std::fs::read(path).unwrap(), "e.abf").unwrap();
    assert_eq!(imp.sweeps.len(), 6);
    assert_eq!(imp.metadata["abf_mode"], "episodic");
    let blocks: Vec<_> = imp.sample_blocks(1000).collect();
    // Every sweep starts its own block.
    for s in &imp.sweeps {
        assert!(blocks.iter().any(|b| b.first_sample == s.first_sample));
    }
    let meta = imp.import_metadata("e.abf");
    assert_eq!(meta["sweep_count"], "6");
    assert!(
        meta["sweeps"].starts_with("[[0,60000],[60000,60000]"),
        "{}",
        meta["sweeps"]
    );
}

#[test]
#[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
fn the_real_csv_imports() {
    let path = shared(GNB_CSV);
    let imp = import(
        &std::fs::read(path).unwrap(),
        "example_var_exp1.csv",
        &ImportOptions {
            rate_hz: Some(10_000.0),
            ..ImportOptions::default()
        },
    )
    .unwrap();
    let names: Vec<&str> = imp.channels.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, vec!["Extracellular", "Intracellular_PD1"]);
    assert_eq!(imp.samples_per_channel(), 51_000);
}

mod mutations {
    use super::*;
    use proptest::prelude::*;

    #[derive(Debug, Clone)]
    enum Mutation {
        Flip {
            at: usize,
            bits: u8,
        },
        /// Four bytes become a huge number (a length or count field).
        Huge {
            at: usize,
            value: u32,
        },
        Cut {
            at: usize,
        },
        Insert {
            at: usize,
            bytes: Vec<u8>,
        },
    }

    fn mutation() -> impl Strategy<Value = Mutation> {
        prop_oneof![
            (any::<usize>(), 1u8..=255).prop_map(|(at, bits)| Mutation::Flip { at, bits }),
            (any::<usize>(), any::<u32>()).prop_map(|(at, value)| Mutation::Huge { at, value }),
            any::<usize>().prop_map(|at| Mutation::Cut { at }),
            (
                any::<usize>(),
                proptest::collection::vec(any::<u8>(), 1..16)
            )
                .prop_map(|(at, bytes)| Mutation::Insert { at, bytes }),
        ]
    }

    /// `focus`: positions fall in the first `focus` bytes (an ABF header) half the time.
    fn apply(mut bytes: Vec<u8>, m: &Mutation, focus: usize) -> Vec<u8> {
        let n = bytes.len().max(1);
        let pos = |at: usize| {
            if focus > 0 && at.is_multiple_of(2) {
                (at / 2) % focus.min(n)
            } else {
                at % n
            }
        };
        match m {
            Mutation::Flip { at, bits } => {
                if !bytes.is_empty() {
                    let p = pos(*at);
                    bytes[p] ^= bits;
                }
            }
            Mutation::Huge { at, value } => {
                let p = pos(*at).min(bytes.len().saturating_sub(4));
                let end = (p + 4).min(bytes.len());
                bytes[p..end].copy_from_slice(&value.to_le_bytes()[..end - p]);
            }
            Mutation::Cut { at } => bytes.truncate(pos(*at)),
            Mutation::Insert { at, bytes: b } => {
                let p = pos(*at).min(bytes.len());
                bytes.splice(p..p, b.iter().copied());
            }
        }
        bytes
    }

    fn csv_original() -> Vec<u8> {
        // The real file's first 2000 rows when present, else a synthetic one.
        if let Ok(p) = repo().join("../shared/data").join(GNB_CSV).canonicalize() {
            let text = std::fs::read_to_string(p).unwrap();
            return text
                .lines()
                .take(2000)
                .collect::<Vec<_>>()
                .join("\n")
                .into_bytes();
        }
        let mut s = String::from("time (s);Vm (mV);I [pA]\n");
        for i in 0..500 {
            s.push_str(&format!(
                "{};{};{}\n",
                i as f64 * 1e-4,
                (i as f64).sin(),
                -i
            ));
        }
        s.into_bytes()
    }

    fn check(result: Result<hybrot_recording::import::Imported, ImportError>) {
        match result {
            Ok(imp) => {
                // A result is a consistent recording.
                let n = imp.samples_per_channel();
                assert!(imp.data.iter().all(|d| d.len() == n));
                assert!(imp.sweeps.iter().map(|s| s.len).sum::<usize>() <= n);
                let _ = imp.sample_blocks(1000).count();
                assert!(imp.sample_rate_hz.is_finite() && imp.sample_rate_hz > 0.0);
            }
            Err(e) => assert!(!e.to_string().is_empty()),
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

        #[test]
        fn csv_and_dat_never_panic(ms in proptest::collection::vec(mutation(), 1..5)) {
            let mut bytes = csv_original();
            for m in &ms {
                bytes = apply(bytes, m, 0);
            }
            for format in [SourceFormat::Csv, SourceFormat::Dat] {
                check(import(&bytes, "m.csv", &ImportOptions {
                    format: Some(format),
                    rate_hz: Some(10_000.0),
                    ..ImportOptions::default()
                }));
                check(import(&bytes, "m.csv", &ImportOptions {
                    format: Some(format),
                    ..ImportOptions::default()
                }));
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

        #[test]
        fn truth_csv_never_panics(ms in proptest::collection::vec(mutation(), 1..5)) {
            let mut bytes = b"neuron,on_s,off_s\nPD,0.164,0.27\nLP,0.42,0.51\npy,0.55,0.9\n".to_vec();
            for m in &ms {
                bytes = apply(bytes, m, 0);
            }
            match hybrot_recording::import::parse_truth_csv(&bytes, "t.csv", 10_000.0) {
                Ok(bursts) => prop_assert!(bursts.iter().all(|b| b.offset_sample >= b.onset_sample)),
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        #[test]
        #[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
        fn abf_never_panics(
            file in 0usize..3,
            ms in proptest::collection::vec(mutation(), 1..5),
        ) {
            let path = repo().join("../shared/data/abf").join(ABF_FILES[file]);
            let Ok(original) = std::fs::read(&path) else {
                needs(&format!("{} (../shared/data beside the checkout)", path.display()));
            };
            let mut bytes = original;
            for m in &ms {
                bytes = apply(bytes, m, 8192);
            }
            check(import(&bytes, "m.abf", &ImportOptions {
                format: Some(SourceFormat::Abf),
                ..ImportOptions::default()
            }));
            // The streamed import of the same bytes: an error or blocks, never a
            // panic, and the whole file's blocks when both succeed.
            let streamed = streamed_abf(&bytes, &ImportOptions::default());
            if let (Ok((_, blocks)), Ok(whole)) = (&streamed, parse_abf(&bytes, "m.abf")) {
                let expected: Vec<_> = whole.sample_blocks(DEFAULT_BLOCK).collect();
                prop_assert!(blocks == &expected);
            }
        }
    }
}

// ---- the real binary ----

fn run(args: &[&std::ffi::OsStr]) -> std::process::Output {
    let bin = hybrot_bin();
    Command::new(bin).args(args).output().expect("run hybrot")
}

fn os(s: &str) -> &std::ffi::OsStr {
    std::ffi::OsStr::new(s)
}

/// The `import` Metadata record of an MCAP file.
fn import_metadata(path: &Path) -> BTreeMap<String, String> {
    let bytes = std::fs::read(path).unwrap();
    for record in mcap::read::LinearReader::new(&bytes).unwrap() {
        if let mcap::records::Record::Metadata(m) = record.unwrap() {
            if m.name == "import" {
                return m.metadata;
            }
        }
    }
    panic!("no import metadata in {}", path.display());
}

#[test]
#[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
fn cli_imports_the_real_csv_with_a_channel_map_and_truth() {
    let csv = shared(GNB_CSV);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("gnb.mcap");
    let truth = dir.path().join("truth.csv");
    std::fs::write(&truth, "neuron,on_s,off_s\nPD,0.164,0.40\nPD,1.009,1.3\n").unwrap();
    let o = run(&[
        os("import"),
        csv.as_os_str(),
        os("--out"),
        out.as_os_str(),
        os("--rate"),
        os("10000"),
        os("--channels"),
        os("extracellular=0,intracellular=1"),
        os("--truth"),
        truth.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec = read_recording_strict(&out).unwrap();
    let info = rec.run_info.as_ref().unwrap();
    assert_eq!(info.sample_rate_hz, 10_000.0);
    assert_eq!(info.channels, vec!["extracellular", "intracellular"]);
    assert_eq!(info.card_timing, "imported");
    assert_eq!(rec.samples.len(), 51);
    assert!(rec.samples.iter().all(|b| b.count == 1000));
    let (index, channels) = rec
        .channel_arrays(&["extracellular".into(), "intracellular".into()])
        .unwrap();
    assert_eq!(index.len(), 51_000);
    assert_eq!(index[50_999], 50_999);
    assert_eq!(rec.samples[1].t_first_ns, 100_000_000);
    // The values are the file's.
    let text = std::fs::read_to_string(&csv).unwrap();
    for (i, line) in text.lines().skip(1).enumerate().step_by(997) {
        let mut it = line.split(',').map(|v| v.trim().parse::<f32>().unwrap());
        assert_eq!(channels[0][i], it.next().unwrap(), "row {i}");
        assert_eq!(channels[1][i], it.next().unwrap(), "row {i}");
    }
    assert_eq!(rec.truth_bursts.len(), 2);
    assert_eq!(rec.truth_bursts[0].onset_sample, 1640);
    let meta = import_metadata(&out);
    assert_eq!(meta["source_file"], "example_var_exp1.csv");
    assert_eq!(meta["channel.extracellular.source_name"], "Extracellular");
    assert_eq!(meta["text_delimiter"], "comma");
    assert_eq!(meta["truth_file"], "truth.csv");

    // A first-class recording: the offline threshold pipeline scores it (the lab
    // configuration with 1 s calibrations of the normaliser and the thresholds,
    // the file being 5.1 s; evaluate scores after both) against the truth.
    let lab = std::fs::read_to_string(repo().join("config/lab.toml")).unwrap();
    assert!(lab.contains("\ncalibration_s = 5.0\n"));
    assert!(lab.contains("\ncalibration_s = 10.0\n"));
    let config = dir.path().join("lab-1s.toml");
    std::fs::write(
        &config,
        lab.replace("\ncalibration_s = 5.0\n", "\ncalibration_s = 1.0\n")
            .replace("\ncalibration_s = 10.0\n", "\ncalibration_s = 1.0\n"),
    )
    .unwrap();
    let o = run(&[
        os("evaluate"),
        out.as_os_str(),
        os("--classifier"),
        os("threshold"),
        os("--config"),
        config.as_os_str(),
        os("--json"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!o.stdout.is_empty());

    // Refuses to overwrite without --force.
    let again = [
        os("import"),
        csv.as_os_str(),
        os("--out"),
        out.as_os_str(),
        os("--rate"),
        os("10000"),
    ];
    let o = run(&again);
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    let mut forced = again.to_vec();
    forced.push(os("--force"));
    let o = run(&forced);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Default names come from the header.
    let rec = read_recording_strict(&out).unwrap();
    assert_eq!(
        rec.run_info.unwrap().channels,
        vec!["Extracellular", "Intracellular_PD1"]
    );
}

#[test]
#[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
fn cli_imports_abf_files() {
    for (name, sweeps, per_sweep) in [
        ("16d22006_kim_gapfree.abf", 1usize, 483_000usize),
        ("05210017_vc_abf1.abf", 6, 60_000),
    ] {
        let abf = shared(&format!("abf/{name}"));
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("abf.mcap");
        let o = run(&[os("import"), abf.as_os_str(), os("--out"), out.as_os_str()]);
        assert!(
            o.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let rec = read_recording_strict(&out).unwrap();
        let info = rec.run_info.clone().unwrap();
        let total: u64 = rec.samples.iter().map(|b| u64::from(b.count)).sum();
        assert_eq!(total as usize, sweeps * per_sweep, "{name}");
        let (_, channels) = rec.channel_arrays(&info.channels).unwrap();
        let ours = parse_abf(&std::fs::read(&abf).unwrap(), name).unwrap();
        assert_eq!(channels, ours.data, "{name}");
        // int16 data: recorded as the file's own integers, every block.
        assert_eq!(info.conversions.len(), info.channels.len(), "{name}");
        let bytes = std::fs::read(&out).unwrap();
        let mut blocks = 0;
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            if m.channel.topic == hybrot_recording::TOPIC_SAMPLES {
                let c = hybrot_recording::codes::coded_channels(&m.data).unwrap();
                assert_eq!(c.as_values, 0, "{name}");
                blocks += 1;
            }
        }
        assert_eq!(blocks, rec.samples.len(), "{name}");
        let meta = import_metadata(&out);
        assert_eq!(meta["sweep_count"], sweeps.to_string(), "{name}");
        assert_eq!(meta["source_format"], "abf");
        assert!(meta.contains_key("abf_version"));
    }
}

#[test]
fn cli_bad_input_exits_with_2() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "a,b\n1,2\n3,oops\n").unwrap();
    let out = dir.path().join("bad.mcap");
    let o = run(&[
        os("import"),
        bad.as_os_str(),
        os("--out"),
        out.as_os_str(),
        os("--rate"),
        os("1000"),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("line 3, column 2"), "{stderr}");
    assert!(!out.exists(), "no output is left behind");
    // No rate for a file without a time column; a bad channel map; a non-ABF ABF.
    for args in [
        vec![os("import"), bad.as_os_str(), os("--out"), out.as_os_str()],
        vec![
            os("import"),
            bad.as_os_str(),
            os("--out"),
            out.as_os_str(),
            os("--rate"),
            os("1000"),
            os("--format"),
            os("abf"),
        ],
    ] {
        let o = run(&args);
        assert_eq!(
            o.status.code(),
            Some(2),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    std::fs::write(&bad, "a,b\n1,2\n").unwrap();
    let o = run(&[
        os("import"),
        bad.as_os_str(),
        os("--out"),
        out.as_os_str(),
        os("--rate"),
        os("1000"),
        os("--channels"),
        os("x=5"),
    ]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
