//! The backend conformance suite (`rtdrive_loop::conformance`) run against the simulator, for
//! each model and input kind it takes. A hardware bridge runs the same suite against its
//! hardware-in-the-loop fake.

use rtdrive_control::plant::PlantModel;
use rtdrive_control::{PlantInput, PlantState, RobotParams};
use rtdrive_loop::backend::{Period, SimulatorBackend};
use rtdrive_loop::conformance::{checks, run_all, Spec};
use rtdrive_loop::stop::StopConfig;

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

/// The plant core's stop for `ROBOT` commanding `kind`'s input kind.
fn stop_of(kind: PlantInput) -> StopConfig {
    StopConfig::for_robot(&ROBOT, kind.zero_like(), 0.05)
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
        let forward = PlantInput::WheelTorques {
            right: 0.2,
            left: 0.2,
        };
        let turn = PlantInput::WheelTorques {
            right: 0.3,
            left: -0.1,
        };
        let mut spec = Spec::exact(
            Period::from_rate(rate),
            200,
            forward,
            turn,
            stop_of(forward),
        );
        spec.hold_tolerance_m = 1e-4;
        assert_passes("dynamic/torques", PlantModel::Dynamic, theta, spec);
    }
}

#[test]
fn dynamic_simulator_with_force_and_moment() {
    let forward = PlantInput::ForceMoment {
        force: 2.0,
        moment: 0.0,
    };
    let turn = PlantInput::ForceMoment {
        force: 1.0,
        moment: 0.5,
    };
    let mut spec = Spec::exact(
        Period::from_rate(1000.0),
        300,
        forward,
        turn,
        stop_of(forward),
    );
    spec.hold_tolerance_m = 1e-4;
    assert_passes("dynamic/force", PlantModel::Dynamic, 0.3, spec);
}

/// A 1 kHz spec driving forward and turning by wheel speeds.
fn wheel_speeds_spec(periods: usize) -> Spec {
    let forward = PlantInput::WheelSpeeds {
        right: 2.0,
        left: 2.0,
    };
    let turn = PlantInput::WheelSpeeds {
        right: 3.0,
        left: 1.0,
    };
    let mut spec = Spec::exact(
        Period::from_rate(1000.0),
        periods,
        forward,
        turn,
        stop_of(forward),
    );
    spec.hold_tolerance_m = 1e-4;
    spec
}

#[test]
fn kinematic_simulator_with_wheel_speeds() {
    let spec = wheel_speeds_spec(300);
    assert_passes("kinematic/speeds", PlantModel::Kinematic, 1.0, spec);
}

/// The simulator with one rule of the contract broken.
mod broken {
    use super::*;
    use rtdrive_loop::backend::{BackendError, BackendInfo, PlantBackend, Sample, StartContext};

    /// Which rule is broken.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum Flaw {
        /// None: the simulator as it is.
        None,
        /// `disable` does nothing: the drives keep their torque.
        DisableIgnored,
        /// A zero input pushes a little.
        Creep,
        /// The wheel angles stay at zero (a bridge that forgot its encoders' positions).
        FrozenAngles,
    }

    pub struct Broken {
        pub sim: SimulatorBackend,
        pub flaw: Flaw,
    }

    impl Broken {
        pub fn new(model: PlantModel, flaw: Flaw) -> Self {
            Broken {
                sim: SimulatorBackend::new(ROBOT, model, at_rest(0.0)),
                flaw,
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
            let mut s = self.sim.start(ctx)?;
            if self.flaw == Flaw::FrozenAngles {
                s.wheel_angles = [0.0; 2];
            }
            Ok(s)
        }
        fn apply(&mut self, input: &PlantInput) -> Result<(), BackendError> {
            if self.flaw == Flaw::Creep && input.components() == [0.0, 0.0] {
                return self.sim.apply(&PlantInput::WheelTorques {
                    right: 1e-6,
                    left: 1e-6,
                });
            }
            self.sim.apply(input)
        }
        fn advance(&mut self, period: Period) -> Result<(), BackendError> {
            self.sim.advance(period)
        }
        fn sample(&mut self) -> Result<Sample, BackendError> {
            let mut s = self.sim.sample()?;
            if self.flaw == Flaw::FrozenAngles {
                s.wheel_angles = [0.0; 2];
            }
            Ok(s)
        }
        fn disable(&mut self) {
            if self.flaw != Flaw::DisableIgnored {
                self.sim.disable()
            }
        }
        fn enable(&mut self) -> Result<(), BackendError> {
            self.sim.enable()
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

/// The suite is not vacuous: a backend that ignores `disable`, pushes under the zero input or
/// reports no wheel angles fails it, each in the checks that say so.
#[test]
fn the_suite_catches_broken_backends() {
    use broken::{failing, Broken, Flaw};
    let forward = PlantInput::WheelTorques {
        right: 0.2,
        left: 0.2,
    };
    let turn = PlantInput::WheelTorques {
        right: 0.3,
        left: -0.1,
    };
    let mut spec = Spec::exact(
        Period::from_rate(1000.0),
        100,
        forward,
        turn,
        stop_of(forward),
    );
    spec.hold_tolerance_m = 1e-4;
    let dynamic = |flaw| failing(&spec, || Broken::new(PlantModel::Dynamic, flaw));
    assert_eq!(dynamic(Flaw::None), Vec::<&str>::new());
    assert_eq!(
        dynamic(Flaw::DisableIgnored),
        vec!["disable_cuts_the_effort"]
    );
    assert!(dynamic(Flaw::Creep).contains(&"zero_input_keeps_rest"));
    assert_eq!(
        dynamic(Flaw::FrozenAngles),
        vec![
            "wheel_angles_follow_wheel_speeds",
            "controlled_stop_comes_to_rest_within_its_bound_and_holds"
        ]
    );
    let speeds = wheel_speeds_spec(100);
    let kinematic = |flaw| failing(&speeds, || Broken::new(PlantModel::Kinematic, flaw));
    assert_eq!(kinematic(Flaw::None), Vec::<&str>::new());
    assert_eq!(
        kinematic(Flaw::DisableIgnored),
        vec!["disable_cuts_the_effort"]
    );
}
