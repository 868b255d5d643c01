//! Writes a recording of the configured synthetic card, offline and as fast as
//! it goes: the test bed for replay throughput and hour-long readers.
//!
//! `cargo run --release -p hybrot-cards --example synthetic_recording -- \
//!     --config config/sim.toml --seconds 600 --out /tmp/sim-10min.mcap`
//!
//! The samples come from the card `hybrot-acquire` opens (the same code), read
//! tick by tick with no current injected, with its ground truth; times are the
//! sample clock's (sample i at i × period from 0).

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use hybrot_algo::synthetic::TruthRecord;
use hybrot_cards::Source;
use hybrot_recording::{
    Record, RecordingWriter, RunInfoRecord, SamplesRecord, TruthBurstRecord, TruthSpikeRecord,
    WriterOptions,
};

const BLOCK: usize = 64;

fn main() -> anyhow::Result<()> {
    let mut config = PathBuf::from("config/sim.toml");
    let mut seconds = 600.0f64;
    let mut out: Option<PathBuf> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--config" => config = value()?.into(),
            "--seconds" => seconds = value()?.parse().context("--seconds")?,
            "--out" => out = Some(value()?.into()),
            other => anyhow::bail!("unknown argument {other:?} (--config, --seconds, --out)"),
        }
    }
    let out = out.context("--out FILE is required")?;
    let settings = hybrot_config::load(&config)?;
    let prefix = format!("synrec{}_", std::process::id());
    let truth: Arc<Mutex<Vec<TruthRecord>>> = Arc::default();
    let sink = {
        let truth = Arc::clone(&truth);
        Box::new(move |t| {
            if let Ok(mut v) = truth.lock() {
                v.push(t);
            }
        })
    };
    let opened = hybrot_cards::open_source(&settings, &prefix, sink)?;
    let Source::Ticked(mut card) = opened.source else {
        anyhow::bail!("{}: not a simulated card", config.display());
    };
    let channels = settings.pipeline.channels.clone();
    let period_ns = settings.pipeline.sample_period_ns();
    let total = (seconds * settings.pipeline.sample_rate_hz) as u64;
    let mut writer = RecordingWriter::create(&out, WriterOptions::default())?;
    writer.write(
        &Record::RunInfo(RunInfoRecord {
            hybrot_version: env!("CARGO_PKG_VERSION").to_string(),
            config_file: config.display().to_string(),
            config_toml: settings.text.clone(),
            sample_rate_hz: settings.pipeline.sample_rate_hz,
            channels: channels.clone(),
            card: opened.description.to_string(),
            card_timing: "software".into(),
            classifier: settings.classify.method.name().to_string(),
            ..RunInfoRecord::default()
        }),
        0,
        0,
    )?;
    let mut values = vec![0.0f32; channels.len()];
    let mut columns: Vec<Vec<f32>> = vec![Vec::with_capacity(BLOCK); channels.len()];
    let mut first = 0u64;
    for i in 0..total {
        card.read_tick(&mut values)?;
        for (col, v) in columns.iter_mut().zip(&values) {
            col.push(*v);
        }
        if columns[0].len() == BLOCK || i + 1 == total {
            let count = columns[0].len() as u32;
            let t_last = i * period_ns;
            let record = SamplesRecord {
                first_sample: first,
                count,
                t_first_ns: first * period_ns,
                t_acq_ns: t_last,
                channels: channels
                    .iter()
                    .cloned()
                    .zip(columns.iter_mut().map(std::mem::take))
                    .collect(),
            };
            writer.write(&Record::Samples(record), t_last, t_last)?;
            first = i + 1;
            let drained: Vec<TruthRecord> = truth
                .lock()
                .map(|mut v| v.drain(..).collect())
                .unwrap_or_default();
            for t in drained {
                let r = match t {
                    TruthRecord::Spike { neuron, sample } => Record::TruthSpike(TruthSpikeRecord {
                        neuron: neuron.name().into(),
                        sample,
                    }),
                    TruthRecord::Burst {
                        neuron,
                        onset_sample,
                        offset_sample,
                    } => Record::TruthBurst(TruthBurstRecord {
                        neuron: neuron.name().into(),
                        onset_sample,
                        offset_sample,
                    }),
                };
                writer.write(&r, t_last, t_last)?;
            }
        }
    }
    writer.finish()?;
    hybrot_cards::cleanup(&prefix);
    eprintln!(
        "{total} samples ({seconds} s) of {} to {}",
        opened.description,
        out.display()
    );
    Ok(())
}
