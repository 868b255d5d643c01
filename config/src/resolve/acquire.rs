//! `[acquire]`: the card (synthetic, pyloric model, square, Comedi) and the
//! acquisition process's own keys.

use super::*;
use hybrot_algo::codes::CodeConversion;

impl Cx<'_> {
    pub(super) fn acquire(
        &self,
        a: &raw::Acquire,
        rp: &raw::Pipeline,
        p: &Pipeline,
    ) -> Res<Acquire> {
        let card = self.card(a, rp, p)?;
        // A block holds a fixed number of values: wider blocks, fewer samples.
        let most = block_samples_for(p.channels.len());
        let expectation = if most < MAX_BLOCK_SAMPLES {
            format!(
                "an integer in 1..={most} (a block carries {MAX_BLOCK_VALUES} values, \
                 {most} samples of {} channels)",
                p.channels.len()
            )
        } else {
            format!("an integer in 1..={most}")
        };
        let block_max_samples = self.int(
            &a.block_max_samples,
            "acquire.block_max_samples",
            most as i128,
            1..=most as i128,
            &expectation,
        )? as usize;
        let ring_capacity = self.int(
            &a.ring_capacity,
            "acquire.ring_capacity",
            65_536,
            1024..=U32_MAX,
            "an integer in 1024..=4294967295 (samples)",
        )? as usize;
        let publisher_wait = self.choice(
            &a.publisher_wait,
            "acquire.publisher_wait",
            PublisherWait::Park,
            &[("park", PublisherWait::Park), ("spin", PublisherWait::Spin)],
        )?;
        let spin_us = self.num(
            &a.spin_us,
            "acquire.spin_us",
            20.0,
            "a number >= 0 (microseconds)",
            |x| x >= 0.0,
        )?;
        let spin_ns = (spin_us * 1000.0).round() as u64;
        let period_ns = p.sample_period_ns();
        if spin_ns >= period_ns {
            return Err(self.err(
                later(&[span_of(&a.spin_us), span_of(&rp.sample_rate_hz)]),
                "acquire.spin_us",
                format!(
                    "expected a spin time shorter than the sample period ({} µs at \
                     pipeline.sample_rate_hz = {}), found {}",
                    show(period_ns as f64 / 1000.0),
                    show(p.sample_rate_hz),
                    show(spin_us)
                ),
            ));
        }
        let publish_every = self.int(
            &a.publish_every,
            "acquire.publish_every",
            1,
            1..=64,
            "an integer in 1..=64 (samples per published block)",
        )? as usize;
        if publish_every > block_max_samples {
            return Err(self.err(
                later(&[span_of(&a.publish_every), span_of(&a.block_max_samples)]),
                "acquire.publish_every",
                format!(
                    "expected at most acquire.block_max_samples ({block_max_samples}), \
                     found {publish_every}"
                ),
            ));
        }
        let publish = self.choice(
            &a.publish,
            "acquire.publish",
            PublishMode::EveryBlock,
            &[
                ("every-block", PublishMode::EveryBlock),
                ("on-demand", PublishMode::OnDemand),
            ],
        )?;
        let fifo_priority = self.int(
            &a.realtime.fifo_priority,
            "acquire.realtime.fifo_priority",
            0,
            0..=99,
            "an integer in 0..=99 (0 = no real-time priority)",
        )?;
        let realtime = Realtime {
            fifo_priority: (fifo_priority > 0).then_some(fifo_priority as u8),
            cpu: self.cpu(&a.realtime.cpu, "acquire.realtime.cpu")?,
            lock_memory: a.realtime.lock_memory.unwrap_or(false),
        };
        let publisher_cpu = self.cpu(&a.publisher_cpu, "acquire.publisher_cpu")?;
        let converter_bits = self.int(
            &a.converter_bits,
            "acquire.converter_bits",
            16,
            8..=24,
            "an integer in 8..=24 (bits of the simulated cards' converter)",
        )? as u32;
        let converter_range_v = self.num(
            &a.converter_range_v,
            "acquire.converter_range_v",
            10.0,
            "a number in (0, 1000] (volts: the converter reads -range..+range)",
            |x| x > 0.0 && x <= 1000.0,
        )?;
        let virtual_converter =
            CodeConversion::linear_bits(converter_bits, -converter_range_v, converter_range_v)
                .map_err(|e| {
                    self.err(
                        later(&[span_of(&a.converter_bits), span_of(&a.converter_range_v)]),
                        "acquire.converter_range_v",
                        e.to_string(),
                    )
                })?;
        Ok(Acquire {
            card,
            block_max_samples,
            ring_capacity,
            publisher_wait,
            spin_ns,
            publish_every,
            publish,
            realtime,
            publisher_cpu,
            virtual_converter,
        })
    }

    /// `acquire.card`, in either form, and the card's own settings.
    pub(super) fn card(
        &self,
        a: &raw::Acquire,
        rp: &raw::Pipeline,
        p: &Pipeline,
    ) -> Res<CardSettings> {
        const KINDS: &[(&str, Kind)] = &[
            ("synthetic", Kind::Synthetic),
            ("pyloric-model", Kind::Model),
            ("square", Kind::Square),
            ("comedi", Kind::Comedi),
        ];
        #[derive(Clone, Copy, PartialEq, Eq)]
        enum Kind {
            Synthetic,
            Model,
            Square,
            Comedi,
        }
        let name = |kind: Kind| match kind {
            Kind::Synthetic => "synthetic",
            Kind::Model => "pyloric-model",
            Kind::Square => "square",
            Kind::Comedi => "comedi",
        };
        let no_table = raw::CardTable::default();
        // `selector` is the key the user chose the card with, for messages.
        let (selector, kind, table) = match &a.card {
            None => ("acquire.card", Kind::Synthetic, &no_table),
            Some(card) => match card.get_ref() {
                raw::Card::Name(n) => {
                    let written = Some(Spanned::new(card.span(), n.clone()));
                    let kind = self.choice(&written, "acquire.card", Kind::Synthetic, KINDS)?;
                    ("acquire.card", kind, &no_table)
                }
                raw::Card::Table(t) => {
                    if t.kind.is_none() {
                        return Err(self.err(
                            Some(card.span()),
                            "acquire.card.kind",
                            "expected kind = \"synthetic\", \"pyloric-model\", \"square\" or \
                             \"comedi\" in [acquire.card], found no kind key",
                        ));
                    }
                    let kind = self.choice(&t.kind, "acquire.card.kind", Kind::Synthetic, KINDS)?;
                    ("acquire.card.kind", kind, &**t)
                }
            },
        };
        let selected = name(kind);
        if kind != Kind::Synthetic {
            self.unused_section(
                &a.synthetic,
                "acquire.synthetic",
                selector,
                "synthetic",
                selected,
            )?;
        }
        if kind != Kind::Model {
            self.unused_section(
                &a.model,
                "acquire.model",
                selector,
                "pyloric-model",
                selected,
            )?;
        }
        if kind != Kind::Square {
            self.unused_section(&a.square, "acquire.square", selector, "square", selected)?;
        }
        if kind != Kind::Comedi {
            self.comedi_keys_unused(table, selected)?;
        }
        Ok(match kind {
            Kind::Synthetic => CardSettings::Synthetic(self.synthetic(span_of(&a.card), rp, p)?),
            Kind::Model => {
                CardSettings::PyloricModel(Box::new(self.model(span_of(&a.card), rp, p)?))
            }
            Kind::Square => CardSettings::Square(self.square(rp, p)?),
            Kind::Comedi => CardSettings::Comedi(self.comedi(table, rp, p)?),
        })
    }

    /// A comedi key in an `[acquire.card]` table of another kind: an error at
    /// the first such key in the file.
    pub(super) fn comedi_keys_unused(&self, t: &raw::CardTable, selected: &str) -> Res<()> {
        let keys = [
            ("device", span_of(&t.device)),
            ("library", span_of(&t.library)),
            ("timing", span_of(&t.timing)),
            ("inputs", span_of(&t.inputs)),
            ("output_range", span_of(&t.output_range)),
            ("output_aref", span_of(&t.output_aref)),
        ];
        let first = keys
            .into_iter()
            .filter_map(|(key, span)| span.map(|s| (key, s)))
            .min_by_key(|(_, s)| s.start);
        match first {
            None => Ok(()),
            Some((key, span)) => Err(self.err(
                Some(span),
                &format!("acquire.card.{key}"),
                format!(
                    "allowed only with kind = \"comedi\", but acquire.card.kind is \
                     \"{selected}\"; expected no {key} key (remove it or set kind = \"comedi\")"
                ),
            )),
        }
    }

    pub(super) fn comedi(
        &self,
        t: &raw::CardTable,
        rp: &raw::Pipeline,
        p: &Pipeline,
    ) -> Res<ComediSettings> {
        let device = match &t.device {
            None => PathBuf::from("/dev/comedi0"),
            Some(d) if d.get_ref().trim().is_empty() => {
                return Err(self.expected(d, "acquire.card.device", "a non-empty device path"))
            }
            Some(d) => PathBuf::from(d.get_ref()),
        };
        let library = match &t.library {
            None => None,
            Some(l) if l.get_ref().trim().is_empty() => {
                return Err(self.expected(
                    l,
                    "acquire.card.library",
                    "a non-empty library path (or no library key: the default comedilib)",
                ))
            }
            Some(l) => Some(self.relative_to_file(l.get_ref())),
        };
        let timing = self.choice(
            &t.timing,
            "acquire.card.timing",
            ComediTiming::Hardware,
            &[
                ("hardware", ComediTiming::Hardware),
                ("software", ComediTiming::Software),
            ],
        )?;
        let output_range = self.int(
            &t.output_range,
            "acquire.card.output_range",
            0,
            0..=255,
            "a range index in 0..=255",
        )? as u32;
        let output_aref = self.choice(
            &t.output_aref,
            "acquire.card.output_aref",
            AnalogReference::Ground,
            AREFS,
        )?;
        let n = p.channels.len();
        let inputs = match &t.inputs {
            None => (0..n)
                .map(|i| ComediInput {
                    channel: i as u32,
                    range: 0,
                    aref: AnalogReference::Ground,
                })
                .collect(),
            Some(list) => {
                let items = list.get_ref();
                if items.len() != n {
                    return Err(self.err(
                        later(&[Some(list.span()), span_of(&rp.channels)]),
                        "acquire.card.inputs",
                        format!(
                            "expected one [[acquire.card.inputs]] entry per pipeline.channels \
                             entry ({n}), found {}",
                            plural(items.len(), "entry", "entries")
                        ),
                    ));
                }
                let mut inputs = Vec::with_capacity(n);
                for (i, item) in items.iter().enumerate() {
                    let input = item.get_ref();
                    let k = |name: &str| format!("acquire.card.inputs[{i}].{name}");
                    inputs.push(ComediInput {
                        channel: self.int(
                            &input.channel,
                            &k("channel"),
                            i as i128,
                            0..=65_535,
                            "a channel number in 0..=65535",
                        )? as u32,
                        range: self.int(
                            &input.range,
                            &k("range"),
                            0,
                            0..=255,
                            "a range index in 0..=255",
                        )? as u32,
                        aref: self.choice(
                            &input.aref,
                            &k("aref"),
                            AnalogReference::Ground,
                            AREFS,
                        )?,
                    });
                }
                inputs
            }
        };
        Ok(ComediSettings {
            device,
            library,
            timing,
            inputs,
            output_range,
            output_aref,
        })
    }

    /// `[acquire.synthetic]`: the card's wiring here, every other key
    /// [`SyntheticParams`]' (its defaults and its `validate`).
    pub(super) fn synthetic(
        &self,
        fallback: Option<Range<usize>>,
        rp: &raw::Pipeline,
        p: &Pipeline,
    ) -> Res<SyntheticSettings> {
        let mut section = Section::find(self.text, &["acquire", "synthetic"]);
        let card: raw::SyntheticCard = section
            .split_off(raw::SyntheticCard::KEYS)
            .parse()
            .map_err(|e| self.toml(&e))?;
        let mut generator: SyntheticParams = section.parse().map_err(|e| self.toml(&e))?;
        generator.sample_rate_hz = p.sample_rate_hz;
        generator.validate().map_err(|e| {
            self.refused(
                &section,
                e,
                "the synthetic preparation",
                later(&[section.span.clone(), fallback]),
                &[Elsewhere::at(
                    "sample_rate_hz",
                    "pipeline.sample_rate_hz",
                    span_of(&rp.sample_rate_hz),
                )],
            )
        })?;
        Ok(SyntheticSettings {
            generator,
            injection_channel: self.output(
                &card.injection_channel,
                "acquire.synthetic.injection_channel",
            )?,
            publish_truth: card.publish_truth.unwrap_or(true),
        })
    }

    /// `[acquire.model]`: the card's circuit and wiring here, every other key
    /// [`PreparationParams`]' (its defaults and its `validate`).
    pub(super) fn model(
        &self,
        fallback: Option<Range<usize>>,
        rp: &raw::Pipeline,
        p: &Pipeline,
    ) -> Res<PyloricModelSettings> {
        let mut section = Section::find(self.text, &["acquire", "model"]);
        let card: raw::ModelCard = section
            .split_off(raw::ModelCard::KEYS)
            .parse()
            .map_err(|e| self.toml(&e))?;
        let mut model: PreparationParams = section.parse().map_err(|e| self.toml(&e))?;
        model.sample_rate_hz = p.sample_rate_hz;
        let (circuit, circuit_source) = self.circuit(&card)?;
        model.circuit = circuit;
        model.channel_signals = self.channel_signals(&card, p)?;
        model.validate().map_err(|e| {
            let rate = span_of(&rp.sample_rate_hz);
            self.refused(
                &section,
                e,
                "the pyloric model",
                later(&[section.span.clone(), fallback]),
                &[
                    Elsewhere::at("sample_rate_hz", "pipeline.sample_rate_hz", rate.clone()),
                    Elsewhere::at("mains_hz", "pipeline.sample_rate_hz", rate),
                ],
            )
        })?;
        Ok(PyloricModelSettings {
            model,
            circuit_source,
            injection_channel: self
                .output(&card.injection_channel, "acquire.model.injection_channel")?,
            publish_truth: card.publish_truth.unwrap_or(true),
        })
    }

    /// `[acquire.model] channel_signals`: what each card channel carries, one per
    /// pipeline channel; absent, the nerve and PD's membrane on the first two.
    pub(super) fn channel_signals(
        &self,
        m: &raw::ModelCard,
        p: &Pipeline,
    ) -> Res<Vec<ChannelSignal>> {
        let key = "acquire.model.channel_signals";
        let Some(list) = m.channel_signals.as_ref() else {
            return Ok(default_channel_signals());
        };
        let n = p.channels.len();
        let items = list.get_ref();
        if items.len() != n {
            return Err(self.err(
                Some(list.span()),
                key,
                format!(
                    "expected one signal per pipeline.channels entry ({n}), found {}",
                    items.len()
                ),
            ));
        }
        let mut signals = Vec::with_capacity(n);
        for item in items {
            let Some(s) = ChannelSignal::ALL
                .into_iter()
                .find(|s| s.name() == item.get_ref().as_str())
            else {
                return Err(self.expected(
                    item,
                    key,
                    "\"lvn\", \"pdn\", \"pd-intracellular\" or \"unused\"",
                ));
            };
            signals.push(s);
        }
        Ok(signals)
    }

    /// The model's circuit: from `parameter_file` (and `row`), from the
    /// `[acquire.model.conductances]` table, or the embedded default.
    pub(super) fn circuit(&self, m: &raw::ModelCard) -> Res<(CircuitParameters, CircuitSource)> {
        if let (Some(f), Some(t)) = (&m.parameter_file, &m.conductances) {
            let (key, span) = if t.span().start > f.span().start {
                ("acquire.model.conductances", t.span())
            } else {
                ("acquire.model.parameter_file", f.span())
            };
            return Err(self.err(
                Some(span),
                key,
                "expected either parameter_file (with row) or an [acquire.model.conductances] \
                 table, found both",
            ));
        }
        if let (Some(r), None) = (&m.row, &m.parameter_file) {
            return Err(self.err(
                Some(r.span()),
                "acquire.model.row",
                "expected a parameter_file to take the row from, found a row and no \
                 parameter_file",
            ));
        }
        if let Some(f) = &m.parameter_file {
            return self.circuit_from_file(f, &m.row);
        }
        if let Some(t) = &m.conductances {
            return self.circuit_from_table(t);
        }
        Ok((CircuitParameters::default(), CircuitSource::Default))
    }

    /// A data row of a file in the published CSV format: a header line of 31
    /// column names, then one parameter set per line.
    pub(super) fn circuit_from_file(
        &self,
        f: &Spanned<String>,
        row: &Field<Int>,
    ) -> Res<(CircuitParameters, CircuitSource)> {
        let key = "acquire.model.parameter_file";
        let written = f.get_ref();
        if written.trim().is_empty() {
            return Err(self.expected(f, key, "a non-empty path"));
        }
        let path = self.relative_to_file(written);
        let text = std::fs::read_to_string(&path).map_err(|e| {
            self.err(
                Some(f.span()),
                key,
                format!(
                    "expected a readable parameter file, found \"{written}\" ({}: {e})",
                    path.display()
                ),
            )
        })?;
        let mut lines = text.lines();
        let header = lines.next().unwrap_or("");
        let fields: Vec<&str> = header.split(',').collect();
        if fields.len() != 31 || fields[0].trim().parse::<f64>().is_ok() {
            let shown: String = header.chars().take(60).collect();
            return Err(self.err(
                Some(f.span()),
                key,
                format!(
                    "expected the published CSV format (a header line of 31 column names, \
                     then one parameter set of 31 numbers per line), found {} line 1: `{shown}`",
                    path.display()
                ),
            ));
        }
        let mut rows: Vec<&str> = lines.collect();
        while rows.last().is_some_and(|l| l.trim().is_empty()) {
            rows.pop();
        }
        let r = self.int(
            row,
            "acquire.model.row",
            0,
            0..=U32_MAX,
            "a row index (a non-negative integer)",
        )? as usize;
        // An error about the row points at `row`, or at the file when no row is written.
        let (row_key, row_span) = match row {
            Some(v) => ("acquire.model.row", Some(v.span())),
            None => (key, Some(f.span())),
        };
        let Some(line) = rows.get(r) else {
            return Err(self.err(
                row_span,
                row_key,
                format!(
                    "expected a row below {} ({} has {}), found row {r}",
                    rows.len(),
                    path.display(),
                    plural(rows.len(), "parameter set", "parameter sets")
                ),
            ));
        };
        let circuit = CircuitParameters::from_csv_line(line).map_err(|e| {
            self.err(
                row_span,
                row_key,
                format!(
                    "expected a valid parameter set, found {} line {} (row {r}): {e}",
                    path.display(),
                    r + 2
                ),
            )
        })?;
        Ok((circuit, CircuitSource::File { path, row: r }))
    }

    /// `[acquire.model.conductances]`: a list left out is the embedded default's.
    pub(super) fn circuit_from_table(
        &self,
        t: &Spanned<raw::Conductances>,
    ) -> Res<(CircuitParameters, CircuitSource)> {
        let default = CircuitParameters::default();
        let c = t.get_ref();
        let mut values = Vec::with_capacity(31);
        let neurons = [("ab_pd", &c.ab_pd), ("lp", &c.lp), ("py", &c.py)];
        for (n, (name, field)) in neurons.into_iter().enumerate() {
            let key = format!("acquire.model.conductances.{name}");
            let Some(list) = field else {
                values.extend(default.conductances[n]);
                continue;
            };
            let items = list.get_ref();
            if items.len() != CURRENTS.len() {
                return Err(self.err(
                    Some(list.span()),
                    &key,
                    format!(
                        "expected 8 maximal conductances of {} (mS/cm²: {}), found {}",
                        NEURON_NAMES[n],
                        CURRENTS.join(", "),
                        plural(items.len(), "number", "numbers")
                    ),
                ));
            }
            for (i, item) in items.iter().enumerate() {
                let g = item.get_ref().0;
                if !(g.is_finite() && (0.0..=2000.0).contains(&g)) {
                    return Err(self.expected(
                        item,
                        &format!("{key}[{i}]"),
                        &format!("a conductance in [0, 2000] (mS/cm², {})", CURRENTS[i]),
                    ));
                }
                values.push(g);
            }
        }
        let key = "acquire.model.conductances.synapses_ln_ms";
        match &c.synapses_ln_ms {
            None => values.extend(default.synapses_ln_ms),
            Some(list) => {
                let items = list.get_ref();
                if items.len() != SYNAPSES.len() {
                    return Err(self.err(
                        Some(list.span()),
                        key,
                        format!(
                            "expected 7 synaptic conductances as natural logs of mS ({}), \
                             found {}",
                            SYNAPSES.join(", "),
                            plural(items.len(), "number", "numbers")
                        ),
                    ));
                }
                for (i, item) in items.iter().enumerate() {
                    let s = item.get_ref().0;
                    if !(s.is_finite() && s <= 0.0) {
                        return Err(self.expected(
                            item,
                            &format!("{key}[{i}]"),
                            &format!(
                                "the natural log of a conductance in mS, at most 0 ({})",
                                SYNAPSES[i]
                            ),
                        ));
                    }
                    values.push(s);
                }
            }
        }
        let circuit = CircuitParameters::from_columns(&values).map_err(|e| {
            self.err(
                Some(t.span()),
                "acquire.model.conductances",
                format!("expected a valid circuit, found: {e}"),
            )
        })?;
        Ok((circuit, CircuitSource::Table))
    }

    /// `[acquire.square]`: the card's wiring here, the wave [`SquareParams`]'.
    pub(super) fn square(&self, rp: &raw::Pipeline, p: &Pipeline) -> Res<SquareSettings> {
        let mut section = Section::find(self.text, &["acquire", "square"]);
        let s: raw::SquareCard = section
            .split_off(raw::SquareCard::KEYS)
            .parse()
            .map_err(|e| self.toml(&e))?;
        let wave: SquareParams = section.parse().map_err(|e| self.toml(&e))?;
        wave.validate(p.sample_rate_hz).map_err(|e| {
            self.refused(
                &section,
                e,
                "the square wave",
                section.span.clone(),
                &[Elsewhere::at(
                    "frequency_hz",
                    "pipeline.sample_rate_hz",
                    span_of(&rp.sample_rate_hz),
                )],
            )
        })?;
        let output_channel = self.output(&s.output_channel, "acquire.square.output_channel")?;
        let key = "acquire.square.wired_input";
        if let Some(v) = &s.wired_input {
            if v.get_ref().0 == 0 {
                return Err(self.expected(
                    v,
                    key,
                    "an input other than 0 (input 0 carries the square wave)",
                ));
            }
        }
        let wired_input = self.channel(&s.wired_input, key, 1, &rp.channels, p.channels.len())?;
        Ok(SquareSettings {
            wave,
            output_channel,
            wired_input,
        })
    }
}
