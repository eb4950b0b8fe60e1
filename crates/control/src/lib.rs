//! # rtdrive-control
//!
//! The control laws and robot models of rtdrive, as a pure library: no I/O, no threads, and no
//! heap allocation in a control step, so the same code runs inside a hard real-time loop and in
//! the offline simulator. The math follows the project's SPEC (a clean restatement of Bicchi et
//! al., "Adaptive non linear control of dynamic mobile robots with parameters uncertainty",
//! with its misprints corrected).
//!
//! * [`kinematic`] — regulation to a pose with wheel-speed adaptation of R and L (6.1).
//! * [`dynamic`] — adaptive backstepping with unknown m and I, optionally also R and R/L (6.2, 6.3).
//! * [`tracking`] — bounded-torque tracking: backstepping tracker, approaching controller and the
//!   hysteresis switch between them (6.4).
//! * [`plant`] — the Cartesian unicycle (kinematic and dynamic), integrated by RK4.
//! * [`delay`] — the loop delay (dead time) between a sample and its command taking effect.
//! * [`projection`] — bounds on the estimates: the smooth projection operator and its clamp.
//! * [`noise`] — measurement noise and encoder quantisation of the simulated robot.
//! * [`goals`] — scripted goals of a regulation run, switched by plant time.
//! * [`shaper`] — speeds reached within limits on acceleration and jerk, exactly.
//! * [`stop`] — the plant's controlled stop: along the shaper to rest, then held there.
//! * [`velocity`] — the reference generator of velocity commands: shaped twists integrated into
//!   the reference unicycle the tracking laws follow.
//! * [`controller`] — one [`Controller`] that runs any law with the sampled-data order of
//!   operations; [`scenario`] builds one from a configuration; [`sim`] runs it offline.
//!
//! ```
//! use rtdrive_control::scenario::*;
//! use rtdrive_control::sim;
//!
//! // The bounded-torque tracking scenario of the paper (6.4, start δ = 0), 25 s at 1 kHz.
//! let scenario = Scenario {
//!     scenario: "6.4".into(),
//!     law: LawKind::Tracking,
//!     variant: Variant::Switching,
//!     rate_hz: 1000.0,
//!     duration_s: 25.0,
//!     robot: RobotSection { wheel_radius: 0.1, axle_length: 0.5, mass: Some(5.0), inertia: Some(1.0), ..Default::default() },
//!     estimate: EstimateSection::default(),
//!     initial: InitialSection { x: Some(10.0), y: Some(0.0), theta: Some(0.0), v: Some(0.0), omega: Some(0.0), ..Default::default() },
//!     reference: Some(ReferenceSection { x: 0.0, y: -5.0, theta: 0.0, v: 1.0, omega: 0.2 }),
//!     gains: GainsSection {
//!         kbv: Some(1.0 / 6.0), kbw: Some(5.0 / 3.0), ke3: Some(3.0), ks3: Some(10.0),
//!         kalpha: Some(0.5), sat: Some(3.0), vmax_track: Some(1.0), d_min: Some(1.0), d_max: Some(3.6),
//!         ..Default::default()
//!     },
//!     limits: LimitsSection { tau_v_max: Some(100.0), tau_omega_max: Some(50.0), ..Default::default() },
//!     workspace: None, // [workspace]: only the default range bounds the inputs
//!     timing: LoopSection::default(), // [loop]: no delay
//!     adaptation: None, // [adaptation]: nothing to bound, this law estimates nothing
//!     noise: None,      // [noise]: the controller measures the true state
//!     goals: Vec::new(), // [[goals]]: regulation only
//!     goal_tolerance: None,
//!     motion: None, // [motion]: the shaper's limits derived from [limits] and [robot]
//!     commands: Vec::new(), // [[commands]]: velocity commands instead of the [reference]
//!     cmd_timeout_ms: None,
//! };
//! let setup = scenario.build().expect("a valid scenario");
//! let summary = sim::run(&setup, |_row| {});
//! assert_eq!(summary.switches.len(), 1); // approach -> track, once
//! assert!(summary.final_error < 0.03);
//! ```

pub mod angles;
pub mod controller;
pub mod delay;
pub mod dynamic;
pub mod goals;
pub mod kinematic;
pub mod noise;
pub mod plant;
pub mod projection;
pub mod scenario;
pub mod shaper;
pub mod sim;
pub mod stop;
pub mod tracking;
pub mod velocity;

pub use controller::{CommandRefusal, Controller, Estimates, Measurement, Mode, StepOutput};
pub use plant::{PlantInput, PlantModel, PlantState, RobotParams, Unicycle};
pub use scenario::{Scenario, ScenarioError, Setup};
