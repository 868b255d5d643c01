//! The spike sorter's confidence calibration figure (issue 20): per-neuron
//! confidence from `hybrot train` against the Jaccard index after the FSM that
//! the model achieved on the next seed, one colour and marker per neuron, with
//! the 0.80 line and the confidence floor. Reads the CSV that
//! scripts/confidence_calibration.sh writes.
//!
//! `cargo run --release -p hybrot-analysis --example confidence_calibration -- \
//!     --csv OUT/calibration.csv --floor 0.70 --png OUT/confidence-calibration.png \
//!     [--subtitle TEXT] [--good 0.80]`
//!
//! `--floor none` draws no floor line.

use std::path::PathBuf;

use hybrot_analysis::report::draw::{neuron_colour, render, Draw};
use plotters::coord::Shift;
use plotters::prelude::*;

const NEURONS: [&str; 3] = ["LP", "PY", "PD"];

/// One (bed, seed, neuron) row of calibration.csv.
#[derive(Debug, Clone)]
struct Point {
    neuron: String,
    confidence: Option<f64>,
    jaccard: Option<f64>,
}

/// Splits one CSV line (RFC 4180 quoting, no newlines inside fields).
fn split_csv(line: &str) -> Vec<String> {
    let mut fields = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            ('"', _) => quoted = !quoted,
            (',', false) => fields.push(std::mem::take(&mut cur)),
            _ => cur.push(c),
        }
    }
    fields.push(cur);
    fields
}

fn read_points(path: &PathBuf) -> Result<Vec<Point>, Box<dyn std::error::Error>> {
    let text =
        std::fs::read_to_string(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    let mut lines = text.lines();
    let header = split_csv(lines.next().ok_or("empty CSV")?);
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| format!("{}: no column {name}", path.display()))
    };
    let (n, c, j) = (
        col("neuron")?,
        col("confidence")?,
        col("jaccard_after_fsm")?,
    );
    let num = |f: Option<&String>| f.and_then(|s| s.trim().parse::<f64>().ok());
    Ok(lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f = split_csv(l);
            Point {
                neuron: f.get(n).cloned().unwrap_or_default(),
                confidence: num(f.get(c)),
                jaccard: num(f.get(j)),
            }
        })
        .collect())
}

struct Calibration {
    points: Vec<Point>,
    floor: Option<f64>,
    good: f64,
    subtitle: String,
}

/// The detail panel's window: where a calibrated sorter's confident points
/// crowd (confidence 0.7–1, Jaccard 0.5–1).
const DETAIL: ((f64, f64), (f64, f64)) = ((0.7, 1.02), (0.5, 1.015));
const GREY: RGBColor = RGBColor(90, 90, 90);
const TRIANGLE: [(i32, i32); 4] = [(0, -8), (-7, 5), (7, 5), (0, -8)];

/// Draws `$points` with a neuron's marker (LP circle, PY triangle, PD square:
/// told apart without the colours too): translucent fill, solid outline.
/// `$fill(at, style)` and `$line(at, style)` build the filled marker and its
/// outline around a point of any coordinate type.
macro_rules! scatter {
    ($chart:expr, $points:expr, $c:expr, $e:expr, $fill:expr, $line:expr) => {{
        let c: RGBColor = $c;
        $chart
            .draw_series($points.iter().map(|&at| $fill(at, c.mix(0.40).filled())))
            .map_err($e)?;
        $chart
            .draw_series($points.iter().map(|&at| $line(at, c.stroke_width(1))))
            .map_err($e)?;
    }};
}

/// Calls `$then!(args..., fill, line)` with the marker builders of neuron `$n`.
macro_rules! with_marker {
    ($n:expr, $then:ident ! ( $($args:expr),* )) => {
        match $n {
            "PY" => $then!(
                $($args),*,
                |at, st| EmptyElement::at(at) + Polygon::new(TRIANGLE.to_vec(), st),
                |at, st| EmptyElement::at(at) + PathElement::new(TRIANGLE.to_vec(), st)
            ),
            "PD" => $then!(
                $($args),*,
                |at, st| EmptyElement::at(at) + Rectangle::new([(-5, -5), (5, 5)], st),
                |at, st| EmptyElement::at(at) + Rectangle::new([(-5, -5), (5, 5)], st)
            ),
            _ => $then!(
                $($args),*,
                |at, st| Circle::new(at, 6, st),
                |at, st| Circle::new(at, 6, st)
            ),
        }
    };
}

/// Draws the key's marker (the filled one; `$line` is not needed) at `$at`
/// (pixels) on `$area`.
macro_rules! key_marker {
    ($area:expr, $at:expr, $c:expr, $e:expr, $fill:expr, $line:expr) => {{
        $area.draw(&$fill($at, $c.filled())).map_err($e)?;
    }};
}

impl Calibration {
    /// One scatter panel over `x` × `y`. `whole`: the panel of the whole range,
    /// which outlines the detail panel's window and counts piles only outside
    /// it.
    fn panel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        caption: &str,
        x: (f64, f64),
        y: (f64, f64),
        whole: bool,
    ) -> Result<(), String> {
        let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
        let mut chart = ChartBuilder::on(area)
            .caption(caption, ("sans-serif", 15).into_font().color(&GREY))
            .margin_left(10)
            .margin_right(22)
            .margin_top(6)
            .margin_bottom(8)
            .x_label_area_size(50)
            .y_label_area_size(if whole { 62 } else { 52 })
            .build_cartesian_2d(x.0..x.1, y.0..y.1)
            .map_err(e)?;
        let step = if whole { 0.1 } else { 0.05 };
        let ticks = |lo: f64, hi: f64| (((hi - lo) / step).floor() as usize) + 1;
        chart
            .configure_mesh()
            .x_labels(ticks(x.0, x.1))
            .y_labels(ticks(y.0, y.1))
            .max_light_lines(1)
            .light_line_style(RGBColor(242, 242, 242))
            .x_desc("confidence per neuron (hybrot train)")
            .y_desc(if whole {
                "Jaccard index after the FSM, next seed"
            } else {
                ""
            })
            .x_label_formatter(&|v| format!("{v:.2}"))
            .y_label_formatter(&|v| format!("{v:.2}"))
            .label_style(("sans-serif", 13))
            .axis_desc_style(("sans-serif", 15))
            .draw()
            .map_err(e)?;

        // Where a point breaks the promise: at or above the floor, below
        // `good` (light orange; empty when the floor holds).
        if let Some(f) = self.floor {
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(f.max(x.0), y.0), (x.1, self.good)],
                    RGBColor(230, 120, 0).mix(0.10).filled(),
                )))
                .map_err(e)?;
        }
        let line = RGBColor(60, 60, 60);
        chart
            .draw_series(DashedLineSeries::new(
                vec![(x.0, self.good), (x.1, self.good)],
                8,
                5,
                line.stroke_width(2),
            ))
            .map_err(e)?;
        chart
            .draw_series(std::iter::once(
                EmptyElement::at((x.0 + 0.42 * (x.1 - x.0), self.good))
                    + Text::new(
                        format!("Jaccard {:.2}", self.good),
                        (4, -19),
                        ("sans-serif", 14).into_font().color(&line),
                    ),
            ))
            .map_err(e)?;
        if whole {
            let ((x0, x1), (y0, y1)) = DETAIL;
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)],
                    4,
                    4,
                    RGBColor(150, 150, 150).stroke_width(1),
                ))
                .map_err(e)?;
        }
        if let Some(f) = self.floor.filter(|&f| f >= x.0 && f <= x.1) {
            let floor_colour = RGBColor(20, 20, 20);
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(f, y.0), (f, y.1)],
                    floor_colour.stroke_width(2),
                )))
                .map_err(e)?;
            // Low in the panel, where confident points are rare: right of the
            // line, in the (empty) orange band, where there is room; left of it
            // otherwise.
            let dx = if (x.1 - f) > 0.14 * (x.1 - x.0) {
                8
            } else {
                -88
            };
            chart
                .draw_series(std::iter::once(
                    EmptyElement::at((f, y.0 + 0.30 * (y.1 - y.0)))
                        + Text::new(
                            format!("floor {f:.2}"),
                            (dx, 0),
                            ("sans-serif", 15).into_font().color(&floor_colour),
                        ),
                ))
                .map_err(e)?;
        }

        let inside = |(px, py): (f64, f64)| px >= x.0 && px <= x.1 && py >= y.0 && py <= y.1;
        for n in NEURONS {
            let c = neuron_colour(n);
            let scored: Vec<(f64, f64)> = self
                .points
                .iter()
                .filter(|p| p.neuron == n)
                .filter_map(|p| Some((p.confidence?, p.jaccard?)))
                .filter(|&at| inside(at))
                .collect();
            with_marker!(n, scatter!(chart, scored, c, e));
            // A trained model whose evaluation failed: a cross at 0.
            let failed: Vec<f64> = self
                .points
                .iter()
                .filter(|p| p.neuron == n && p.jaccard.is_none())
                .filter_map(|p| p.confidence)
                .filter(|&px| inside((px, 0.0)))
                .collect();
            chart
                .draw_series(
                    failed
                        .iter()
                        .map(|&px| Cross::new((px, 0.0), 6, c.stroke_width(2))),
                )
                .map_err(e)?;
        }

        // Points that land on one another (markers within PILE pixels, any
        // neuron): how many are there, written next to the pile where the
        // label finds room. The whole panel leaves the detail window's piles
        // to the detail panel.
        const PILE: i32 = 6;
        let ((dx0, dx1), (dy0, dy1)) = DETAIL;
        let mut piles: Vec<Pile> = Vec::new();
        for p in &self.points {
            let Some(px) = p.confidence else { continue };
            let at = (px, p.jaccard.unwrap_or(0.0));
            let in_detail = at.0 >= dx0 && at.0 <= dx1 && at.1 >= dy0 && at.1 <= dy1;
            if !inside(at) || (whole && in_detail) {
                continue;
            }
            let q = chart.backend_coord(&at);
            match piles
                .iter_mut()
                .find(|(_, c, _)| (c.0 - q.0).abs() <= PILE && (c.1 - q.1).abs() <= PILE)
            {
                Some(pile) => pile.2 += 1,
                None => piles.push((at, q, 1)),
            }
        }
        piles.retain(|p| p.2 > 1);
        piles.sort_by_key(|p| std::cmp::Reverse(p.2));
        let (xr, yr) = chart.plotting_area().get_pixel_range();
        let mut taken: Vec<(i32, i32, i32, i32)> = Vec::new();
        let mut labels = Vec::new();
        for (at, q, k) in piles {
            let text = format!("×{k}");
            let (w, h) = (8 * text.chars().count() as i32 + 2, 14);
            let free = [(7, -19), (7, 5), (-7 - w, -19), (-7 - w, 5)]
                .into_iter()
                .map(|(ox, oy)| (ox, oy, (q.0 + ox, q.1 + oy, q.0 + ox + w, q.1 + oy + h)))
                .find(|&(_, _, r)| {
                    r.0 >= xr.start
                        && r.2 <= xr.end
                        && r.1 >= yr.start
                        && r.3 <= yr.end
                        && taken
                            .iter()
                            .all(|t| r.2 <= t.0 || r.0 >= t.2 || r.3 <= t.1 || r.1 >= t.3)
                });
            if let Some((ox, oy, r)) = free {
                taken.push(r);
                labels.push((at, text, (ox, oy)));
            }
        }
        chart
            .draw_series(labels.into_iter().map(|(at, text, off)| {
                EmptyElement::at(at)
                    + Text::new(text, off, ("sans-serif", 13).into_font().color(&GREY))
            }))
            .map_err(e)?;
        Ok(())
    }
}

impl Draw for Calibration {
    fn size(&self) -> (u32, u32) {
        (1400, 760)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
        let (head, body) = root.split_vertically(92);
        head.draw_text(
            "Spike sorter: per-neuron confidence against achieved accuracy",
            &("sans-serif", 21).into_font().color(&BLACK),
            (16, 8),
        )
        .map_err(e)?;
        let drawn = self
            .points
            .iter()
            .filter(|p| p.confidence.is_some())
            .count();
        let untrained = self.points.len() - drawn;
        let mut sub = format!(
            "{drawn} (model, neuron) points{}",
            if self.subtitle.is_empty() {
                String::new()
            } else {
                format!("; {}", self.subtitle)
            }
        );
        if untrained > 0 {
            sub.push_str(&format!("; {untrained} not drawn (training failed)"));
        }
        sub.push_str(&format!(
            "; {}; ×n: n points overlap there",
            self.floor.map_or_else(
                || "no confidence floor".to_string(),
                |f| format!(
                    "vertical line: the confidence floor {f:.2}, orange: where a point would break it (below {:.2})",
                    self.good
                )
            )
        ));
        head.draw_text(&sub, &("sans-serif", 14).into_font().color(&GREY), (16, 38))
            .map_err(e)?;
        // The key.
        for (k, n) in NEURONS.into_iter().enumerate() {
            let c = neuron_colour(n);
            let count = self
                .points
                .iter()
                .filter(|p| p.neuron == n && p.confidence.is_some())
                .count();
            let at = (22 + 130 * k as i32, 74);
            with_marker!(n, key_marker!(head, at, c, e));
            head.draw_text(
                &format!("{n} ({count})"),
                &("sans-serif", 15).into_font().color(&c),
                (at.0 + 12, at.1 - 8),
            )
            .map_err(e)?;
        }
        let unscored = self
            .points
            .iter()
            .filter(|p| p.confidence.is_some() && p.jaccard.is_none())
            .count();
        if unscored > 0 {
            let (x, y) = (22 + 130 * 3, 74);
            head.draw(&Cross::new((x, y), 6, GREY.stroke_width(2)))
                .map_err(e)?;
            head.draw_text(
                &format!("no score: evaluation failed, drawn at 0 ({unscored})"),
                &("sans-serif", 15).into_font().color(&GREY),
                (x + 12, y - 8),
            )
            .map_err(e)?;
        }
        let (left, right) = body.split_horizontally(760);
        self.panel(&left, "all points", (-0.02, 1.04), (-0.02, 1.04), true)?;
        let ((x0, x1), (y0, y1)) = DETAIL;
        self.panel(
            &right,
            &format!("detail: confidence ≥ {x0:.1}, Jaccard ≥ {y0:.1} (dashed box on the left)"),
            (x0, x1),
            (y0, y1),
            false,
        )?;
        Ok(())
    }
}

/// Points on one spot: one point's (confidence, Jaccard), its pixel, how many.
type Pile = ((f64, f64), (i32, i32), usize);

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut csv = None;
    let mut png = None;
    let mut floor = None;
    let mut good = 0.80;
    let mut subtitle = String::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let v = args.next().ok_or(format!("{a} needs a value"))?;
        match a.as_str() {
            "--csv" => csv = Some(PathBuf::from(v)),
            "--png" => png = Some(PathBuf::from(v)),
            "--floor" => floor = if v == "none" { None } else { Some(v.parse()?) },
            "--good" => good = v.parse()?,
            "--subtitle" => subtitle = v,
            other => {
                return Err(format!(
                    "unknown argument {other} (--csv, --floor, --png, --subtitle, --good)"
                )
                .into())
            }
        }
    }
    let csv = csv.ok_or("--csv OUT/calibration.csv is needed")?;
    let png = png.unwrap_or_else(|| csv.with_file_name("confidence-calibration.png"));
    let points = read_points(&csv)?;
    let figure = render(&Calibration {
        points,
        floor,
        good,
        subtitle,
    })?;
    std::fs::write(&png, figure.png)?;
    println!("wrote {}", png.display());
    Ok(())
}
