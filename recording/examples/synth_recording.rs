//! Writes a synthetic recording of `MINUTES` minutes, two channels at 10 kHz in
//! blocks of 100 samples plus a health record a second, for measuring file size
//! and reader memory; then, with `--read`, reads a file back and prints what it
//! found (`--stream`: samples only, through `SampleStream`).
//!
//! `cargo run --release -p hybrot-recording --example synth_recording -- OUT.mcap MINUTES [cdr|json]`
//! `cargo run --release -p hybrot-recording --example synth_recording -- --read FILE [--stream]`

use std::collections::BTreeMap;
use std::path::Path;

use hybrot_recording::{
    read_recording, HealthRecord, Record, RecordingWriter, SampleEncoding, SampleStream,
    SamplesRecord, WriterOptions,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--read") {
        let path = Path::new(args.get(1).ok_or("--read FILE")?);
        if args.get(2).map(String::as_str) == Some("--stream") {
            let mut stream = SampleStream::open(path)?;
            let (mut blocks, mut values, mut sum) = (0u64, 0u64, 0f64);
            for b in stream.by_ref() {
                let b = b?;
                blocks += 1;
                values += b.values.len() as u64;
                sum += b.values.iter().map(|&v| f64::from(v)).sum::<f64>();
            }
            println!(
                "stream: {blocks} blocks, {values} values, sum {sum:.6}, damage {:?}",
                stream.damage()
            );
        } else {
            let rec = read_recording(path)?;
            let values: usize = rec
                .samples
                .iter()
                .flat_map(|b| b.channels.values())
                .map(Vec::len)
                .sum();
            println!(
                "read_recording: {} blocks, {values} values, damage {:?}",
                rec.samples.len(),
                rec.damage
            );
        }
        return Ok(());
    }
    let out = Path::new(args.first().ok_or("OUT.mcap MINUTES [cdr|json]")?);
    let minutes: u64 = args.get(1).ok_or("MINUTES")?.parse()?;
    let sample_encoding = match args.get(2) {
        None => SampleEncoding::Cdr,
        Some(name) => {
            SampleEncoding::from_name(name).ok_or_else(|| format!("unknown encoding {name}"))?
        }
    };
    let mut w = RecordingWriter::create(
        out,
        WriterOptions {
            sample_encoding,
            ..Default::default()
        },
    )?;
    // A cheap deterministic noise source (xorshift) plus slow oscillations.
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut noise = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    };
    let blocks = minutes * 60 * 100;
    for i in 0..blocks {
        let first = i * 100;
        let t = first * 100_000;
        let mut ext = Vec::with_capacity(100);
        let mut int = Vec::with_capacity(100);
        for k in 0..100 {
            let s = (first + k) as f32 / 10_000.0;
            ext.push(0.01 * noise() + 0.02 * (s * 7.0).sin());
            int.push(-0.06 + 0.01 * (s * 1.3).sin() + 0.001 * noise());
        }
        let r = SamplesRecord {
            first_sample: first,
            count: 100,
            t_first_ns: t,
            t_acq_ns: t + 9_900_000,
            channels: BTreeMap::from([
                ("extracellular".to_string(), ext),
                ("intracellular".to_string(), int),
            ]),
        };
        w.write(&Record::Samples(r), t + 10_000_000, t + 9_900_000)?;
        if i % 50 == 49 {
            w.flush_chunk()?;
        }
        if i % 100 == 99 {
            let h = HealthRecord {
                stage: "acquire".into(),
                pid: 1,
                t_ns: t,
                uptime_ns: t,
                messages_in: i,
                messages_out: i,
                drops: 0,
                missed_deadlines: 0,
                ring_overflows: 0,
                card_overruns: 0,
                clock_drift_ppm: 0.0,
                restarts: 0,
                last_sample: first + 99,
                unwritten: 0,
                latency_count: 0,
                latency_p50_ns: 0,
                latency_p99_ns: 0,
                latency_max_ns: 0,
                recorded_bytes: 0,
                disk_free_bytes: 0,
            };
            w.write(&Record::Health(h), t, t)?;
        }
    }
    w.finish()?;
    println!("wrote {} ({} blocks)", out.display(), blocks);
    Ok(())
}
