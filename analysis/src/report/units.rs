//! The picture `hybrot train --classifier spikes` writes beside a model, for a
//! person to check the mapping as crabsort users do: each unit's waveforms, and
//! every unit's spikes over 10 s, coloured by the neuron the unit was mapped to.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::draw::{err, font, neuron_colour, title_area, Draw};

/// One unit's waveforms.
#[derive(Debug, Clone, PartialEq)]
pub struct UnitWaveforms {
    /// "u3 (ch 0 lvn)".
    pub name: String,
    /// "LP", "PY", "PD" or "noise".
    pub neuron: String,
    pub spikes: usize,
    /// Up to a few dozen snippets, in noise σ.
    pub examples: Vec<Vec<f32>>,
    /// Mean snippet.
    pub mean: Vec<f32>,
}

/// The whole picture.
#[derive(Debug, Clone, PartialEq)]
pub struct UnitsFigure {
    pub title: String,
    pub subtitle: String,
    pub units: Vec<UnitWaveforms>,
    /// Snippet sample period, ms.
    pub sample_ms: f64,
    /// Spikes (unit index, seconds) in [from_s, to_s].
    pub raster: Vec<(usize, f64)>,
    pub from_s: f64,
    pub to_s: f64,
}

const COLUMNS: usize = 5;

impl Draw for UnitsFigure {
    fn size(&self) -> (u32, u32) {
        let rows = self.units.len().div_ceil(COLUMNS).max(1) as u32;
        (
            1400,
            80 + 220 * rows + 60 + 26 * self.units.len().max(1) as u32 + 60,
        )
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let area = title_area(root, &self.title, &self.subtitle)?;
        let rows = self.units.len().div_ceil(COLUMNS).max(1);
        let (waves, raster) = area.split_vertically(220 * rows as u32);
        let panels = waves.split_evenly((rows, COLUMNS));
        for (panel, u) in panels.iter().zip(&self.units) {
            // Each unit on its own scale (a small unit is not a flat line beside LP).
            let (y0, y1) = u
                .examples
                .iter()
                .flatten()
                .chain(&u.mean)
                .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
            let (y0, y1) = if y0 < y1 {
                let pad = 0.05 * f64::from(y1 - y0);
                (f64::from(y0) - pad, f64::from(y1) + pad)
            } else {
                (-1.0, 1.0)
            };
            let colour = neuron_colour(&u.neuron);
            let len = u.mean.len().max(1);
            let t = |i: usize| i as f64 * self.sample_ms;
            let mut chart = ChartBuilder::on(panel)
                .margin(8)
                .x_label_area_size(28)
                .y_label_area_size(40)
                .caption(
                    format!("{} → {} ({} spikes)", u.name, u.neuron, u.spikes),
                    font(14).color(&colour),
                )
                .build_cartesian_2d(0.0..t(len - 1), y0..y1)
                .map_err(err)?;
            chart
                .configure_mesh()
                .light_line_style(RGBColor(235, 235, 235))
                .x_desc("ms")
                .y_desc("σ")
                .label_style(font(11))
                .draw()
                .map_err(err)?;
            let faint = colour.mix(0.15);
            for ex in &u.examples {
                chart
                    .draw_series(LineSeries::new(
                        ex.iter().enumerate().map(|(i, &v)| (t(i), f64::from(v))),
                        faint,
                    ))
                    .map_err(err)?;
            }
            chart
                .draw_series(LineSeries::new(
                    u.mean
                        .iter()
                        .enumerate()
                        .map(|(i, &v)| (t(i), f64::from(v))),
                    colour.stroke_width(2),
                ))
                .map_err(err)?;
        }
        let n = self.units.len().max(1);
        let mut chart = ChartBuilder::on(&raster)
            .margin(10)
            .x_label_area_size(34)
            .y_label_area_size(130)
            .caption(
                "spikes per unit, coloured by the neuron it was mapped to",
                font(15),
            )
            .build_cartesian_2d(self.from_s..self.to_s, -0.5..n as f64 - 0.5)
            .map_err(err)?;
        let names: Vec<String> = self.units.iter().map(|u| u.name.clone()).collect();
        chart
            .configure_mesh()
            .disable_y_mesh()
            .light_line_style(RGBColor(235, 235, 235))
            .x_desc("time (s)")
            .y_labels(n)
            .y_label_formatter(&|v| {
                let i = v.round();
                if (v - i).abs() < 1e-6 && i >= 0.0 {
                    names.get(i as usize).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .label_style(font(12))
            .draw()
            .map_err(err)?;
        for (k, u) in self.units.iter().enumerate() {
            let colour = neuron_colour(&u.neuron);
            chart
                .draw_series(self.raster.iter().filter(|(i, _)| *i == k).map(|&(_, s)| {
                    PathElement::new(
                        vec![(s, k as f64 - 0.38), (s, k as f64 + 0.38)],
                        colour.stroke_width(1),
                    )
                }))
                .map_err(err)?;
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::report::draw::render;

    #[test]
    fn draws_a_png() {
        let unit = |n: &str| UnitWaveforms {
            name: "u0 (ch 0 lvn)".into(),
            neuron: n.into(),
            spikes: 10,
            examples: vec![vec![0.0, 1.0, -0.5, 0.0]; 3],
            mean: vec![0.0, 1.0, -0.5, 0.0],
        };
        let f = UnitsFigure {
            title: "units".into(),
            subtitle: "test".into(),
            units: vec![unit("LP"), unit("noise")],
            sample_ms: 0.1,
            raster: vec![(0, 1.0), (1, 2.0)],
            from_s: 0.0,
            to_s: 10.0,
        };
        let r = render(&f).unwrap();
        assert!(r.png.starts_with(&[0x89, b'P', b'N', b'G']));
        assert!(r.svg.contains("spikes per unit"));
    }
}
