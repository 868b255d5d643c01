//! `[control]` (its policies and the robot it drives) and `[inject]` (the
//! output and its safety limits).

use super::*;

impl Cx<'_> {
    pub(super) fn control(
        &self,
        c: &raw::Control,
        rp: &raw::Pipeline,
        p: &Pipeline,
    ) -> Res<Control> {
        #[derive(Clone, Copy)]
        enum Kind {
            None,
            Burst,
            Pass,
            Rescue,
        }
        let kind = self.choice(
            &c.policy,
            "control.policy",
            Kind::None,
            &[
                ("none", Kind::None),
                ("burst-triggered", Kind::Burst),
                ("passthrough", Kind::Pass),
                ("robot-rescue", Kind::Rescue),
            ],
        )?;
        let selected = match kind {
            Kind::None => "none",
            Kind::Burst => "burst-triggered",
            Kind::Pass => "passthrough",
            Kind::Rescue => "robot-rescue",
        };
        if !matches!(kind, Kind::Burst) {
            self.unused_section(
                &c.burst_triggered,
                "control.burst_triggered",
                "control.policy",
                "burst-triggered",
                selected,
            )?;
        }
        if !matches!(kind, Kind::Pass) {
            self.unused_section(
                &c.passthrough,
                "control.passthrough",
                "control.policy",
                "passthrough",
                selected,
            )?;
        }
        if !matches!(kind, Kind::Rescue) {
            self.unused_section(
                &c.robot_rescue,
                "control.robot_rescue",
                "control.policy",
                "robot-rescue",
                selected,
            )?;
        }
        let robot = self.robot(&c.robot)?;
        let policy = match kind {
            Kind::None => Policy::None,
            Kind::Rescue => {
                if !robot.enabled {
                    return Err(self.err(
                        span_of(&c.policy),
                        "control.robot.enabled",
                        "control.policy = \"robot-rescue\" acts on the robot's hip angle, so \
                         it needs the robot: expected control.robot.enabled = true, found false",
                    ));
                }
                Policy::RobotRescue(self.robot_rescue(c)?)
            }
            Kind::Burst => Policy::BurstTriggered(self.burst_triggered(c)?),
            Kind::Pass => {
                let default = raw::Passthrough::default();
                let t = c.passthrough.as_ref().map_or(&default, |t| t.get_ref());
                Policy::Passthrough(Passthrough {
                    input_channel: self.channel(
                        &t.input_channel,
                        "control.passthrough.input_channel",
                        0,
                        &rp.channels,
                        p.channels.len(),
                    )?,
                })
            }
        };
        Ok(Control {
            policy,
            robot,
            heartbeat_ms: self.int(
                &c.heartbeat_ms,
                "control.heartbeat_ms",
                100,
                10..=10_000,
                "an integer in 10..=10000 (milliseconds)",
            )? as u64,
            wait: self.wait(&c.wait, "control.wait")?,
            cpu: self.cpu(&c.cpu, "control.cpu")?,
        })
    }

    /// `[control.burst_triggered]` as [`BurstTrigger`] (its `Default`, its
    /// `validate`): the file gives milliseconds.
    pub(super) fn burst_triggered(&self, c: &raw::Control) -> Res<BurstTrigger> {
        let default = raw::BurstTriggered::default();
        let b = c.burst_triggered.as_ref().map_or(&default, |b| b.get_ref());
        let k = |name: &str| format!("control.burst_triggered.{name}");
        let d = BurstTrigger::default();
        let any = |_: f64| true;
        let ms = |f: &Field<Num>, name: &str, default_ns: u64| -> Res<u64> {
            let ms = self.num(
                f,
                &k(name),
                default_ns as f64 / 1e6,
                "a number >= 0 (milliseconds)",
                |x| x >= 0.0,
            )?;
            Ok((ms * 1e6).round() as u64)
        };
        let trigger = BurstTrigger {
            neuron: self.named(
                &b.neuron,
                &k("neuron"),
                d.neuron,
                &Label::NEURONS,
                Label::name,
            )?,
            current_na: self.num32(
                &b.current_na,
                &k("current_na"),
                d.current_na,
                "a finite number (nA)",
                any,
            )?,
            duration_ns: ms(&b.duration_ms, "duration_ms", d.duration_ns)?,
            delay_ns: ms(&b.delay_ms, "delay_ms", d.delay_ns)?,
        };
        trigger.validate().map_err(|e| {
            let keys = [
                Elsewhere::at(
                    "neuron",
                    "control.burst_triggered.neuron",
                    span_of(&b.neuron),
                ),
                Elsewhere::at(
                    "current_na",
                    "control.burst_triggered.current_na",
                    span_of(&b.current_na),
                ),
                Elsewhere::at(
                    "duration_ns",
                    "control.burst_triggered.duration_ms",
                    span_of(&b.duration_ms),
                ),
            ];
            self.refused(
                &Section::absent_named("control.burst_triggered"),
                e,
                "the burst trigger",
                None,
                &keys,
            )
        })?;
        Ok(trigger)
    }

    /// `[control.robot_rescue]` as [`RescueParams`] (its `Default`, its
    /// `validate`): the file gives degrees and milliseconds.
    pub(super) fn robot_rescue(&self, c: &raw::Control) -> Res<RescueParams> {
        let default = raw::RobotRescue::default();
        let r = c.robot_rescue.as_ref().map_or(&default, |r| r.get_ref());
        let k = |name: &str| format!("control.robot_rescue.{name}");
        let d = RescueParams::default();
        let any = |_: f64| true;
        let ns = |ms: f64| (ms * 1e6).round().max(0.0) as u64;
        let params = RescueParams {
            threshold_rad: self
                .num(
                    &r.threshold_deg,
                    &k("threshold_deg"),
                    d.threshold_rad.to_degrees(),
                    "a number (degrees)",
                    any,
                )?
                .to_radians(),
            current_na: self.num32(
                &r.current_na,
                &k("current_na"),
                d.current_na,
                "a number (nA)",
                any,
            )?,
            duration_ns: ns(self.num(
                &r.duration_ms,
                &k("duration_ms"),
                d.duration_ns as f64 / 1e6,
                "a number (milliseconds)",
                any,
            )?),
            refractory_ns: ns(self.num(
                &r.refractory_ms,
                &k("refractory_ms"),
                d.refractory_ns as f64 / 1e6,
                "a number (milliseconds)",
                any,
            )?),
        };
        params.validate().map_err(|e| {
            let keys = [
                Elsewhere::at(
                    "threshold_rad",
                    "control.robot_rescue.threshold_deg",
                    span_of(&r.threshold_deg),
                ),
                Elsewhere::at(
                    "current_na",
                    "control.robot_rescue.current_na",
                    span_of(&r.current_na),
                ),
                Elsewhere::at(
                    "duration_ns",
                    "control.robot_rescue.duration_ms",
                    span_of(&r.duration_ms),
                ),
                Elsewhere::at(
                    "refractory_ns",
                    "control.robot_rescue.refractory_ms",
                    span_of(&r.refractory_ms),
                ),
            ];
            self.refused(
                &Section::absent_named("control.robot_rescue"),
                e,
                "the rescue trigger",
                None,
                &keys,
            )
        })?;
        Ok(params)
    }

    pub(super) fn robot(&self, r: &raw::Robot) -> Res<Robot> {
        let k = |name: &str| format!("control.robot.{name}");
        Ok(Robot {
            gait: self.gait(r)?,
            enabled: r.enabled.unwrap_or(true),
            rate_hz: self.num(
                &r.rate_hz,
                &k("rate_hz"),
                100.0,
                "a number in [1, 1000] (Hz)",
                |x| (1.0..=1000.0).contains(&x),
            )?,
            calibration_cycles: self.int(
                &r.calibration_cycles,
                &k("calibration_cycles"),
                10,
                1..=10_000,
                "an integer in 1..=10000 (cycles)",
            )? as u32,
            label_rotation: self.named(
                &r.label_rotation,
                &k("label_rotation"),
                LabelRotation::None,
                &LabelRotation::ALL,
                LabelRotation::name,
            )?,
        })
    }

    /// The genome keys as [`Gait`] (its kinematic seed the defaults, its
    /// `validate` the ranges); the file gives degrees.
    pub(super) fn gait(&self, r: &raw::Robot) -> Res<Gait> {
        let k = |name: &str| format!("control.robot.{name}");
        let seed = Gait::kinematic_seed();
        let any = |_: f64| true;
        let deg = |f: &Field<Num>, name: &str, default_rad: f64| -> Res<f64> {
            Ok(self
                .num(
                    f,
                    &k(name),
                    default_rad.to_degrees(),
                    "a number (degrees)",
                    any,
                )?
                .to_radians())
        };
        let gait = Gait {
            hip_frequency_hz: self.num(
                &r.hip_frequency_hz,
                &k("hip_frequency_hz"),
                seed.hip_frequency_hz,
                "a number (Hz)",
                any,
            )?,
            hip_amplitude_rad: deg(
                &r.hip_amplitude_deg,
                "hip_amplitude_deg",
                seed.hip_amplitude_rad,
            )?,
            knees_amplitude_rad: deg(
                &r.knees_amplitude_deg,
                "knees_amplitude_deg",
                seed.knees_amplitude_rad,
            )?,
            phase_knee1_rad: deg(&r.phase_knee1_deg, "phase_knee1_deg", seed.phase_knee1_rad)?,
            phase_knee2_rad: deg(&r.phase_knee2_deg, "phase_knee2_deg", seed.phase_knee2_rad)?,
        };
        gait.validate().map_err(|e| {
            let keys = [
                Elsewhere::at(
                    "hip_frequency_hz",
                    "control.robot.hip_frequency_hz",
                    span_of(&r.hip_frequency_hz),
                ),
                Elsewhere::at(
                    "hip_amplitude_rad",
                    "control.robot.hip_amplitude_deg",
                    span_of(&r.hip_amplitude_deg),
                ),
                Elsewhere::at(
                    "knees_amplitude_rad",
                    "control.robot.knees_amplitude_deg",
                    span_of(&r.knees_amplitude_deg),
                ),
                Elsewhere::at(
                    "phase_knee1_rad",
                    "control.robot.phase_knee1_deg",
                    span_of(&r.phase_knee1_deg),
                ),
                Elsewhere::at(
                    "phase_knee2_rad",
                    "control.robot.phase_knee2_deg",
                    span_of(&r.phase_knee2_deg),
                ),
            ];
            self.refused(
                &Section::absent_named("control.robot"),
                e,
                "the gait genome",
                None,
                &keys,
            )
        })?;
        Ok(gait)
    }

    pub(super) fn inject(&self, i: &raw::Inject, rc: &raw::Control, c: &Control) -> Res<Inject> {
        let positive = |x: f64| x > 0.0;
        let inject = Inject {
            output_channel: self.output(&i.output_channel, "inject.output_channel")?,
            amplifier_na_per_volt: self.num32(
                &i.amplifier_na_per_volt,
                "inject.amplifier_na_per_volt",
                10.0,
                "a number > 0 (nA per volt)",
                positive,
            )?,
            limits: self.safety_limits(i)?,
            wait: self.wait(&i.wait, "inject.wait")?,
            cpu: self.cpu(&i.cpu, "inject.cpu")?,
        };
        // Control sends a heartbeat at least every heartbeat_ms; a watchdog
        // that is not longer would cut off a healthy controller. Passthrough
        // streams every sample, so it needs no heartbeat margin.
        let passthrough = matches!(c.policy, Policy::Passthrough(_));
        if !passthrough && inject.limits.watchdog_ns <= c.heartbeat_ms.saturating_mul(1_000_000) {
            return Err(self.err(
                later(&[span_of(&i.watchdog_ms), span_of(&rc.heartbeat_ms)]),
                "inject.watchdog_ms",
                format!(
                    "expected more than control.heartbeat_ms = {} (the watchdog would trip \
                     between heartbeats), found {}",
                    c.heartbeat_ms,
                    show(inject.limits.watchdog_ns as f64 / 1e6)
                ),
            ));
        }
        Ok(inject)
    }

    /// `inject`'s limits as [`SafetyLimits`], whose `Default` and `validate` (the
    /// hard ceilings) are the only ones: the file gives milliseconds, the
    /// limits hold nanoseconds; the duty window is the limits' own.
    pub(super) fn safety_limits(&self, i: &raw::Inject) -> Res<SafetyLimits> {
        let d = SafetyLimits::default();
        let any = |_: f64| true;
        let ns = |ms: f64| (ms * 1e6).round().max(0.0) as u64;
        let limits = SafetyLimits {
            max_current_na: self.num32(
                &i.max_current_na,
                "inject.max_current_na",
                d.max_current_na,
                "a number (nA)",
                any,
            )?,
            max_pulse_ns: ns(self.num(
                &i.max_pulse_ms,
                "inject.max_pulse_ms",
                d.max_pulse_ns as f64 / 1e6,
                "a number (milliseconds)",
                any,
            )?),
            max_duty: self.num(&i.max_duty, "inject.max_duty", d.max_duty, "a number", any)?,
            watchdog_ns: ns(self.num(
                &i.watchdog_ms,
                "inject.watchdog_ms",
                d.watchdog_ns as f64 / 1e6,
                "a number (milliseconds)",
                any,
            )?),
            ..d
        };
        limits.validate().map_err(|e| {
            let keys = [
                Elsewhere::at(
                    "max_current_na",
                    "inject.max_current_na",
                    span_of(&i.max_current_na),
                ),
                Elsewhere::at(
                    "max_pulse_ns",
                    "inject.max_pulse_ms",
                    span_of(&i.max_pulse_ms),
                ),
                Elsewhere::at("max_duty", "inject.max_duty", span_of(&i.max_duty)),
                Elsewhere::at("watchdog_ns", "inject.watchdog_ms", span_of(&i.watchdog_ms)),
            ];
            self.refused(
                &Section::absent_named("inject"),
                e,
                "the safety limits",
                None,
                &keys,
            )
        })?;
        Ok(limits)
    }
}
