//! The threshold classifier with hand-set thresholds (the thesis's 5 z / 2 z) and
//! with `"auto"` (calibrated per preparation) on one recording, scored against the
//! recording's truth (`/truth/bursts`) after the FSM: over the span after the
//! normaliser's calibration (the threshold calibration span included, where auto
//! labels noise; what `hybrot evaluate` scored until it left calibration spans out)
//! and over the samples after the calibration span alone (what it scores now). The figures behind docs/accuracy.md's "Threshold calibration".
//!
//! `cargo run --release -p hybrot-sorting --example threshold_calibration -- REC.mcap CONFIG.toml`

use std::path::Path;

use hybrot_analysis::evaluate::{label_of, period_jaccard, truth_reference};
use hybrot_config::{Level, Settings};
use hybrot_sorting::offline::{front_end_of, sort_threshold, threshold_labels_calibrated};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(file), Some(config)) = (args.get(1), args.get(2)) else {
        anyhow::bail!("usage: threshold_calibration REC.mcap CONFIG.toml");
    };
    let rec = hybrot_recording::read_recording(Path::new(file))?;
    let base = hybrot_config::load_for_analysis(Path::new(config))?;
    let replayed = front_end_of(&rec, &base)?;
    let truth: Vec<_> = truth_reference(&rec)?
        .bursts
        .iter()
        .map(|t| (label_of(&t.neuron), t.onset_sample))
        .collect();
    let first = replayed.samples[0];
    let last = *replayed.samples.last().unwrap_or(&first);
    let with = |lp: Level, pd: Level| -> anyhow::Result<Settings> {
        let mut s = base.clone();
        let t = s
            .classify
            .threshold
            .as_mut()
            .ok_or_else(|| anyhow::anyhow!("no threshold classifier in {config}"))?;
        t.calibration.threshold_lp = lp;
        t.calibration.threshold_pd = pd;
        Ok(s)
    };
    let span = base
        .classify
        .threshold
        .as_ref()
        .map_or(0, |t| t.calibration.span_samples) as u64;
    println!(
        "{file}: samples {first}..={last}; calibration span {span} samples (ends at {})",
        first + span
    );
    println!(
        "thresholds | LP PY PD mean (scored span) | LP PY PD mean (after the calibration span)"
    );
    for (name, lp, pd) in [
        ("5 / 2 by hand", Level::Fixed(5.0), Level::Fixed(2.0)),
        ("auto / 2", Level::Auto, Level::Fixed(2.0)),
        ("5 / auto", Level::Fixed(5.0), Level::Auto),
        ("auto / auto", Level::Auto, Level::Auto),
    ] {
        let s = with(lp, pd)?;
        let (_, cal) = threshold_labels_calibrated(&replayed, &s.classify)?;
        let sort = sort_threshold(&replayed, &s)?;
        let onsets: Vec<_> = sort
            .onsets
            .iter()
            .map(|o| (o.neuron, o.onset_sample))
            .collect();
        let (o, t) = (onsets.iter().copied(), truth.iter().copied());
        let all = period_jaccard(o.clone(), t.clone(), first, last)?;
        let after = period_jaccard(o, t, first + span, last)?;
        let pct = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{:.2}", 100.0 * v));
        println!(
            "{name:14} | {} {} {} {} | {} {} {} {}",
            pct(all.lp),
            pct(all.py),
            pct(all.pd),
            pct(all.mean),
            pct(after.lp),
            pct(after.py),
            pct(after.pd),
            pct(after.mean)
        );
        if let Some(c) = cal {
            println!("    {c}");
        }
    }
    Ok(())
}
