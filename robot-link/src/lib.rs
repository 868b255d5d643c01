//! The robot end of the loop, as pure library code (data in, data out; no
//! sockets, no clock of its own):
//!
//! - [`codec`]: the real NeuroBip's UDP messages (thesis section 2.3). Sorter →
//!   robot: 9 bytes big-endian, `u8` neuron (0 LP, 1 PY, 2 PD) then `f64`
//!   detection time. Robot → sorter: `f64` gyro angle then one `f64` per servo.
//! - [`clock`]: the robot stage's real-time bookkeeping: fixed physics steps
//!   catching up with the wall clock (dropping the excess after a stall), the
//!   publication ticks, and which robot of the world a joint message drives.

pub mod clock;
pub mod codec;

pub use clock::{
    robot_index, robots_for, ClockError, FallCounter, PhysicsClock, PublishClock, StepsDue,
};
pub use codec::{
    decode_event, decode_state, detection_time_s, encode_event, encode_state, neuron_byte,
    LinkError, RobotDatagram, EVENT_LEN, SERVOS, STATE_LEN,
};
