//! Writes a synthetic Hybrot recording (samples, events, commands, outputs,
//! loopback passthrough, truth, health) for checking readers, and optionally
//! the Rust latency and loopback reports as JSON, e.g.
//!
//! ```text
//! cargo run -p hybrot-recording --example write_demo -- demo.mcap latency.json loopback.json
//! python3 scripts/check_recording.py demo.mcap --compare latency.json
//! python3 scripts/check_recording.py demo.mcap --compare loopback.json
//! ```
//!
//! `write_demo --analyse FILE.mcap [LATENCY.json] [LOOPBACK.json]` only reports
//! (tolerantly) on an existing file. The loopback channels are `loop_in` (input square wave) and `loop_echo`.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use hybrot_analysis::{latency_report, loopback_report, render_loopback_text, render_text};
use hybrot_recording::*;

/// xorshift64*: deterministic jitter without a dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    /// Uniform in 0..n.
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn unit(&mut self) -> f32 {
        (self.below(1_000_000) as f32 / 1_000_000.0) - 0.5
    }
}

const RATE: u64 = 10_000;
const NS_PER_SAMPLE: u64 = 1_000_000_000 / RATE;
const T0: u64 = 1_000_000_000;
const BLOCK: u64 = 50;
const SECONDS: u64 = 3;

fn t_acq(sample: u64) -> u64 {
    T0 + sample * NS_PER_SAMPLE
}

fn stamps(rng: &mut Rng, t_acq_ns: u64, stages: &[&str]) -> Vec<StampRecord> {
    let mut t = t_acq_ns + 20_000 + rng.below(30_000);
    let mut out = vec![StampRecord {
        stage: stages[0].into(),
        recv_ns: t_acq_ns,
        pub_ns: t,
    }];
    for s in &stages[1..] {
        let recv = t + 2_000 + rng.below(8_000);
        t = recv + 5_000 + rng.below(40_000);
        out.push(StampRecord {
            stage: s.to_string(),
            recv_ns: recv,
            pub_ns: t,
        });
    }
    out
}

fn level(k: u64) -> f32 {
    if (k / 100) % 2 == 1 {
        1.0
    } else {
        -1.0
    }
}

fn build(rng: &mut Rng) -> Vec<(u64, Record)> {
    let n = RATE * SECONDS;
    let mut out: Vec<(u64, Record)> = Vec::new();
    out.push((
        T0,
        Record::RunInfo(RunInfoRecord {
            hybrot_version: env!("CARGO_PKG_VERSION").into(),
            config_file: "demo.toml".into(),
            config_toml: "[acquire]\nsample_rate_hz = 10000\n".into(),
            sample_rate_hz: RATE as f64,
            channels: vec![
                "extracellular".into(),
                "intracellular".into(),
                "loop_in".into(),
                "loop_echo".into(),
            ],
            card: "synthetic".into(),
            card_timing: "software".to_string(),
            started_ns: T0,
            classifier: "threshold".into(),
            model_file: String::new(),
            ..RunInfoRecord::default()
        }),
    ));
    // Samples in blocks; block 100 is lost (a gap) to exercise gap reporting.
    let mut echo_delay = 2u64;
    for (b, first) in (0..n).step_by(BLOCK as usize).enumerate() {
        if b == 100 {
            continue;
        }
        let ks = first..first + BLOCK;
        let ext: Vec<f32> = ks
            .clone()
            .map(|k| (k as f32 * 0.05).sin() * 0.2 + rng.unit() * 0.01)
            .collect();
        let intra: Vec<f32> = ks.clone().map(|k| (k as f32 * 0.001).sin()).collect();
        let input: Vec<f32> = ks.clone().map(|k| level(k) + rng.unit() * 0.05).collect();
        let echo: Vec<f32> = ks
            .clone()
            .map(|k| {
                if k % 100 == 0 {
                    echo_delay = 1 + rng.below(4);
                }
                let src = k.saturating_sub(echo_delay);
                0.9 * level(src) + rng.unit() * 0.05
            })
            .collect();
        let last = first + BLOCK - 1;
        out.push((
            t_acq(last) + 30_000,
            Record::Samples(SamplesRecord {
                first_sample: first,
                count: BLOCK as u32,
                t_first_ns: t_acq(first),
                t_acq_ns: t_acq(last),
                channels: BTreeMap::from([
                    ("extracellular".into(), ext),
                    ("intracellular".into(), intra),
                    ("loop_in".into(), input),
                    ("loop_echo".into(), echo),
                ]),
            }),
        ));
    }
    // Passthrough writes for every sample but a few.
    for k in 0..n {
        if k % 1000 == 200 {
            continue; // lost write: that edge is reported missed
        }
        let t = t_acq(k);
        let trace = TraceRecord {
            origin_sample: k,
            t_acq_ns: t,
            stamps: stamps(rng, t, &["acquire", "inject"]),
        };
        out.push((
            t + 150_000,
            Record::Output(OutputRecord {
                seq: k,
                current_na: 0.0,
                volts: level(k),
                channel: 1,
                t_write_ns: t + 40_000 + rng.below(80_000),
                cause_onset_sample: None,
                t_acq_onset_ns: None,
                clamped: false,
                reason: "passthrough".into(),
                trace,
            }),
        ));
    }
    // A pyloric-like rhythm: LP, PY, PD bursts every ~1 s.
    let mut seq = 0;
    let mut cmd_seq = 0;
    let mut onset = 500u64;
    while onset + 9_000 < n {
        for (neuron, offset) in [("LP", 0u64), ("PY", 3_000), ("PD", 6_000)] {
            let on = onset + offset + rng.below(200);
            out.push((
                t_acq(on),
                Record::TruthBurst(TruthBurstRecord {
                    neuron: neuron.into(),
                    onset_sample: on,
                    offset_sample: on + 1_500,
                }),
            ));
            let ev_onset = on + rng.below(20);
            let decided = ev_onset + 30 + rng.below(60);
            let t_dec = t_acq(decided);
            let st = stamps(rng, t_dec, &["acquire", "window", "classify", "fsm"]);
            let t_pub = st.last().map_or(t_dec, |s| s.pub_ns);
            let trace = TraceRecord {
                origin_sample: decided,
                t_acq_ns: t_dec,
                stamps: st.clone(),
            };
            out.push((
                t_pub + 10_000,
                Record::Event(BurstEventRecord {
                    seq,
                    neuron: neuron.into(),
                    onset_sample: ev_onset,
                    decided_sample: decided,
                    t_acq_onset_ns: t_acq(ev_onset),
                    t_acq_ns: t_dec,
                    t_pub_ns: t_pub,
                    trace,
                }),
            ));
            seq += 1;
            if neuron == "PD" {
                // The controller reacts to PD with a pulse.
                let mut full = st.clone();
                let mut t = t_pub;
                for stage in ["control", "inject"] {
                    let recv = t + 3_000 + rng.below(10_000);
                    t = recv + 10_000 + rng.below(200_000);
                    full.push(StampRecord {
                        stage: stage.into(),
                        recv_ns: recv,
                        pub_ns: t,
                    });
                }
                let trace = TraceRecord {
                    origin_sample: decided,
                    t_acq_ns: t_dec,
                    stamps: full.clone(),
                };
                let control = &full[4];
                out.push((
                    control.pub_ns + 5_000,
                    Record::Command(CommandRecord {
                        seq: cmd_seq,
                        kind: "pulse".into(),
                        current_na: 2.0,
                        duration_ns: 50_000_000,
                        cause_onset_sample: Some(ev_onset),
                        t_acq_onset_ns: Some(t_acq(ev_onset)),
                        trace: TraceRecord {
                            origin_sample: decided,
                            t_acq_ns: t_dec,
                            stamps: full[..5].to_vec(),
                        },
                    }),
                ));
                let inject_recv = full[5].recv_ns;
                let t_write = inject_recv + 5_000 + rng.below(20_000);
                for (reason, t_w, cause) in [
                    ("command", t_write, Some(ev_onset)),
                    ("pulse-end", t_write + 50_000_000, None),
                ] {
                    out.push((
                        t_w + 5_000,
                        Record::Output(OutputRecord {
                            seq: 1_000_000 + cmd_seq,
                            current_na: if cause.is_some() { 2.0 } else { 0.0 },
                            volts: if cause.is_some() { 0.2 } else { 0.0 },
                            channel: 0,
                            t_write_ns: t_w,
                            cause_onset_sample: cause,
                            t_acq_onset_ns: cause.map(t_acq),
                            clamped: false,
                            reason: reason.into(),
                            trace: trace.clone(),
                        }),
                    ));
                }
                cmd_seq += 1;
            }
        }
        onset += 9_500 + rng.below(1_000);
    }
    for s in 0..SECONDS * 2 {
        for stage in [
            "acquire", "window", "classify", "fsm", "control", "inject", "record",
        ] {
            let t = T0 + s * 500_000_000;
            out.push((
                t,
                Record::Health(HealthRecord {
                    stage: stage.into(),
                    pid: 4242,
                    t_ns: t,
                    uptime_ns: t - T0,
                    messages_in: s * 100,
                    messages_out: s * 100,
                    drops: 0,
                    missed_deadlines: 0,
                    ring_overflows: 0,
                    card_overruns: 0,
                    clock_drift_ppm: 0.0,
                    restarts: 0,
                    last_sample: s * 5_000,
                    unwritten: 0,
                    latency_count: 0,
                    latency_p50_ns: 0,
                    latency_p99_ns: 0,
                    latency_max_ns: 0,
                    recorded_bytes: 0,
                    disk_free_bytes: 0,
                }),
            ));
        }
    }
    // The recorder logs in arrival order.
    out.sort_by_key(|(t, _)| *t);
    out
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    // `--analyse IN.mcap ...` skips writing and reports on an existing file
    // (tolerantly, so damaged files can be compared too).
    let analyse_only = args.first().is_some_and(|a| a.as_os_str() == "--analyse");
    let args = if analyse_only { &args[1..] } else { &args[..] };
    let Some(path) = args.first() else {
        return Err(
            "usage: write_demo [--analyse] FILE.mcap [LATENCY.json] [LOOPBACK.json]".into(),
        );
    };
    if !analyse_only {
        write(path)?;
    }
    let rec = if analyse_only {
        read_recording(path)?
    } else {
        read_recording_strict(path)?
    };
    let latency = latency_report(&rec, 10.0);
    print!("{}", render_text(&latency));
    let loopback = loopback_report(&rec, "loop_in", "loop_echo");
    print!("{}", render_loopback_text(&loopback));
    if let Some(p) = args.get(1) {
        std::fs::write(p, serde_json::to_vec_pretty(&latency)?)?;
    }
    if let Some(p) = args.get(2) {
        std::fs::write(p, serde_json::to_vec_pretty(&loopback)?)?;
    }
    Ok(())
}

pub fn write(path: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
    write_with(path, WriterOptions::default())
}

/// [`write`] with the given writer options (e.g. JSON samples).
pub fn write_with(
    path: &std::path::Path,
    options: WriterOptions,
) -> Result<(), Box<dyn std::error::Error>> {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let records = build(&mut rng);
    let mut writer = RecordingWriter::create(path, options)?;
    let mut next_flush = T0;
    for (t, record) in &records {
        if *t >= next_flush {
            // The recorder flushes a chunk every chunk_duration (here 250 ms).
            writer.flush_chunk()?;
            next_flush = t + 250_000_000;
        }
        writer.write(record, *t, *t)?;
    }
    let written = writer.messages_written();
    writer.finish()?;
    eprintln!("wrote {written} messages to {}", path.display());
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("write_demo: {e}");
            ExitCode::FAILURE
        }
    }
}
