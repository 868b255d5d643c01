//! The NeuroBip's UDP messages (thesis section 2.3; robot.md "Real robot link").
//!
//! - Event, sorter → robot, [`EVENT_LEN`] = 9 bytes, big-endian: the neuron as
//!   a `u8` (0 LP, 1 PY, 2 PD), then the detection time as an `f64`. Hybrot
//!   sends the time in seconds since acquisition start on the sample clock:
//!   the event's deciding sample divided by the sample rate (the moment the
//!   FSM had the evidence), so the robot sees the same intervals the
//!   controller measures, free of IPC and network jitter.
//! - State, robot → sorter, [`STATE_LEN`] = 40 bytes, big-endian: the gyro
//!   (hip body angle to the vertical, rad) then the four servo angles (rad) in
//!   servo order [hip left, hip right, knee left, knee right].
//!
//! Decoding never panics: a datagram of the wrong length, an unknown neuron or
//! a non-finite value is a [`LinkError`].

use hybrot_algo::Label;

/// Bytes of one event message.
pub const EVENT_LEN: usize = 9;
/// Servos the robot reports.
pub const SERVOS: usize = 4;
/// Bytes of one state datagram: the gyro and [`SERVOS`] servo angles, `f64` each.
pub const STATE_LEN: usize = 8 * (1 + SERVOS);

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinkError {
    #[error("a {what} datagram is {expected} bytes, this one {len}")]
    WrongLength {
        what: &'static str,
        expected: usize,
        len: usize,
    },
    #[error("neuron byte {0}: expected 0 (LP), 1 (PY) or 2 (PD)")]
    UnknownNeuron(u8),
    #[error("{field} is not finite ({value})")]
    NotFinite { field: &'static str, value: f64 },
}

/// The wire byte of a neuron: 0 LP, 1 PY, 2 PD; `None` for noise.
pub fn neuron_byte(neuron: Label) -> Option<u8> {
    match neuron {
        Label::Lp => Some(0),
        Label::Py => Some(1),
        Label::Pd => Some(2),
        Label::Noise => None,
    }
}

fn neuron_of(byte: u8) -> Result<Label, LinkError> {
    match byte {
        0 => Ok(Label::Lp),
        1 => Ok(Label::Py),
        2 => Ok(Label::Pd),
        b => Err(LinkError::UnknownNeuron(b)),
    }
}

fn finite(field: &'static str, value: f64) -> Result<f64, LinkError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(LinkError::NotFinite { field, value })
    }
}

/// An event's detection time as the robot is sent it: its deciding sample on
/// the sample clock, in seconds since acquisition start.
pub fn detection_time_s(decided_sample: u64, sample_rate_hz: f64) -> f64 {
    decided_sample as f64 / sample_rate_hz
}

/// The 9-byte event message; `None` for noise (not an event) or a non-finite time.
pub fn encode_event(neuron: Label, detection_s: f64) -> Option<[u8; EVENT_LEN]> {
    let byte = neuron_byte(neuron)?;
    if !detection_s.is_finite() {
        return None;
    }
    let mut out = [0u8; EVENT_LEN];
    out[0] = byte;
    out[1..].copy_from_slice(&detection_s.to_be_bytes());
    Some(out)
}

/// Reads an event message back (what the robot does; the tests' fake robot).
pub fn decode_event(bytes: &[u8]) -> Result<(Label, f64), LinkError> {
    let b: &[u8; EVENT_LEN] = bytes.try_into().map_err(|_| LinkError::WrongLength {
        what: "event",
        expected: EVENT_LEN,
        len: bytes.len(),
    })?;
    let neuron = neuron_of(b[0])?;
    let mut t = [0u8; 8];
    t.copy_from_slice(&b[1..]);
    Ok((neuron, finite("detection time", f64::from_be_bytes(t))?))
}

/// What the real robot reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotDatagram {
    /// Hip body angle to the vertical (rad, signed).
    pub gyro_rad: f64,
    /// [hip left, hip right, knee left, knee right] (rad).
    pub servo_rad: [f64; SERVOS],
}

/// The robot's 40-byte state datagram (the tests' fake robot sends these).
pub fn encode_state(state: &RobotDatagram) -> [u8; STATE_LEN] {
    let mut out = [0u8; STATE_LEN];
    out[..8].copy_from_slice(&state.gyro_rad.to_be_bytes());
    for (i, s) in state.servo_rad.iter().enumerate() {
        out[8 * (i + 1)..8 * (i + 2)].copy_from_slice(&s.to_be_bytes());
    }
    out
}

/// Decodes a state datagram: exactly [`STATE_LEN`] bytes, every value finite.
pub fn decode_state(bytes: &[u8]) -> Result<RobotDatagram, LinkError> {
    if bytes.len() != STATE_LEN {
        return Err(LinkError::WrongLength {
            what: "state",
            expected: STATE_LEN,
            len: bytes.len(),
        });
    }
    let value = |i: usize| {
        let mut v = [0u8; 8];
        v.copy_from_slice(&bytes[8 * i..8 * (i + 1)]);
        f64::from_be_bytes(v)
    };
    const SERVO_NAMES: [&str; SERVOS] = ["hip left", "hip right", "knee left", "knee right"];
    let gyro_rad = finite("gyro", value(0))?;
    let mut servo_rad = [0.0; SERVOS];
    for (i, s) in servo_rad.iter_mut().enumerate() {
        *s = finite(SERVO_NAMES[i], value(i + 1))?;
    }
    Ok(RobotDatagram {
        gyro_rad,
        servo_rad,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn event_bytes_are_the_neuron_then_the_big_endian_time() {
        let b = encode_event(Label::Pd, 1.5).expect("an event");
        // 1.5 = 0x3FF8_0000_0000_0000.
        assert_eq!(b, [2, 0x3F, 0xF8, 0, 0, 0, 0, 0, 0]);
        assert_eq!(encode_event(Label::Lp, 0.0).map(|b| b[0]), Some(0));
        assert_eq!(encode_event(Label::Py, 0.0).map(|b| b[0]), Some(1));
        assert_eq!(encode_event(Label::Noise, 1.0), None);
        assert_eq!(encode_event(Label::Lp, f64::NAN), None);
        assert_eq!(decode_event(&b), Ok((Label::Pd, 1.5)));
        assert_eq!(detection_time_s(15_000, 10_000.0), 1.5);
    }

    #[test]
    fn state_bytes_are_gyro_then_four_servos_big_endian() {
        let s = RobotDatagram {
            gyro_rad: -0.25,
            servo_rad: [1.0, -1.0, 0.5, 2.0],
        };
        let b = encode_state(&s);
        assert_eq!(&b[..8], &(-0.25f64).to_be_bytes());
        assert_eq!(&b[32..], &2.0f64.to_be_bytes());
        assert_eq!(decode_state(&b), Ok(s));
    }

    #[test]
    fn bad_datagrams_are_typed_errors() {
        let good = encode_state(&RobotDatagram {
            gyro_rad: 0.1,
            servo_rad: [0.0; 4],
        });
        assert_eq!(
            decode_state(&good[..39]),
            Err(LinkError::WrongLength {
                what: "state",
                expected: 40,
                len: 39
            })
        );
        assert!(matches!(
            decode_state(&[good.as_slice(), &[0]].concat()),
            Err(LinkError::WrongLength { len: 41, .. })
        ));
        assert!(matches!(
            decode_state(&[]),
            Err(LinkError::WrongLength { len: 0, .. })
        ));
        let mut nan = good;
        nan[16..24].copy_from_slice(&f64::NAN.to_be_bytes());
        assert!(matches!(
            decode_state(&nan),
            Err(LinkError::NotFinite {
                field: "hip right",
                ..
            })
        ));
        let mut inf = good;
        inf[..8].copy_from_slice(&f64::INFINITY.to_be_bytes());
        assert!(matches!(
            decode_state(&inf),
            Err(LinkError::NotFinite { field: "gyro", .. })
        ));
        assert_eq!(
            decode_event(&[3, 0, 0, 0, 0, 0, 0, 0, 0]),
            Err(LinkError::UnknownNeuron(3))
        );
        assert!(matches!(
            decode_event(&[0; 8]),
            Err(LinkError::WrongLength { len: 8, .. })
        ));
    }

    proptest! {
        #[test]
        fn decoding_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..100)) {
            let state = decode_state(&bytes);
            prop_assert_eq!(state.is_ok(), bytes.len() == STATE_LEN
                && bytes.chunks(8).all(|c| f64::from_be_bytes(c.try_into().unwrap_or([0xFF; 8])).is_finite()));
            let _ = decode_event(&bytes);
        }

        #[test]
        fn states_round_trip(g in -10.0f64..10.0, s in proptest::array::uniform4(-10.0f64..10.0)) {
            let d = RobotDatagram { gyro_rad: g, servo_rad: s };
            prop_assert_eq!(decode_state(&encode_state(&d)), Ok(d));
        }

        #[test]
        fn events_round_trip(n in 0usize..3, t in 0.0f64..1e9) {
            let neuron = Label::NEURONS[n];
            let bytes = encode_event(neuron, t).expect("a neuron");
            prop_assert_eq!(decode_event(&bytes), Ok((neuron, t)));
        }
    }
}
