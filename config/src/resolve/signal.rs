//! `[window]`, `[classify]` (the threshold classifier, the spike sorter's
//! electrode roles) and `[fsm]`: the signal path's stages.

use super::*;

impl Cx<'_> {
    pub(super) fn window(
        &self,
        w: &raw::Window,
        rp: &raw::Pipeline,
        p: &Pipeline,
    ) -> Res<WindowStage> {
        let calibration_s = self.num(
            &w.calibration_s,
            "window.calibration_s",
            5.0,
            "a number >= 0 (seconds)",
            |x| x >= 0.0,
        )?;
        let samples = (calibration_s * p.sample_rate_hz).round();
        // 2^53: beyond that the sample count is no longer exact (and it is
        // millennia of calibration anyway).
        if !(1.0..=9_007_199_254_740_992.0).contains(&samples) {
            return Err(self.err(
                later(&[span_of(&w.calibration_s), span_of(&rp.sample_rate_hz)]),
                "window.calibration_s",
                format!(
                    "expected a duration of at least one sample (1 / pipeline.sample_rate_hz = \
                     {} s), found {}",
                    show(1.0 / p.sample_rate_hz),
                    show(calibration_s)
                ),
            ));
        }
        // The window travels in one IPC payload: the live pipeline's limit,
        // below the algorithm's own.
        let window_samples = self.int(
            &w.window_samples,
            "window.window_samples",
            200,
            0..=MAX_WINDOW_SAMPLES as i128,
            &format!("an integer of at most {MAX_WINDOW_SAMPLES} (the window payload's size)"),
        )? as usize;
        let hop_samples = self.int(
            &w.hop_samples,
            "window.hop_samples",
            100,
            0..=U32_MAX,
            "a whole number of samples",
        )? as usize;
        let window_channel = self.channel(
            &w.window_channel,
            "window.window_channel",
            0,
            &rp.channels,
            p.channels.len(),
        )?;
        let front_end = FrontEndSettings {
            sample_rate_hz: p.sample_rate_hz,
            channels: p.channels.len(),
            calibration_samples: samples as u64,
            window_samples,
            hop_samples,
            window_channel,
        };
        front_end.validate().map_err(|e| {
            let elsewhere = [
                Elsewhere::at(
                    "window_samples",
                    "window.window_samples",
                    span_of(&w.window_samples),
                ),
                Elsewhere::at("hop_samples", "window.hop_samples", span_of(&w.hop_samples)),
                Elsewhere::at(
                    "calibration_samples",
                    "window.calibration_s",
                    span_of(&w.calibration_s),
                ),
                Elsewhere::at(
                    "window_channel",
                    "window.window_channel",
                    span_of(&w.window_channel),
                ),
            ];
            self.refused(
                &Section::absent_named("window"),
                e,
                "the window stage",
                None,
                &elsewhere,
            )
        })?;
        Ok(WindowStage {
            front_end,
            wait: self.wait(&w.wait, "window.wait")?,
            cpu: self.cpu(&w.cpu, "window.cpu")?,
        })
    }

    pub(super) fn classify(
        &self,
        c: &raw::Classify,
        rp: &raw::Pipeline,
        p: &Pipeline,
    ) -> Res<Classify> {
        let method = match &c.method {
            None => Method::Threshold,
            Some(m) => match m.get_ref().as_str() {
                "threshold" => Method::Threshold,
                name => {
                    let Some(kind) = ModelKind::from_name(name) else {
                        return Err(self.expected(
                            m,
                            "classify.method",
                            "\"threshold\", \"kmeans\", \"mlp\" or \"spikes\"",
                        ));
                    };
                    let Some(model) = &c.model else {
                        return Err(self.err(
                            Some(m.span()),
                            "classify.model",
                            format!(
                                "method \"{name}\" needs a model file: expected classify.model = \"PATH\" \
                                 (made by `hybrot train --classifier {name}`)"
                            ),
                        ));
                    };
                    let path = self.relative_to_file(model.get_ref());
                    if !path.is_file() {
                        return Err(self.err(
                            Some(model.span()),
                            "classify.model",
                            format!(
                                "expected an existing model file, found \"{}\" (looked for {})",
                                model.get_ref(),
                                path.display()
                            ),
                        ));
                    }
                    Method::Model(ModelMethod { kind, path })
                }
            },
        };
        let n = p.channels.len();
        // A one-electrode pipeline has no threshold classifier to offer: fine for a
        // trained sorter, and for offline analysis (where the command line picks the
        // classifier); asking for the threshold classifier later is an error there.
        let one_electrode = n < 2 && c.threshold.is_none();
        let threshold = if one_electrode
            && (matches!(method, Method::Model(_)) || self.purpose == Purpose::Analysis)
        {
            None
        } else {
            Some(self.threshold(c, rp, n, p.sample_rate_hz)?)
        };
        let electrode_roles = self.electrode_roles(c, threshold.as_ref(), n)?;
        Ok(Classify {
            method,
            threshold,
            electrode_roles,
            wait: self.wait(&c.wait, "classify.wait")?,
            cpu: self.cpu(&c.cpu, "classify.cpu")?,
        })
    }

    /// `[classify.spikes] roles`, one per channel; by default the threshold
    /// classifier's extracellular channel is an lvn and its intracellular channel
    /// PD's membrane (the thesis's setup), other channels unused.
    pub(super) fn electrode_roles(
        &self,
        c: &raw::Classify,
        threshold: Option<&ThresholdMethod>,
        n: usize,
    ) -> Res<Vec<ElectrodeRole>> {
        let key = "classify.spikes.roles";
        let expectation = "\"lvn\", \"pdn\", \"pyn\", \"pd-intracellular\" or \"unused\"";
        let Some(list) = c.spikes.as_ref().and_then(|s| s.get_ref().roles.as_ref()) else {
            let mut roles = vec![ElectrodeRole::Unused; n];
            match threshold {
                Some(t) => {
                    roles[t.extracellular_channel] = ElectrodeRole::Lvn;
                    roles[t.intracellular_channel] = ElectrodeRole::PdIntracellular;
                }
                None => {
                    if let Some(r) = roles.first_mut() {
                        *r = ElectrodeRole::Lvn;
                    }
                }
            }
            return Ok(roles);
        };
        let items = list.get_ref();
        if items.len() != n {
            return Err(self.err(
                Some(list.span()),
                key,
                format!(
                    "expected one role per pipeline.channels entry ({n}), found {}",
                    items.len()
                ),
            ));
        }
        let mut roles = Vec::with_capacity(n);
        for item in items {
            let Some(r) = ElectrodeRole::from_name(item.get_ref()) else {
                return Err(self.expected(item, key, expectation));
            };
            roles.push(r);
        }
        if !roles.contains(&ElectrodeRole::Lvn) {
            return Err(self.err(
                Some(list.span()),
                key,
                "expected at least one \"lvn\" channel (the nerve whose units are sorted)",
            ));
        }
        Ok(roles)
    }

    pub(super) fn threshold(
        &self,
        c: &raw::Classify,
        rp: &raw::Pipeline,
        n: usize,
        rate_hz: f64,
    ) -> Res<ThresholdMethod> {
        let default = raw::Threshold::default();
        let t = c.threshold.as_ref().map_or(&default, |t| t.get_ref());
        let k = |name: &str| format!("classify.threshold.{name}");
        let threshold_lp = self.level(&t.threshold_lp, &k("threshold_lp"))?;
        let lp_resistance = self.int(
            &t.lp_resistance_samples,
            &k("lp_resistance_samples"),
            i128::from(ThresholdParams::default().lp_resistance),
            0..=U32_MAX,
            "a whole number of samples",
        )? as u32;
        let threshold_pd = self.level(&t.threshold_pd, &k("threshold_pd"))?;
        let calibration_s = self.num(
            &t.calibration_s,
            "classify.threshold.calibration_s",
            10.0,
            "a number of seconds in 1..=600",
            |x| (1.0..=600.0).contains(&x),
        )?;
        // 1..=600 s at any valid sample rate is a usize.
        let calibration_samples = (calibration_s * rate_hz).round().max(2.0) as usize;
        let extracellular_channel = self.channel(
            &t.extracellular_channel,
            "classify.threshold.extracellular_channel",
            0,
            &rp.channels,
            n,
        )?;
        let intracellular_channel = self.channel(
            &t.intracellular_channel,
            "classify.threshold.intracellular_channel",
            1,
            &rp.channels,
            n,
        )?;
        if extracellular_channel == intracellular_channel {
            return Err(self.err(
                later(&[
                    span_of(&t.extracellular_channel),
                    span_of(&t.intracellular_channel),
                ]),
                "classify.threshold.intracellular_channel",
                format!(
                    "expected a channel different from classify.threshold.extracellular_channel, \
                     found both = {intracellular_channel}"
                ),
            ));
        }
        let calibration = CalibrationSettings {
            threshold_lp,
            threshold_pd,
            lp_resistance,
            span_samples: calibration_samples,
            sample_rate_hz: rate_hz,
        };
        calibration.validate().map_err(|e| {
            let written = [
                ("threshold_lp", "threshold_lp", span_of(&t.threshold_lp)),
                ("threshold_pd", "threshold_pd", span_of(&t.threshold_pd)),
                (
                    "lp_resistance",
                    "lp_resistance_samples",
                    span_of(&t.lp_resistance_samples),
                ),
                ("span_samples", "calibration_s", span_of(&t.calibration_s)),
            ];
            let keys: Vec<String> = written.iter().map(|(_, key, _)| k(key)).collect();
            let elsewhere: Vec<Elsewhere<'_>> = written
                .iter()
                .zip(&keys)
                .map(|((param, _, span), key)| Elsewhere::at(param, key, span.clone()))
                .collect();
            self.refused(
                &Section::absent_named("classify.threshold"),
                e,
                "the threshold calibration",
                span_of(&c.threshold),
                &elsewhere,
            )
        })?;
        Ok(ThresholdMethod {
            calibration,
            extracellular_channel,
            intracellular_channel,
        })
    }

    /// `[fsm]`: the stage's `wait` and `cpu` here, the rest [`FsmParams`](crate::FsmParams)'.
    pub(super) fn fsm(&self) -> Res<Fsm> {
        let mut section = Section::find(self.text, &["fsm"]);
        let stage: raw::FsmStage = section
            .split_off(raw::FsmStage::KEYS)
            .parse()
            .map_err(|e| self.toml(&e))?;
        Ok(Fsm {
            params: section.parse().map_err(|e| self.toml(&e))?,
            wait: self.wait(&stage.wait, "fsm.wait")?,
            cpu: self.cpu(&stage.cpu, "fsm.cpu")?,
        })
    }
}
