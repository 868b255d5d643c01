//! The robot end of the loop, as pure library code (data in, data out; no
//! sockets, no clock of its own):
//!
//! - [`codec`]: the real NeuroBip's UDP messages (thesis section 2.3). Sorter →
//!   robot: 9 bytes big-endian, `u8` neuron (0 LP, 1 PY, 2 PD) then `f64`
//!   detection time. Robot → sorter: `f64` gyro angle then one `f64` per servo.
//! - [`clock`]: the robot stage's real-time bookkeeping: fixed physics steps
//!   catching up with the wall clock (dropping the excess after a stall), the
//!   publication ticks, and which robot of the world a joint message drives.
//!
//! A PD onset decided at sample 12 345 (10 kHz), as the robot receives it:
//!
//! ```
//! use hybrot_algo::Label;
//! use hybrot_robot_link::{decode_event, detection_time_s, encode_event, EVENT_LEN};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let t = detection_time_s(12_345, 10_000.0);
//! let bytes = encode_event(Label::Pd, t).ok_or("not an event")?;
//! assert_eq!(bytes.len(), EVENT_LEN);
//! assert_eq!(bytes[0], 2); // 0 LP, 1 PY, 2 PD
//! assert_eq!(bytes[1..], 1.2345f64.to_be_bytes()); // seconds, big-endian
//! assert_eq!(decode_event(&bytes)?, (Label::Pd, t));
//! assert!(encode_event(Label::Noise, t).is_none()); // noise is not sent
//! assert!(decode_event(&bytes[..8]).is_err()); // a short datagram is refused
//! # Ok(())
//! # }
//! ```

pub mod clock;
pub mod codec;

pub use clock::{
    robot_index, robots_for, ClockError, FallCounter, PhysicsClock, PublishClock, StepsDue,
};
pub use codec::{
    decode_event, decode_state, detection_time_s, encode_event, encode_state, neuron_byte,
    LinkError, RobotDatagram, EVENT_LEN, SERVOS, STATE_LEN,
};
