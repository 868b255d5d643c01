//! What the pyloric rhythm drives on the robot side of the loop, pure and
//! allocation-free per step: time and onsets are passed in.
//!
//! Modules:
//! - [`oscillators`]: the robot's three coupled oscillators (thesis eq. 2.1,
//!   explicit Euler) and the gait genome they run.
//! - [`robot`]: one invariant-driven robot ([`robot::RobotDrive`]: onsets →
//!   cycles → the invariant controller's multiples → oscillators → joint
//!   targets), and what a restarted control stage takes over of its robots.
//! - [`rescue`]: `robot-rescue`'s trigger (a pulse when the robot tilts past a
//!   threshold).
//!
//! The invariant controller itself and the interval statistics stay in
//! `hybrot-algo` (`invariants`): they are measurements of the rhythm, used by
//! analysis and the sorters' scoring as well. This crate sits beside `biped`
//! (the simulated robot, which evolves and walks these oscillators) and
//! `robot-link` (the real robot's link); the control stage runs it live.
//!
//! A drive fed a steady rhythm calibrates on its first cycles and then scales
//! the oscillators by the cycle's multiples:
//!
//! ```
//! use hybrot_algo::invariants::LabelRotation;
//! use hybrot_algo::Label;
//! use hybrot_robot_control::oscillators::Gait;
//! use hybrot_robot_control::robot::RobotDrive;
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // 3 calibration cycles, real labels, onsets in samples at 1 kHz.
//! let mut drive = RobotDrive::new(Gait::kinematic_seed(), 3, LabelRotation::None, 1000.0)?;
//! let mut t = 0;
//! for _ in 0..6 {
//!     // LP, then PY at 30 % and PD at 60 % of a 1 s cycle.
//!     drive.push_onset(Label::Lp, t);
//!     drive.push_onset(Label::Py, t + 300);
//!     drive.push_onset(Label::Pd, t + 600);
//!     t += 1000;
//! }
//! assert!(drive.is_calibrated());
//! // The same rhythm as the calibration's: every multiple is 1.
//! let (frequency, amplitude) = drive.multiples();
//! assert!((frequency - 1.0).abs() < 1e-9);
//! assert!(amplitude.iter().all(|a| (a - 1.0).abs() < 1e-9));
//! let joints = drive.step(0.01);
//! assert!(joints.hip_left.is_finite());
//! # Ok(())
//! # }
//! ```

pub mod oscillators;
pub mod rescue;
pub mod robot;
