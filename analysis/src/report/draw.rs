//! Drawing the figures' data with `plotters`, into a PNG (bytes) and an SVG
//! (text) in memory: no file is touched here.

use std::sync::Once;

use hybrot_algo::{Label, LabelRotation};
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::data::*;

/// DejaVu Sans (Bitstream Vera licence, `font/LICENSE-DejaVu.txt`), embedded so that
/// no font library or system font is needed.
static FONT: &[u8] = include_bytes!("font/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded font is known to parse (a test draws text with it).
        let _ = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT);
    });
}

/// A figure drawn twice: PNG and SVG.
#[derive(Debug, Clone)]
pub struct Rendered {
    pub png: Vec<u8>,
    pub svg: String,
}

type DrawResult = Result<(), String>;

/// Something that can draw itself on any plotters backend.
pub trait Draw {
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult;
}

pub(super) fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Draws `figure` to a PNG and an SVG.
pub fn render(figure: &impl Draw) -> Result<Rendered, String> {
    register_font();
    let (w, h) = figure.size();
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        figure.draw(&root)?;
        root.present().map_err(err)?;
    }
    let mut png = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut png, w, h);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.set_compression(png::Compression::Best);
        encoder.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
        let mut writer = encoder.write_header().map_err(err)?;
        writer.write_image_data(&rgb).map_err(err)?;
    }
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        figure.draw(&root)?;
        root.present().map_err(err)?;
    }
    Ok(Rendered { png, svg })
}

/// The thesis's colours: LP blue, PY red, PD green (figure 3.3).
pub fn neuron_colour(neuron: &str) -> RGBColor {
    match Label::from_name(neuron) {
        Some(Label::Lp) => RGBColor(31, 90, 200),
        Some(Label::Py) => RGBColor(214, 39, 40),
        Some(Label::Pd) => RGBColor(30, 150, 40),
        Some(Label::Noise) | None => RGBColor(110, 110, 110),
    }
}

const TRACE_GREY: RGBColor = RGBColor(120, 120, 120);
const SERIES: [RGBColor; 4] = [
    RGBColor(31, 90, 200),
    RGBColor(230, 120, 0),
    RGBColor(30, 150, 40),
    RGBColor(160, 40, 160),
];

pub(super) fn font(size: u32) -> TextStyle<'static> {
    (FAMILY, size).into_font().color(&BLACK)
}

pub(super) fn title_area<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    subtitle: &str,
) -> Result<DrawingArea<DB, Shift>, String> {
    let (top, rest) = root.split_vertically(if subtitle.is_empty() { 34 } else { 54 });
    top.draw_text(title, &font(20), (12, 6)).map_err(err)?;
    if !subtitle.is_empty() {
        top.draw_text(subtitle, &font(13).color(&RGBColor(60, 60, 60)), (12, 32))
            .map_err(err)?;
    }
    Ok(rest)
}

/// How one chart of the report sits in its area and labels its axes. Everything
/// else about the frame is the same for every chart (see [`framed_chart`]), so a
/// figure states only what makes its chart differ.
struct ChartFrame<'t> {
    /// Caption and its font size. `None` is kept apart from an empty caption:
    /// plotters still lays out and draws an empty one (an empty SVG text element).
    caption: Option<(&'t str, u32)>,
    /// Margins in pixels: top, bottom, left, right.
    margins: [u32; 4],
    /// Height of the x labels' area and width of the y labels' area, in pixels.
    label_areas: (u32, u32),
    x_desc: &'t str,
    y_desc: &'t str,
    /// Font size of the tick labels; the axis descriptions are one point larger.
    label_size: u32,
}

/// A chart on x and y axes, as [`framed_chart`] returns it.
type Chart2d<'a, DB, X, Y> = ChartContext<'a, DB, Cartesian2d<X, Y>>;

/// Builds a chart and draws its mesh the one way the report does it (light grid,
/// ticks as [`fmt_tick`], the embedded font), so the figures cannot drift apart.
fn framed_chart<'a, DB, X, Y>(
    area: &'a DrawingArea<DB, Shift>,
    frame: &ChartFrame,
    x: X,
    y: Y,
) -> Result<Chart2d<'a, DB, X::CoordDescType, Y::CoordDescType>, String>
where
    DB: DrawingBackend,
    X: AsRangedCoord<Value = f64>,
    Y: AsRangedCoord<Value = f64>,
    X::CoordDescType: ValueFormatter<f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let [top, bottom, left, right] = frame.margins;
    let mut builder = ChartBuilder::on(area);
    builder
        .margin_top(top)
        .margin_bottom(bottom)
        .margin_left(left)
        .margin_right(right)
        .x_label_area_size(frame.label_areas.0)
        .y_label_area_size(frame.label_areas.1);
    if let Some((caption, size)) = frame.caption {
        builder.caption(caption, font(size));
    }
    let mut chart = builder.build_cartesian_2d(x, y).map_err(err)?;
    chart
        .configure_mesh()
        .light_line_style(RGBColor(235, 235, 235))
        .x_desc(frame.x_desc)
        .y_desc(frame.y_desc)
        .x_label_formatter(&|v| fmt_tick(*v))
        .y_label_formatter(&|v| fmt_tick(*v))
        .label_style(font(frame.label_size))
        .axis_desc_style(font(frame.label_size + 1))
        .draw()
        .map_err(err)?;
    Ok(chart)
}

/// Draws the series' legend boxed the same way in every figure: top right, on a
/// translucent white so the lines under it stay visible.
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    font_size: u32,
) -> DrawResult {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(150, 150, 150))
        .label_font(font(font_size))
        .draw()
        .map_err(err)
}

/// Figures 3.3 / 3.5: each channel, coloured by the classifier's label, with the
/// FSM's onsets and the ground-truth bursts.
pub struct TraceFigure<'a> {
    pub data: &'a TraceData,
    pub title: String,
}

impl Draw for TraceFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 80 + 260 * self.data.channels.len().max(1) as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let d = self.data;
        let mut parts = Vec::new();
        if d.has_labels {
            parts.push("trace colour: the classifier's label (grey: noise)");
        }
        parts.push("vertical lines: FSM burst onsets");
        if d.has_truth {
            parts.push("light bands: ground-truth bursts");
        }
        let area = title_area(root, &self.title, &parts.join("; "))?;
        // The colour key, top right of the header.
        let (w, _) = root.dim_in_pixel();
        for (k, n) in Label::NEURONS.map(Label::name).iter().enumerate() {
            let x = w as i32 - 230 + 70 * k as i32;
            let c = neuron_colour(n);
            root.draw(&Rectangle::new([(x, 14), (x + 22, 26)], c.filled()))
                .map_err(err)?;
            root.draw_text(n, &font(15).color(&c), (x + 27, 11))
                .map_err(err)?;
        }
        let panels = area.split_evenly((d.channels.len().max(1), 1));
        for (i, (panel, ch)) in panels.iter().zip(&d.channels).enumerate() {
            let (y0, y1) = padded_range(ch.range);
            let frame = ChartFrame {
                caption: Some((&ch.name, 15)),
                margins: [18, 0, 10, 20],
                label_areas: (36, 70),
                x_desc: "time (s of samples)",
                y_desc: "V",
                label_size: 12,
            };
            let mut chart = framed_chart(panel, &frame, d.from_s..d.to_s, y0..y1)?;
            chart
                .draw_series(d.truth.iter().map(|b| {
                    Rectangle::new(
                        [(b.from_s, y0), (b.to_s, y1)],
                        neuron_colour(&b.neuron).mix(0.13).filled(),
                    )
                }))
                .map_err(err)?;
            for (neuron, points) in &ch.pieces {
                let colour = neuron.as_deref().map_or(TRACE_GREY, neuron_colour);
                chart
                    .draw_series(LineSeries::new(
                        points.iter().copied(),
                        colour.stroke_width(1),
                    ))
                    .map_err(err)?;
            }
            for (neuron, t) in &d.onsets {
                let c = neuron_colour(neuron);
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(*t, y0), (*t, y1)],
                        c.stroke_width(2),
                    )))
                    .map_err(err)?;
                if i == 0 {
                    chart
                        .draw_series(std::iter::once(
                            EmptyElement::at((*t, y1))
                                + Text::new(neuron.clone(), (3, 1), font(12).color(&c)),
                        ))
                        .map_err(err)?;
                }
            }
        }
        Ok(())
    }
}

fn padded_range((lo, hi): (f64, f64)) -> (f64, f64) {
    if !lo.is_finite() || !hi.is_finite() {
        return (-1.0, 1.0);
    }
    if hi - lo <= f64::EPSILON * hi.abs().max(1.0) {
        return (lo - 1.0, hi + 1.0);
    }
    let pad = (hi - lo) * 0.08;
    (lo - pad, hi + pad)
}

/// An axis tick: as few digits as it needs ("0.1", "10", "1000"), never "-0".
pub fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    let prec = if a >= 100.0 {
        0
    } else if a >= 1.0 {
        2
    } else {
        4
    };
    let mut t = format!("{v:.prec$}");
    if t.contains('.') {
        t = t.trim_end_matches('0').trim_end_matches('.').to_string();
    }
    if t == "-0" {
        t = "0".into();
    }
    t
}

fn fmt_value(v: f64) -> String {
    let a = v.abs();
    if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 10.0 {
        format!("{v:.1}")
    } else if a >= 0.1 {
        format!("{v:.2}")
    } else {
        format!("{v:.3}")
    }
}

/// Draws one log-binned histogram with vertical marker lines; `caption` is the
/// text and its font size.
fn log_histogram<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: (&str, u32),
    h: &Histogram,
    unit: &str,
    colour: RGBColor,
    markers: &[(String, f64, RGBColor)],
    legend: bool,
) -> DrawResult {
    let (Some(&lo), Some(&hi)) = (h.edges.first(), h.edges.last()) else {
        return Ok(());
    };
    let top = (h.max_count().max(1) as f64) * 1.15;
    let frame = ChartFrame {
        caption: Some(caption),
        margins: [10; 4],
        label_areas: (34, 44),
        x_desc: unit,
        y_desc: "count",
        label_size: 11,
    };
    let mut chart = framed_chart(area, &frame, (lo..hi).log_scale(), 0.0..top)?;
    chart
        .draw_series(
            h.counts
                .iter()
                .enumerate()
                .filter(|(_, c)| **c > 0)
                .map(|(i, c)| {
                    Rectangle::new(
                        [(h.edges[i], 0.0), (h.edges[i + 1], *c as f64)],
                        colour.mix(0.75).filled(),
                    )
                }),
        )
        .map_err(err)?;
    for (label, x, c) in markers {
        let x = x.clamp(lo, hi);
        let c = *c;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(x, 0.0), (x, top)],
                c.stroke_width(2),
            )))
            .map_err(err)?
            .label(label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2)));
    }
    if legend && !markers.is_empty() {
        draw_legend(&mut chart, 11)?;
    }
    Ok(())
}

const P50: RGBColor = RGBColor(0, 0, 0);
const P99: RGBColor = RGBColor(230, 120, 0);
const BUDGET: RGBColor = RGBColor(200, 0, 0);

/// Latency per hop: one log-binned histogram each.
pub struct HopsFigure<'a> {
    pub hops: &'a [HopHistogram],
    pub title: String,
}

const HOP_COLUMNS: usize = 4;

impl Draw for HopsFigure<'_> {
    fn size(&self) -> (u32, u32) {
        let rows = self.hops.len().div_ceil(HOP_COLUMNS).max(1) as u32;
        (1400, 60 + 250 * rows)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let area = title_area(
            root,
            &self.title,
            "log-spaced bins, 10 a decade; black: p50, orange: p99 (nearest rank, as hybrot latency)",
        )?;
        let rows = self.hops.len().div_ceil(HOP_COLUMNS).max(1);
        let panels = area.split_evenly((rows, HOP_COLUMNS));
        for (panel, hop) in panels.iter().zip(self.hops) {
            let outside = hop.histogram.below + hop.histogram.above;
            let caption = format!(
                "{}: n={}{}, p50 {}, p99 {} µs",
                hop.name,
                hop.count,
                if outside > 0 {
                    format!(" ({outside} ≤ 0)")
                } else {
                    String::new()
                },
                fmt_value(hop.p50),
                fmt_value(hop.p99)
            );
            log_histogram(
                panel,
                (&caption, 13),
                &hop.histogram,
                "µs",
                RGBColor(70, 110, 180),
                &[
                    (format!("p50 {} µs", fmt_value(hop.p50)), hop.p50, P50),
                    (format!("p99 {} µs", fmt_value(hop.p99)), hop.p99, P99),
                ],
                false,
            )?;
        }
        Ok(())
    }
}

/// Figure 3.11: the reaction time against the budget.
pub struct ReactionFigure<'a> {
    pub data: &'a ReactionHistogram,
    pub title: String,
}

impl Draw for ReactionFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1000, 520)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let r = self.data;
        let subtitle = format!(
            "burst onset acquired → output written; n = {}, p50 {} ms, p99 {} ms, max {} ms; {} over the {} ms budget",
            r.count,
            fmt_value(r.p50),
            fmt_value(r.p99),
            fmt_value(r.max),
            r.over_budget,
            fmt_value(r.budget_ms)
        );
        let area = title_area(root, &self.title, &subtitle)?;
        log_histogram(
            &area,
            ("", 13),
            &r.histogram,
            "reaction time (ms)",
            RGBColor(70, 110, 180),
            &[
                (format!("p50 {} ms", fmt_value(r.p50)), r.p50, P50),
                (format!("p99 {} ms", fmt_value(r.p99)), r.p99, P99),
                (
                    format!("budget {} ms", fmt_value(r.budget_ms)),
                    r.budget_ms,
                    BUDGET,
                ),
            ],
            true,
        )
    }
}

/// Figures 3.8 / 3.9: intervals against the period with their fitted lines.
pub struct ScatterFigure<'a> {
    pub panels: Vec<(&'a IntervalScatter, Option<f64>)>,
    pub title: String,
    pub subtitle: String,
}

impl Draw for ScatterFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (460 * self.panels.len().max(1) as u32, 500)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let area = title_area(root, &self.title, &self.subtitle)?;
        let cells = area.split_evenly((1, self.panels.len().max(1)));
        for (cell, (s, r2)) in cells.iter().zip(&self.panels) {
            let r2_text = r2.map_or("R² -".to_string(), |r| format!("R² = {r:.3}"));
            let title = format!(
                "{}{}: {r2_text}",
                s.name,
                if s.estimated { " (est.)" } else { "" }
            );
            let fit = s.fit.as_ref().map_or("no fit".to_string(), |f| {
                format!(
                    "fit y = {:.3}·x {} {:.3} s; {} cycles",
                    f.slope,
                    if f.intercept < 0.0 { '−' } else { '+' },
                    f.intercept.abs(),
                    s.points.len()
                )
            });
            let (head, body) = cell.split_vertically(48);
            let (hw, _) = head.dim_in_pixel();
            let centre = |text: &str, size: u32| {
                let est = (text.chars().count() as f64 * f64::from(size) * 0.55) as i32;
                ((hw as i32 - est) / 2).max(4)
            };
            head.draw_text(&title, &font(16), (centre(&title, 16), 6))
                .map_err(err)?;
            head.draw_text(
                &fit,
                &font(12).color(&RGBColor(60, 60, 60)),
                (centre(&fit, 12), 28),
            )
            .map_err(err)?;
            let (x0, x1) = x_range(&s.points);
            let (y0, y1) = y_range(&s.points);
            let frame = ChartFrame {
                caption: None,
                margins: [4, 12, 12, 12],
                label_areas: (40, 60),
                x_desc: "period (s)",
                y_desc: "interval (s)",
                label_size: 11,
            };
            let mut chart = framed_chart(&body, &frame, x0..x1, y0..y1)?;
            let colour = if s.invariant {
                RGBColor(31, 90, 200)
            } else {
                RGBColor(90, 90, 90)
            };
            if let Some(f) = &s.fit {
                let line = [x0, x1].map(|x| (x, f.intercept + f.slope * x));
                chart
                    .draw_series(LineSeries::new(line, BUDGET.stroke_width(2)))
                    .map_err(err)?;
            }
            chart
                .draw_series(
                    s.points
                        .iter()
                        .map(|&p| Circle::new(p, 4, colour.mix(0.75).filled())),
                )
                .map_err(err)?;
        }
        Ok(())
    }
}

/// The frame of a panel over the run's time (joints, oscillators, the walk): one
/// look for all of them, so their time axes line up when read side by side.
fn time_frame<'t>(caption: &'t str, y_desc: &'t str) -> ChartFrame<'t> {
    ChartFrame {
        caption: Some((caption, 15)),
        margins: [10, 0, 10, 20],
        label_areas: (36, 60),
        x_desc: "time since sample 0 (s)",
        y_desc,
        label_size: 12,
    }
}

/// Joint angles (or oscillators) over time, one panel per controller.
pub struct SeriesFigure<'a> {
    pub panels: &'a [JointSeries],
    pub title: String,
    pub subtitle: String,
    pub y_desc: String,
}

impl Draw for SeriesFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 60 + 300 * self.panels.len().max(1) as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let area = title_area(root, &self.title, &self.subtitle)?;
        let cells = area.split_evenly((self.panels.len().max(1), 1));
        for (cell, p) in cells.iter().zip(self.panels) {
            let all = p.series.iter().flat_map(|s| s.1.iter());
            let (x0, x1) = x_range(all.clone());
            // Room on the right for the key.
            let x1 = x1 + (x1 - x0) * 0.1;
            let (y0, y1) = y_range(all);
            let mut caption = match LabelRotation::from_name(&p.rotation) {
                Some(LabelRotation::None) => {
                    "controller on the real labels (rotation none)".to_string()
                }
                _ => format!("comparison controller, labels rotated {}", p.rotation),
            };
            caption += &match p.calibrated_at_s {
                Some(t) => format!("; calibrated from {t:.1} s"),
                None => "; not calibrated in this recording".to_string(),
            };
            let mut chart =
                framed_chart(cell, &time_frame(&caption, &self.y_desc), x0..x1, y0..y1)?;
            if let Some(t) = p.calibrated_at_s {
                chart
                    .draw_series(DashedLineSeries::new(
                        [(t, y0), (t, y1)],
                        6,
                        5,
                        BLACK.stroke_width(2),
                    ))
                    .map_err(err)?
                    .label("calibrated")
                    .legend(|(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2))
                    });
            }
            for (k, (name, points)) in p.series.iter().enumerate() {
                let c = SERIES[k % SERIES.len()];
                // A series equal to an earlier one (knees with equal phases) is
                // dashed over it, so both stay visible.
                let same = p.series[..k].iter().find(|(_, q)| q == points);
                let label = match same {
                    Some((first, _)) => format!("{name} (= {first})"),
                    None => name.clone(),
                };
                let anno = if same.is_some() {
                    chart
                        .draw_series(DashedLineSeries::new(
                            points.iter().copied(),
                            8,
                            8,
                            c.stroke_width(2),
                        ))
                        .map_err(err)?
                } else {
                    chart
                        .draw_series(LineSeries::new(points.iter().copied(), c.stroke_width(2)))
                        .map_err(err)?
                };
                anno.label(label).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3))
                });
            }
            draw_legend(&mut chart, 12)?;
        }
        Ok(())
    }
}

/// `/robot/state`: distance walked and hip angle over time, one line per robot.
pub struct RobotFigure<'a> {
    pub data: &'a RobotSeries,
    pub title: String,
    pub subtitle: String,
}

impl Draw for RobotFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 660)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let area = title_area(root, &self.title, &self.subtitle)?;
        let cells = area.split_evenly((2, 1));
        let fall_deg = 45.0;
        let all_t = self
            .data
            .hip_angle
            .iter()
            .chain(&self.data.distance)
            .flat_map(|s| s.1.iter());
        let (x0, x1) = x_range(all_t);
        let x1 = x1 + (x1 - x0) * 0.12;
        // (caption, y axis, lines, whether it is the angle panel)
        type Panel<'b> = (&'b str, &'b str, &'b [(String, Vec<(f64, f64)>)], bool);
        let panels: [Panel; 2] = [
            (
                "distance walked since the last respawn",
                "distance (m)",
                &self.data.distance[..],
                false,
            ),
            (
                "hip body angle to the vertical (dashed: the fall angle, ±45°)",
                "hip angle (°)",
                &self.data.hip_angle[..],
                true,
            ),
        ];
        for (cell, (caption, y_desc, series, is_angle)) in cells.iter().zip(panels) {
            let (mut y0, mut y1) = y_range(series.iter().flat_map(|s| s.1.iter()));
            if is_angle {
                (y0, y1) = (y0.min(-fall_deg - 5.0), y1.max(fall_deg + 5.0));
            }
            let mut chart = framed_chart(cell, &time_frame(caption, y_desc), x0..x1, y0..y1)?;
            if is_angle {
                for y in [-fall_deg, fall_deg] {
                    chart
                        .draw_series(DashedLineSeries::new(
                            [(x0, y), (x1, y)],
                            6,
                            5,
                            BLACK.stroke_width(1),
                        ))
                        .map_err(err)?;
                }
            }
            for (k, (name, points)) in series.iter().enumerate() {
                let c = SERIES[k % SERIES.len()];
                let falls = self
                    .data
                    .falls
                    .iter()
                    .find(|(n, _)| n == name)
                    .map_or(0, |f| f.1);
                let label = if points.is_empty() {
                    format!("{name} (not reported)")
                } else {
                    format!("{name}, {falls} falls")
                };
                chart
                    .draw_series(LineSeries::new(points.iter().copied(), c.stroke_width(2)))
                    .map_err(err)?
                    .label(label)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3))
                    });
            }
            draw_legend(&mut chart, 12)?;
        }
        Ok(())
    }
}
