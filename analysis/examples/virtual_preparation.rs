//! The virtual preparation's validation figures (docs/virtual-preparation.md):
//! rhythm and invariants over several seeds, and the period against a constant
//! current into PD, drawn to a PNG. Pure model code, no recording.
//!
//! `cargo run --release -p hybrot-analysis --example virtual_preparation -- \
//!     [--seconds 300] [--seeds 5] [--png docs/img/virtual-preparation-current.png]`

use std::path::PathBuf;

use hybrot_algo::invariants::{cycles_in_order, cycles_of_bursts, interval_r2, BurstSpan};
use hybrot_algo::Label;
use hybrot_analysis::report::draw::{render, Draw};
use hybrot_preparation::pyloric_model::{PreparationParams, VirtualPreparation};
use hybrot_preparation::TruthRecord;
use plotters::coord::Shift;
use plotters::prelude::*;

const RATE: f64 = 10_000.0;

/// A current, the period's quartiles if PD bursts, and the PD bursts counted.
type CurvePoint = (f32, Option<(f64, f64, f64)>, usize);

fn bursts(params: PreparationParams, seconds: f64, current_na: f32) -> Vec<BurstSpan> {
    // The defaults validate (a unit test of the model says so).
    let Ok(mut prep) = VirtualPreparation::new(params) else {
        return Vec::new();
    };
    let mut out = [0.0f32; 2];
    let mut b = Vec::new();
    for _ in 0..(seconds * RATE) as u64 {
        prep.next_sample(current_na, &mut out, &mut |t| {
            if let TruthRecord::Burst {
                neuron,
                onset_sample,
                offset_sample,
            } = t
            {
                b.push(BurstSpan {
                    label: neuron,
                    onset: onset_sample,
                    offset: Some(offset_sample),
                });
            }
        });
    }
    b
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let m = v.iter().sum::<f64>() / v.len().max(1) as f64;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len().max(2) - 1) as f64;
    (m, var.sqrt())
}

fn rhythm_row(seed: u64, seconds: f64) -> String {
    let b = bursts(
        PreparationParams {
            seed,
            ..PreparationParams::default()
        },
        seconds,
        0.0,
    );
    let onsets: Vec<(Label, u64)> = b.iter().map(|b| (b.label, b.onset)).collect();
    let (in_order, spans) = cycles_in_order(&onsets);
    let (cycles, _) = cycles_of_bursts(b, RATE);
    let period: Vec<f64> = cycles.iter().map(|c| c.period()).collect();
    let (m, sd) = mean_sd(&period);
    let r2 = interval_r2(&cycles);
    let f = |x: Option<f64>| x.map_or("-".into(), |v| format!("{v:.3}"));
    format!(
        "| {seed} | {} | {in_order} / {spans} ({:.1} %) | {m:.3} ± {sd:.3} | {} | {} | {} | {} | {} |",
        cycles.len(),
        100.0 * in_order as f64 / spans.max(1) as f64,
        f(r2.lp_on_pd_on),
        f(r2.py_on_pd_on),
        f(r2.lp_off_pd_on),
        f(r2.lp_burst),
        f(r2.pd_burst)
    )
}

/// Median and interquartile range: one skipped burst doubles a period, and near
/// silence the mean says little.
fn quartiles(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    (at(0.25), at(0.5), at(0.75))
}

/// PD onset-to-onset periods after a 10 s settling time.
fn dc_point(current_na: f32) -> CurvePoint {
    let b = bursts(PreparationParams::default(), 70.0, current_na);
    let mut pd: Vec<u64> = b
        .iter()
        .filter(|b| b.label == Label::Pd && b.onset as f64 / RATE >= 10.0)
        .map(|b| b.onset)
        .collect();
    pd.sort_unstable();
    let periods: Vec<f64> = pd.windows(2).map(|w| (w[1] - w[0]) as f64 / RATE).collect();
    let stats = (periods.len() >= 2).then(|| quartiles(periods));
    (current_na, stats, pd.len())
}

struct CurveFigure {
    points: Vec<CurvePoint>,
}

impl Draw for CurveFigure {
    fn size(&self) -> (u32, u32) {
        (900, 560)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
        let x_min = self
            .points
            .iter()
            .map(|p| f64::from(p.0))
            .fold(f64::MAX, f64::min);
        let x_max = self
            .points
            .iter()
            .map(|p| f64::from(p.0))
            .fold(f64::MIN, f64::max);
        let y_max = self
            .points
            .iter()
            .filter_map(|p| p.1.map(|(_, _, q3)| q3))
            .fold(0.0, f64::max)
            .min(3.0);
        let mut chart = ChartBuilder::on(root)
            .caption(
                "Virtual preparation: PD period against a constant current into AB/PD",
                ("sans-serif", 20),
            )
            .margin(16)
            .x_label_area_size(48)
            .y_label_area_size(64)
            .build_cartesian_2d(x_min - 0.005..x_max + 0.005, 0.0..y_max * 1.15)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("current into AB/PD (nA; negative hyperpolarises)")
            .y_desc("PD period (s): median, quartiles over 60 s")
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .draw()
            .map_err(e)?;
        let green = RGBColor(30, 150, 40);
        let bursting: Vec<(f64, f64, f64, f64)> = self
            .points
            .iter()
            .filter_map(|p| {
                p.1.map(|(q1, m, q3)| (f64::from(p.0), q1, m, q3.min(y_max * 1.1)))
            })
            .collect();
        chart
            .draw_series(LineSeries::new(
                bursting.iter().map(|&(x, _, m, _)| (x, m)),
                &green,
            ))
            .map_err(e)?;
        chart
            .draw_series(bursting.iter().map(|&(x, q1, _, q3)| {
                PathElement::new(vec![(x, q1), (x, q3)], green.stroke_width(2))
            }))
            .map_err(e)?;
        chart
            .draw_series(
                bursting
                    .iter()
                    .map(|&(x, _, m, _)| Circle::new((x, m), 4, green.filled())),
            )
            .map_err(e)?;
        let silent: Vec<f64> = self
            .points
            .iter()
            .filter(|p| p.1.is_none())
            .map(|p| f64::from(p.0))
            .collect();
        chart
            .draw_series(
                silent.iter().map(|&x| {
                    Cross::new((x, y_max * 0.08), 6, RGBColor(200, 30, 30).stroke_width(2))
                }),
            )
            .map_err(e)?
            .label("PD silent (fewer than 3 bursts)")
            .legend(|(x, y)| Cross::new((x, y), 5, RGBColor(200, 30, 30).stroke_width(2)));
        chart
            .configure_series_labels()
            .background_style(WHITE)
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        Ok(())
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut seconds = 300.0;
    let mut seeds = 5u64;
    let mut png = PathBuf::from("docs/img/virtual-preparation-current.png");
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let v = args.next().unwrap_or_default();
        match a.as_str() {
            "--seconds" => seconds = v.parse()?,
            "--seeds" => seeds = v.parse()?,
            "--png" => png = v.into(),
            other => {
                return Err(format!("unknown argument {other} (--seconds, --seeds, --png)").into())
            }
        }
    }
    println!("| seed | cycles | in LP → PY → PD order | period (s) | LP-on→PD-on | PY-on→PD-on | LP-off→PD-on | LP burst | PD burst |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let rows: Vec<String> = std::thread::scope(|s| {
        let handles: Vec<_> = (1..=seeds)
            .map(|seed| s.spawn(move || rhythm_row(seed, seconds)))
            .collect();
        handles.into_iter().filter_map(|h| h.join().ok()).collect()
    });
    for r in rows {
        println!("{r}");
    }
    let currents: [f32; 14] = [
        0.1, 0.05, 0.02, 0.01, 0.0, -0.002, -0.004, -0.006, -0.008, -0.01, -0.012, -0.014, -0.016,
        -0.02,
    ];
    let points: Vec<_> = std::thread::scope(|s| {
        let handles: Vec<_> = currents
            .iter()
            .map(|&c| s.spawn(move || dc_point(c)))
            .collect();
        handles.into_iter().filter_map(|h| h.join().ok()).collect()
    });
    println!();
    println!("| current (nA) | PD bursts in 60 s | period (s): median | quartiles |");
    println!("|---|---|---|---|");
    for (c, stats, n) in &points {
        match stats {
            Some((q1, m, q3)) => println!("| {c} | {n} | {m:.3} | {q1:.3} – {q3:.3} |"),
            None => println!("| {c} | {n} | silent | |"),
        }
    }
    let figure = render(&CurveFigure { points })?;
    std::fs::write(&png, figure.png)?;
    println!("\nwrote {}", png.display());
    Ok(())
}
