//! The robot's coupled oscillators (thesis eq. 2.1 and code A.1), explicit Euler.
//!
//! For each oscillator i:
//!   φ̇ᵢ = ωᵢ + Σⱼ wᵢⱼ rⱼ sin(φⱼ − φᵢ − ϕᵢⱼ)
//!   r̈ᵢ = a_r (a_r/4 (Rᵢ − rᵢ) − ṙᵢ)      (critically damped, time constant 2/a_r)
//!   ẍᵢ = a_x (a_x/4 (Xᵢ − xᵢ) − ẋᵢ)
//!   θᵢ = xᵢ + rᵢ sin(φᵢ + initial phaseᵢ)
//! with a_r = a_x = 2π rad/s. NeuroBip has three: the hip (driving the two hip servos as
//! +θ and −θ) and two knees, coupled to the hip with weight 0.5 and running at twice
//! the hip frequency.
//!
//! **Where the genome's knee phases go.** Code A.1 has both a phase bias ϕᵢⱼ (inside the
//! coupling) and an initial phase (added at the output); eq. 2.1d as printed omits the
//! latter. We put `phase_knee1/2` into the output's initial phase and set every ϕᵢⱼ = 0:
//! - the knees run at 2× the hip frequency, so the 1:1 Kuramoto term cannot lock a
//!   knee to the hip (detuning ω_hip ≈ π rad/s against a coupling of 0.5·r_hip ≈
//!   0.13 rad/s for the seed gait); a phase bias there would only shift a small
//!   periodic perturbation and could not set the gait's relative phase, while an
//!   output phase sets it directly;
//! - with all phases starting at 0 and the hip's initial phase 0, the knees' output
//!   phases are "relative to another coupled oscillator", giving the thesis's
//!   "#oscillators − 1" tuned phases.
//!
//! [`Network`] exposes the general form (any ω, R, X, w, ϕ, initial phase) for callers
//! and tests that want phase biases.
//!
//! The state starts at rest (φ = r = x = 0, zero velocities), so the amplitude ramps
//! up smoothly from the vertical posture instead of jumping the servos.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, TAU};

use hybrot_algo::AlgoError;

/// Gain of the amplitude equation (rad/s).
pub const A_R: f64 = TAU;
/// Gain of the offset equation (rad/s).
pub const A_X: f64 = TAU;
/// Weight of the hip → knee couplings.
pub const KNEE_COUPLING: f64 = 0.5;
/// Knee frequency / hip frequency.
pub const KNEE_FREQUENCY_RATIO: f64 = 2.0;
/// Longest Euler step taken: a larger `dt_s` (a stalled loop) is clamped to this.
/// Euler on the r and x equations is stable below 4/a = 2/π ≈ 0.64 s; 0.1 s keeps the
/// trajectory close to the continuous one.
pub const MAX_DT_S: f64 = 0.1;

/// Indices into the three-oscillator arrays.
pub const HIP: usize = 0;
pub const KNEE1: usize = 1;
pub const KNEE2: usize = 2;

/// The genetic algorithm's genome.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gait {
    /// 0..=2 Hz; the knees run at twice this.
    pub hip_frequency_hz: f64,
    /// 0..=π/4 rad.
    pub hip_amplitude_rad: f64,
    /// −π/4..=π/4 rad, shared by both knees.
    pub knees_amplitude_rad: f64,
    /// −π/2..=π/2 rad, the knee 1 output phase relative to the hip.
    pub phase_knee1_rad: f64,
    /// −π/2..=π/2 rad.
    pub phase_knee2_rad: f64,
}

impl Gait {
    /// The thesis's kinematic seed [0.5 Hz, 15°, 20°, −π/2, −π/2] (section 3.2).
    pub fn kinematic_seed() -> Self {
        Self {
            hip_frequency_hz: 0.5,
            hip_amplitude_rad: 15.0_f64.to_radians(),
            knees_amplitude_rad: 20.0_f64.to_radians(),
            phase_knee1_rad: -FRAC_PI_2,
            phase_knee2_rad: -FRAC_PI_2,
        }
    }

    /// Checks the GA's gene-space bounds (inclusive) and finiteness; also the
    /// `[control.robot]` genome keys' ranges (the file gives degrees, and so do
    /// these messages).
    pub fn validate(&self) -> Result<(), AlgoError> {
        let check = |name: &'static str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(AlgoError::invalid(
                    name,
                    format!(
                        "{}° is outside [{}°, {}°]",
                        // Back from radians: rounded so that -1° reads -1.
                        (v.to_degrees() * 1e9).round() / 1e9,
                        lo.to_degrees().round(),
                        hi.to_degrees().round()
                    ),
                ))
            }
        };
        let hz = self.hip_frequency_hz;
        if !(hz.is_finite() && (0.0..=2.0).contains(&hz)) {
            return Err(AlgoError::invalid(
                "hip_frequency_hz",
                format!("{hz} Hz is outside [0, 2] Hz"),
            ));
        }
        check("hip_amplitude_rad", self.hip_amplitude_rad, 0.0, FRAC_PI_4)?;
        check(
            "knees_amplitude_rad",
            self.knees_amplitude_rad,
            -FRAC_PI_4,
            FRAC_PI_4,
        )?;
        check(
            "phase_knee1_rad",
            self.phase_knee1_rad,
            -FRAC_PI_2,
            FRAC_PI_2,
        )?;
        check(
            "phase_knee2_rad",
            self.phase_knee2_rad,
            -FRAC_PI_2,
            FRAC_PI_2,
        )
    }
}

/// Control parameters of one oscillator (before multiples).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OscillatorParams {
    /// Natural frequency ωᵢ/2π (Hz), ≥ 0.
    pub frequency_hz: f64,
    /// Target amplitude Rᵢ (rad).
    pub amplitude_rad: f64,
    /// Target offset Xᵢ (rad).
    pub offset_rad: f64,
    /// Added to φᵢ at the output.
    pub initial_phase_rad: f64,
}

/// The general three-oscillator network of eq. 2.1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Network {
    pub oscillators: [OscillatorParams; 3],
    /// wᵢⱼ: how strongly oscillator j pulls oscillator i.
    pub weights: [[f64; 3]; 3],
    /// ϕᵢⱼ (rad): the phase difference φⱼ − φᵢ that coupling j → i settles to.
    pub phase_bias_rad: [[f64; 3]; 3],
}

impl Network {
    /// NeuroBip's network for a gait (see the module docs for the phase reading).
    pub fn from_gait(gait: &Gait) -> Result<Self, AlgoError> {
        gait.validate()?;
        // robot.md (the authors' controller): each knee swings a_knee/2 about
        // −a_knee/2, i.e. between 0 (straight) and −a_knee, never both ways.
        let knee = |phase| OscillatorParams {
            frequency_hz: gait.hip_frequency_hz * KNEE_FREQUENCY_RATIO,
            amplitude_rad: gait.knees_amplitude_rad / 2.0,
            offset_rad: -gait.knees_amplitude_rad / 2.0,
            initial_phase_rad: phase,
        };
        Ok(Self {
            oscillators: [
                OscillatorParams {
                    frequency_hz: gait.hip_frequency_hz,
                    amplitude_rad: gait.hip_amplitude_rad,
                    offset_rad: 0.0,
                    initial_phase_rad: 0.0,
                },
                knee(gait.phase_knee1_rad),
                knee(gait.phase_knee2_rad),
            ],
            weights: [
                [0.0, 0.0, 0.0],
                [KNEE_COUPLING, 0.0, 0.0],
                [KNEE_COUPLING, 0.0, 0.0],
            ],
            phase_bias_rad: [[0.0; 3]; 3],
        })
    }

    /// All values finite and frequencies ≥ 0.
    pub fn validate(&self) -> Result<(), AlgoError> {
        for o in &self.oscillators {
            if !(o.frequency_hz.is_finite() && o.frequency_hz >= 0.0) {
                return Err(AlgoError::invalid(
                    "frequency_hz",
                    format!("{} must be finite and ≥ 0", o.frequency_hz),
                ));
            }
            for (name, v) in [
                ("amplitude_rad", o.amplitude_rad),
                ("offset_rad", o.offset_rad),
                ("initial_phase_rad", o.initial_phase_rad),
            ] {
                if !v.is_finite() {
                    return Err(AlgoError::invalid(name, format!("{v} must be finite")));
                }
            }
        }
        for (name, m) in [
            ("weights", &self.weights),
            ("phase_bias_rad", &self.phase_bias_rad),
        ] {
            if m.iter().flatten().any(|v| !v.is_finite()) {
                return Err(AlgoError::invalid(name, "all entries must be finite"));
            }
        }
        Ok(())
    }
}

/// One oscillator's state after the latest step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OscillatorState {
    /// φᵢ (rad), unwrapped (grows without bound; fine for f64 over any experiment).
    pub phase_rad: f64,
    /// rᵢ (rad).
    pub r: f64,
    /// xᵢ (rad).
    pub x: f64,
    /// θᵢ (rad), the output.
    pub theta: f64,
}

/// Servo angles (rad, 0 = vertical).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Joints {
    /// +θ_hip.
    pub hip_left: f64,
    /// −θ_hip.
    pub hip_right: f64,
    pub knee1: f64,
    pub knee2: f64,
}

/// The three coupled oscillators with their Euler state.
#[derive(Debug, Clone, PartialEq)]
pub struct CoupledOscillators {
    network: Network,
    frequency_multiple: f64,
    amplitude_multiples: [f64; 3],
    phase: [f64; 3],
    r: [f64; 3],
    r_dot: [f64; 3],
    x: [f64; 3],
    x_dot: [f64; 3],
    theta: [f64; 3],
}

impl CoupledOscillators {
    /// NeuroBip's oscillators for a gait; rejects a gait outside the gene space.
    pub fn new(gait: Gait) -> Result<Self, AlgoError> {
        Self::from_network(Network::from_gait(&gait)?)
    }

    /// Any three-oscillator network.
    pub fn from_network(network: Network) -> Result<Self, AlgoError> {
        network.validate()?;
        Ok(Self {
            network,
            frequency_multiple: 1.0,
            amplitude_multiples: [1.0; 3],
            phase: [0.0; 3],
            r: [0.0; 3],
            r_dot: [0.0; 3],
            x: [0.0; 3],
            x_dot: [0.0; 3],
            theta: [0.0; 3],
        })
    }

    /// Sets the invariant controller's multiples: `frequency_multiple` scales every ωᵢ,
    /// `amplitude_multiples[i]` scales Rᵢ. The state is kept, so the change is smooth
    /// (r follows the new R critically damped). Negative or non-finite values are
    /// rejected and the previous multiples kept.
    pub fn set_multiples(
        &mut self,
        frequency_multiple: f64,
        amplitude_multiples: [f64; 3],
    ) -> Result<(), AlgoError> {
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        if !ok(frequency_multiple) {
            return Err(AlgoError::invalid(
                "frequency_multiple",
                format!("{frequency_multiple} must be finite and ≥ 0"),
            ));
        }
        if !amplitude_multiples.iter().all(|&m| ok(m)) {
            return Err(AlgoError::invalid(
                "amplitude_multiples",
                format!("{amplitude_multiples:?} must be finite and ≥ 0"),
            ));
        }
        self.frequency_multiple = frequency_multiple;
        self.amplitude_multiples = amplitude_multiples;
        Ok(())
    }

    /// The current multiples (frequency, amplitudes).
    pub fn multiples(&self) -> (f64, [f64; 3]) {
        (self.frequency_multiple, self.amplitude_multiples)
    }

    /// Advances by `dt_s` with one explicit Euler step (as code A.1: every derivative
    /// from the old state, then the output from the new state) and returns the joints.
    /// A `dt_s` ≤ 0 or non-finite is ignored and the previous joints are returned
    /// unchanged (the per-step path stays infallible and allocation-free); one above
    /// [`MAX_DT_S`] is clamped to it to keep Euler accurate and stable.
    pub fn step(&mut self, dt_s: f64) -> Joints {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return self.joints();
        }
        let dt = dt_s.min(MAX_DT_S);
        let old_phase = self.phase;
        let old_r = self.r;
        for i in 0..3 {
            let p = &self.network.oscillators[i];
            let mut phase_dot = TAU * p.frequency_hz * self.frequency_multiple;
            for j in 0..3 {
                let w = self.network.weights[i][j];
                if w != 0.0 {
                    phase_dot += w
                        * old_r[j]
                        * (old_phase[j] - old_phase[i] - self.network.phase_bias_rad[i][j]).sin();
                }
            }
            let target_r = p.amplitude_rad * self.amplitude_multiples[i];
            let r_dd = A_R * (A_R / 4.0 * (target_r - old_r[i]) - self.r_dot[i]);
            let x_dd = A_X * (A_X / 4.0 * (p.offset_rad - self.x[i]) - self.x_dot[i]);
            self.phase[i] = old_phase[i] + dt * phase_dot;
            self.r[i] = old_r[i] + dt * self.r_dot[i];
            self.r_dot[i] += dt * r_dd;
            self.x[i] += dt * self.x_dot[i];
            self.x_dot[i] += dt * x_dd;
        }
        for i in 0..3 {
            self.theta[i] = self.x[i]
                + self.r[i] * (self.phase[i] + self.network.oscillators[i].initial_phase_rad).sin();
        }
        self.joints()
    }

    /// The joints from the latest step (all 0 before the first).
    pub fn joints(&self) -> Joints {
        Joints {
            hip_left: self.theta[HIP],
            hip_right: -self.theta[HIP],
            knee1: self.theta[KNEE1],
            knee2: self.theta[KNEE2],
        }
    }

    /// [hip, knee1, knee2] states.
    pub fn state(&self) -> [OscillatorState; 3] {
        std::array::from_fn(|i| OscillatorState {
            phase_rad: self.phase[i],
            r: self.r[i],
            x: self.x[i],
            theta: self.theta[i],
        })
    }

    pub fn network(&self) -> &Network {
        &self.network
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn uncoupled() -> Network {
        let o = |f, a, x, p| OscillatorParams {
            frequency_hz: f,
            amplitude_rad: a,
            offset_rad: x,
            initial_phase_rad: p,
        };
        Network {
            oscillators: [
                o(0.7, 0.3, 0.1, 0.4),
                o(1.3, -0.2, -0.05, -1.0),
                o(0.25, 0.5, 0.0, 2.0),
            ],
            weights: [[0.0; 3]; 3],
            phase_bias_rad: [[0.0; 3]; 3],
        }
    }

    /// Upward crossings of θ − x through 0 → mean frequency (Hz).
    fn measured_frequency(osc: &mut CoupledOscillators, i: usize, dt: f64, seconds: f64) -> f64 {
        let steps = (seconds / dt) as usize;
        let mut prev = None;
        let (mut first, mut last, mut n) = (None, 0.0, 0usize);
        for k in 0..steps {
            osc.step(dt);
            let s = osc.state()[i];
            let v = s.theta - s.x;
            if let Some(p) = prev {
                if p < 0.0 && v >= 0.0 {
                    let t = k as f64 * dt;
                    first.get_or_insert(t);
                    last = t;
                    n += 1;
                }
            }
            prev = Some(v);
        }
        (n - 1) as f64 / (last - first.unwrap())
    }

    #[test]
    fn gait_bounds_and_seed() {
        let seed = Gait::kinematic_seed();
        assert!(seed.validate().is_ok());
        assert!((seed.hip_amplitude_rad - 15.0 * PI / 180.0).abs() < 1e-15);
        for bad in [
            Gait {
                hip_frequency_hz: 2.5,
                ..seed
            },
            Gait {
                hip_frequency_hz: -0.1,
                ..seed
            },
            Gait {
                hip_amplitude_rad: -0.1,
                ..seed
            },
            Gait {
                hip_amplitude_rad: 1.0,
                ..seed
            },
            Gait {
                knees_amplitude_rad: -1.0,
                ..seed
            },
            Gait {
                phase_knee1_rad: 2.0,
                ..seed
            },
            Gait {
                phase_knee2_rad: f64::NAN,
                ..seed
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
            assert!(CoupledOscillators::new(bad).is_err());
        }
        let net = Network::from_gait(&seed).unwrap();
        assert_eq!(net.oscillators[KNEE1].frequency_hz, 1.0);
        // robot.md: knees swing a_knee/2 about −a_knee/2.
        assert_eq!(
            net.oscillators[KNEE2].amplitude_rad,
            seed.knees_amplitude_rad / 2.0
        );
        assert_eq!(
            net.oscillators[KNEE2].offset_rad,
            -seed.knees_amplitude_rad / 2.0
        );
        assert_eq!(net.oscillators[HIP].offset_rad, 0.0);
        assert_eq!(net.weights[KNEE2][HIP], 0.5);
        let mut bad_net = net;
        bad_net.weights[0][1] = f64::INFINITY;
        assert!(CoupledOscillators::from_network(bad_net).is_err());
    }

    #[test]
    fn uncoupled_matches_closed_form_after_settling() {
        let net = uncoupled();
        let mut osc = CoupledOscillators::from_network(net).unwrap();
        let dt = 1e-3;
        let mut max_err: f64 = 0.0;
        for k in 1..=12_000 {
            osc.step(dt);
            if k <= 10_000 {
                continue;
            }
            let t = k as f64 * dt;
            for (i, s) in osc.state().iter().enumerate() {
                let p = net.oscillators[i];
                let want = p.offset_rad
                    + p.amplitude_rad * (TAU * p.frequency_hz * t + p.initial_phase_rad).sin();
                max_err = max_err.max((s.theta - want).abs());
            }
        }
        assert!(max_err < 1e-6, "max error {max_err}");
    }

    #[test]
    fn amplitude_converges_critically_damped() {
        let mut osc = CoupledOscillators::from_network(uncoupled()).unwrap();
        let target = 0.3;
        let dt = 1e-3;
        let mut prev = 0.0;
        let mut max_dev: f64 = 0.0;
        for k in 1..=8_000 {
            osc.step(dt);
            let r = osc.state()[HIP].r;
            // No overshoot and monotonic rise.
            assert!(r <= target * (1.0 + 1e-9), "overshoot {r} at step {k}");
            assert!(r >= prev - 1e-15, "r fell at step {k}");
            prev = r;
            // Continuous solution from rest: R(1 − (1 + a t/2) e^{−a t/2}).
            let t = k as f64 * dt;
            let h = A_R * t / 2.0;
            let want = target * (1.0 - (1.0 + h) * (-h).exp());
            max_dev = max_dev.max((r - want).abs());
        }
        assert!(max_dev < 2e-3 * target, "Euler vs continuous {max_dev}");
        assert!((prev - target).abs() < 1e-6 * target);
        // A lower amplitude multiple: r comes down to the new target, again without
        // undershooting it.
        osc.set_multiples(1.0, [0.5, 1.0, 1.0]).unwrap();
        for _ in 0..8_000 {
            osc.step(dt);
            assert!(osc.state()[HIP].r >= 0.15 * (1.0 - 1e-9));
        }
        assert!((osc.state()[HIP].r - 0.15).abs() < 1e-6);
    }

    #[test]
    fn coupling_locks_to_the_phase_bias() {
        // Equal frequencies: the knees lock at φ_hip − φ_knee = ϕ (knee 1) and, slightly
        // detuned, at sin(φ_hip − φ_knee − ϕ) = (ω_hip − ω_knee)/(w·r_hip) (knee 2).
        let mut net = uncoupled();
        net.oscillators[HIP] = OscillatorParams {
            frequency_hz: 0.5,
            amplitude_rad: 0.5,
            offset_rad: 0.0,
            initial_phase_rad: 0.0,
        };
        net.oscillators[KNEE1] = OscillatorParams {
            frequency_hz: 0.5,
            ..net.oscillators[HIP]
        };
        net.oscillators[KNEE2] = OscillatorParams {
            frequency_hz: 0.51,
            ..net.oscillators[HIP]
        };
        net.weights[KNEE1][HIP] = 0.5;
        net.weights[KNEE2][HIP] = 0.5;
        net.phase_bias_rad[KNEE1][HIP] = 0.3;
        net.phase_bias_rad[KNEE2][HIP] = -0.2;
        let mut osc = CoupledOscillators::from_network(net).unwrap();
        for _ in 0..60_000 {
            osc.step(1e-3);
        }
        let s = osc.state();
        let d1 = s[HIP].phase_rad - s[KNEE1].phase_rad;
        assert!((d1 - 0.3).abs() < 1e-3, "knee 1 lag {d1}");
        let d2 = s[HIP].phase_rad - s[KNEE2].phase_rad;
        let want = -0.2 + ((TAU * 0.5 - TAU * 0.51) / (0.5 * 0.5)).asin();
        assert!((d2 - want).abs() < 1e-3, "knee 2 lag {d2}, want {want}");
        // Without coupling the difference just follows the detuning.
        net.weights = [[0.0; 3]; 3];
        let mut free = CoupledOscillators::from_network(net).unwrap();
        for _ in 0..60_000 {
            free.step(1e-3);
        }
        let s = free.state();
        assert!((s[HIP].phase_rad - s[KNEE1].phase_rad).abs() < 1e-9);
        assert!((s[KNEE2].phase_rad - s[HIP].phase_rad - TAU * 0.01 * 60.0).abs() < 1e-6);
    }

    #[test]
    fn gait_knees_stay_in_two_to_one_with_the_hip() {
        // The seed gait: knees at 2× hip, hip-driven. A 1:1 lock is impossible at this
        // detuning; what holds is that both knees see the same drive (so stay in step
        // with each other) and run at ≈ 2× the hip, slipping only by ≈ (w r)²/(2ω_hip).
        let mut osc = CoupledOscillators::new(Gait::kinematic_seed()).unwrap();
        let mut max_dev: f64 = 0.0;
        for _ in 0..20_000 {
            osc.step(1e-3);
            let s = osc.state();
            assert_eq!(s[KNEE1].phase_rad, s[KNEE2].phase_rad);
            max_dev = max_dev.max((s[KNEE1].phase_rad - 2.0 * s[HIP].phase_rad).abs());
        }
        assert!(max_dev < 0.2, "knee slipped {max_dev} rad from 2× hip");
        // Output phases are the genome's: at the seed both knees are the hip's
        // double-frequency wave shifted by −π/2.
        let j = osc.joints();
        assert_eq!(j.knee1, j.knee2);
        assert_eq!(j.hip_right, -j.hip_left);
    }

    #[test]
    fn frequency_multiple_two_doubles_the_frequency() {
        let dt = 1e-3;
        let mut a = CoupledOscillators::new(Gait::kinematic_seed()).unwrap();
        let mut b = a.clone();
        b.set_multiples(2.0, [1.0; 3]).unwrap();
        let fa = measured_frequency(&mut a, HIP, dt, 30.0);
        let fb = measured_frequency(&mut b, HIP, dt, 30.0);
        assert!((fa - 0.5).abs() < 2e-3, "hip {fa} Hz");
        assert!((fb / fa - 2.0).abs() < 5e-3, "{fb} / {fa}");
        let ka = measured_frequency(&mut a, KNEE1, dt, 30.0);
        let kb = measured_frequency(&mut b, KNEE1, dt, 30.0);
        assert!((ka - 1.0).abs() < 5e-3, "knee {ka} Hz");
        assert!((kb / ka - 2.0).abs() < 5e-3, "{kb} / {ka}");
    }

    #[test]
    fn euler_stable_at_1_and_10_ms() {
        for dt in [1e-3, 1e-2] {
            let mut osc = CoupledOscillators::new(Gait::kinematic_seed()).unwrap();
            osc.set_multiples(1.5, [1.2, 0.8, 0.8]).unwrap();
            let seed = Gait::kinematic_seed();
            let net = Network::from_gait(&seed).unwrap();
            // R × multiple about X: hip ±15° × 1.2 about 0, knees ±10° × 0.8 about −10°.
            let bound = [
                seed.hip_amplitude_rad * 1.2,
                seed.knees_amplitude_rad / 2.0 * 0.8,
                seed.knees_amplitude_rad / 2.0 * 0.8,
            ];
            for _ in 0..(120.0 / dt) as usize {
                osc.step(dt);
                for ((s, b), p) in osc.state().iter().zip(bound).zip(net.oscillators) {
                    // The offset ramps from 0 to X, so θ stays between 0 ± R and X ± R.
                    let lo = p.offset_rad.min(0.0) - b;
                    let hi = p.offset_rad.max(0.0) + b;
                    assert!(s.theta.is_finite());
                    assert!(
                        s.theta >= lo - 1e-9 && s.theta <= hi + 1e-9,
                        "{} not in {lo}..{hi}",
                        s.theta
                    );
                }
            }
            for ((s, b), p) in osc.state().iter().zip(bound).zip(net.oscillators) {
                assert!((s.r - b).abs() < 1e-9, "dt {dt}: r {} vs {b}", s.r);
                assert!(
                    (s.x - p.offset_rad).abs() < 1e-9,
                    "dt {dt}: x {} vs {}",
                    s.x,
                    p.offset_rad
                );
            }
        }
    }

    #[test]
    fn bad_inputs_do_not_change_the_state() {
        let mut osc = CoupledOscillators::new(Gait::kinematic_seed()).unwrap();
        for _ in 0..500 {
            osc.step(1e-3);
        }
        let before = osc.clone();
        for dt in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
            assert_eq!(osc.step(dt), before.joints());
        }
        assert_eq!(osc, before);
        assert!(osc.set_multiples(-1.0, [1.0; 3]).is_err());
        assert!(osc.set_multiples(f64::NAN, [1.0; 3]).is_err());
        assert!(osc.set_multiples(1.0, [1.0, -0.1, 1.0]).is_err());
        assert!(osc.set_multiples(1.0, [1.0, 1.0, f64::INFINITY]).is_err());
        assert_eq!(osc, before);
        // A stalled loop's long dt is clamped to MAX_DT_S.
        let mut clamped = before.clone();
        let mut reference = before.clone();
        clamped.step(5.0);
        reference.step(MAX_DT_S);
        assert_eq!(clamped, reference);
    }
}
