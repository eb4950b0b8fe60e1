//! The backend conformance suite (`rtdrive_loop::conformance`) run against the simulator, for
//! each model and input kind it takes. A hardware bridge runs the same suite against its
//! hardware-in-the-loop fake.

use rtdrive_control::plant::PlantModel;
use rtdrive_control::{PlantInput, PlantState, RobotParams};
use rtdrive_loop::backend::{Period, SimulatorBackend};
use rtdrive_loop::conformance::{checks, run_all, Spec};

const ROBOT: RobotParams = RobotParams {
    wheel_radius: 0.1,
    axle_length: 0.5,
    mass: 5.0,
    inertia: 1.0,
};

fn at_rest(theta: f64) -> PlantState {
    PlantState {
        x: 1.5,
        y: -2.0,
        theta,
        v: 0.0,
        omega: 0.0,
    }
}

fn assert_passes(name: &str, model: PlantModel, theta: f64, spec: Spec) {
    let outcomes = run_all(
        || SimulatorBackend::new(ROBOT, model, at_rest(theta)),
        &spec,
    );
    assert_eq!(outcomes.len(), checks::<SimulatorBackend>().len());
    let failed: Vec<String> = outcomes
        .iter()
        .filter_map(|o| o.result.as_ref().err().map(|f| f.to_string()))
        .collect();
    for o in &outcomes {
        println!(
            "{name}: {} {}",
            o.check,
            if o.result.is_ok() { "ok" } else { "FAILED" }
        );
    }
    assert!(failed.is_empty(), "{name}: {failed:#?}");
}

#[test]
fn dynamic_simulator_with_wheel_torques() {
    for (rate, theta) in [(1000.0, 0.0), (250.0, 2.0), (50.0, -0.7)] {
        let spec = Spec::exact(
            Period::from_rate(rate),
            200,
            PlantInput::WheelTorques {
                right: 0.2,
                left: 0.2,
            },
            PlantInput::WheelTorques {
                right: 0.3,
                left: -0.1,
            },
        );
        assert_passes("dynamic/torques", PlantModel::Dynamic, theta, spec);
    }
}

#[test]
fn dynamic_simulator_with_force_and_moment() {
    let spec = Spec::exact(
        Period::from_rate(1000.0),
        300,
        PlantInput::ForceMoment {
            force: 2.0,
            moment: 0.0,
        },
        PlantInput::ForceMoment {
            force: 1.0,
            moment: 0.5,
        },
    );
    assert_passes("dynamic/force", PlantModel::Dynamic, 0.3, spec);
}

/// A 1 kHz spec driving forward and turning by wheel speeds.
fn wheel_speeds_spec(periods: usize) -> Spec {
    Spec::exact(
        Period::from_rate(1000.0),
        periods,
        PlantInput::WheelSpeeds {
            right: 2.0,
            left: 2.0,
        },
        PlantInput::WheelSpeeds {
            right: 3.0,
            left: 1.0,
        },
    )
}

#[test]
fn kinematic_simulator_with_wheel_speeds() {
    let spec = wheel_speeds_spec(300);
    assert_passes("kinematic/speeds", PlantModel::Kinematic, 1.0, spec);
}

/// The simulator with one rule of the contract broken, or bent.
mod broken {
    use super::*;
    use rtdrive_loop::backend::{BackendError, BackendInfo, PlantBackend, Sample, StartContext};

    /// When `safe_stop` reaches the drive.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum Stop {
        /// At once, as the contract says.
        Now,
        /// After this many periods (a bus, a braking velocity loop, an unscheduled emulator).
        After(usize),
        /// Never.
        Never,
    }

    pub struct Broken {
        pub sim: SimulatorBackend,
        pub stop: Stop,
        /// A zero input pushes a little.
        pub creep: bool,
        /// Periods until a pending `safe_stop` reaches the drive.
        pending: Option<usize>,
    }

    impl Broken {
        pub fn new(model: PlantModel, stop: Stop, creep: bool) -> Self {
            Broken {
                sim: SimulatorBackend::new(ROBOT, model, at_rest(0.0)),
                stop,
                creep,
                pending: None,
            }
        }
    }

    impl PlantBackend for Broken {
        fn name(&self) -> &'static str {
            "broken"
        }
        fn info(&self) -> BackendInfo {
            self.sim.info()
        }
        fn start(&mut self, ctx: &StartContext) -> Result<Sample, BackendError> {
            self.sim.start(ctx)
        }
        fn apply(&mut self, input: &PlantInput) -> Result<(), BackendError> {
            self.pending = None;
            if self.creep && input.components() == [0.0, 0.0] {
                return self.sim.apply(&PlantInput::WheelTorques {
                    right: 1e-6,
                    left: 1e-6,
                });
            }
            self.sim.apply(input)
        }
        fn advance(&mut self, period: Period) -> Result<(), BackendError> {
            match self.pending {
                Some(0) => {
                    self.sim.safe_stop();
                    self.pending = None;
                }
                Some(n) => self.pending = Some(n - 1),
                None => {}
            }
            self.sim.advance(period)
        }
        fn sample(&mut self) -> Result<Sample, BackendError> {
            self.sim.sample()
        }
        fn safe_stop(&mut self) {
            match self.stop {
                Stop::Now => self.sim.safe_stop(),
                Stop::After(n) if self.pending.is_none() => self.pending = Some(n),
                Stop::After(_) | Stop::Never => {}
            }
        }
    }

    /// The checks `make` fails on `spec`.
    pub fn failing(spec: &Spec, make: impl Fn() -> Broken) -> Vec<&'static str> {
        run_all(make, spec)
            .into_iter()
            .filter(|o| o.result.is_err())
            .map(|o| o.check)
            .collect()
    }
}

/// The suite is not vacuous: a backend that ignores `safe_stop` or drifts at rest fails it.
#[test]
fn the_suite_catches_broken_backends() {
    use broken::{failing, Broken, Stop};
    let spec = Spec::exact(
        Period::from_rate(1000.0),
        100,
        PlantInput::WheelTorques {
            right: 0.2,
            left: 0.2,
        },
        PlantInput::WheelTorques {
            right: 0.3,
            left: -0.1,
        },
    );
    let dynamic = |stop, creep| failing(&spec, || Broken::new(PlantModel::Dynamic, stop, creep));
    assert_eq!(dynamic(Stop::Now, false), Vec::<&str>::new());
    assert_eq!(
        dynamic(Stop::Never, false),
        vec!["safe_stop_zeroes_the_effect"]
    );
    assert!(dynamic(Stop::Now, true).contains(&"zero_input_keeps_rest"));
}

/// A speed drive whose first sample after `safe_stop` was measured before the zero goal took
/// effect (a bus write still on the wire, an emulator the host did not schedule) passes; one
/// still moving a period later, or never stopping, fails.
#[test]
fn a_speed_drive_may_stop_one_period_after_safe_stop_but_not_two() {
    use broken::{failing, Broken, Stop};
    let spec = wheel_speeds_spec(100);
    let kinematic = |stop| failing(&spec, || Broken::new(PlantModel::Kinematic, stop, false));
    assert_eq!(kinematic(Stop::Now), Vec::<&str>::new());
    assert_eq!(kinematic(Stop::After(1)), Vec::<&str>::new());
    assert_eq!(
        kinematic(Stop::After(2)),
        vec!["safe_stop_zeroes_the_effect"]
    );
    assert_eq!(kinematic(Stop::Never), vec!["safe_stop_zeroes_the_effect"]);
}
