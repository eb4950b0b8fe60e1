//! Every law's `step` (the projected update of `[adaptation]` included), the limit enforcement,
//! the plant period (with or without a loop delay), the measurement noise and the goal schedule
//! allocate nothing: they run inside the real-time cycle, and so do velocity commands and the
//! reference generator they drive. A counting global allocator proves it.

mod common;

use common::repo_path;
use rtdrive_control::delay::{DelayLine, LoopDelay};
use rtdrive_control::goals::in_goal_frame;
use rtdrive_control::scenario::{AdaptationSection, Scenario, Variant};
use rtdrive_control::{Measurement, Unicycle};
use rtdrive_rt::alloc_counter::{count_allocations, CountingAllocator};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator::new();

fn scenario(file: &str, variant: Option<Variant>) -> Scenario {
    let text = std::fs::read_to_string(repo_path(&format!("config/{file}"))).unwrap();
    let mut s: Scenario = toml::from_str(&text).unwrap();
    if let Some(v) = variant {
        s.variant = v;
    }
    s
}

#[test]
fn law_steps_and_plant_periods_allocate_nothing() {
    let cases = [
        ("parking-velocity-limits.toml", Some(Variant::Adaptive)),
        ("parking-velocity-limits.toml", Some(Variant::AdaptiveQ)),
        ("parking-velocity-limits.toml", Some(Variant::Native)),
        ("parking-velocity-limits.toml", Some(Variant::Ideal)),
        ("dynamic-adaptive.toml", Some(Variant::Adaptive)),
        ("dynamic-adaptive.toml", Some(Variant::Native)),
        ("dynamic-actuator-adaptive.toml", Some(Variant::Adaptive)),
        ("dynamic-actuator-adaptive-si.toml", None),
        ("tracking-bounded-torque.toml", Some(Variant::Switching)),
        ("tracking-bounded-torque.toml", Some(Variant::Backstepping)),
        // Projected estimates (SPEC §7.3).
        ("dynamixel-regulation.toml", None),
        ("long-run-regulation.toml", None),
    ];
    assert!(
        count_allocations(|| drop(Vec::<u8>::with_capacity(16))) > 0,
        "the counter counts"
    );
    for (file, variant) in cases {
        let setup = scenario(file, variant).build().unwrap();
        let mut controller = setup.controller.clone();
        let mut plant = Unicycle::new(setup.robot, setup.plant_model, setup.initial_state);
        let dt = setup.period();
        let mut switches = 0;
        let allocations = count_allocations(|| {
            for k in 0..6000 {
                let s = plant.state();
                let m = Measurement {
                    t: k as f64 * dt,
                    x: s.x,
                    y: s.y,
                    theta: s.theta,
                    v: s.v,
                    omega: s.omega,
                };
                let out = controller.step(&m);
                switches += out.switch.is_some() as u32;
                let (input, _) = setup.limits.enforce(out.input);
                let _ = std::hint::black_box(controller.estimates());
                plant.advance(&input, dt).unwrap();
            }
        });
        assert_eq!(allocations, 0, "{file} {variant:?}");
        // The same with a loop delay of 1.5 periods (SPEC §7.1): the delay line is an array.
        let mut controller = setup.controller.clone();
        let mut plant = Unicycle::new(setup.robot, setup.plant_model, setup.initial_state);
        let delay = LoopDelay::new(1.5 * dt, setup.rate_hz).unwrap();
        let mut line = DelayLine::new(delay, controller.safe_input());
        let allocations = count_allocations(|| {
            for k in 0..6000 {
                let s = plant.state();
                let m = Measurement {
                    t: k as f64 * dt,
                    x: s.x,
                    y: s.y,
                    theta: s.theta,
                    v: s.v,
                    omega: s.omega,
                };
                let (input, _) = setup.limits.enforce(controller.step(&m).input);
                line.set(input);
                let _ = std::hint::black_box(line.acting_at_start());
                line.advance(&mut plant, dt).unwrap();
            }
        });
        assert_eq!(allocations, 0, "{file} {variant:?} delayed");
        if setup.variant == Variant::Switching {
            assert_eq!(switches, 1, "the switching path ran too");
        }
    }
}

/// The projected update where it acts: estimates that sit on their bounds for most of the run,
/// measured through noise and encoder steps, sent to a new goal every second, in the order of
/// `sim::run` (and of the control cycle).
#[test]
fn projected_steps_noisy_measurements_and_goal_switches_allocate_nothing() {
    let mut kinematic = scenario("parking-velocity-limits.toml", None);
    // Bounds tight around 6.1's truth (R 100, L 500) while the estimates start at (190, 150):
    // the projection holds them from the first step.
    kinematic.estimate.wheel_radius = Some(120.0);
    kinematic.estimate.axle_length = Some(400.0);
    kinematic.adaptation = Some(AdaptationSection {
        projection: true,
        wheel_radius: Some([80.0, 120.0]),
        axle_length: Some([400.0, 600.0]),
        mass: None,
        inertia: None,
        boundary_layer: None,
    });
    let mut long_run = scenario("long-run-regulation.toml", None);
    for (i, g) in long_run.goals.iter_mut().enumerate() {
        g.t = 1.0 + i as f64;
    }
    for s in [kinematic, long_run] {
        let setup = s.build().unwrap();
        let mut controller = setup.controller.clone();
        let mut plant = Unicycle::new(setup.robot, setup.plant_model, setup.initial_state);
        let mut goals = setup.goals.clone();
        let mut goal = rtdrive_control::goals::ORIGIN;
        let dt = setup.period();
        let mut switched = 0;
        let allocations = count_allocations(|| {
            for k in 0..12_000u64 {
                let t = k as f64 * dt;
                let truth = plant.state();
                let seen = setup.noise.map_or(truth, |n| n.measure(k, &truth).state);
                if let Some(g) = goals.update(t).filter(|g| *g != goal) {
                    goal = g;
                    switched += 1;
                    let p = in_goal_frame(&goal, seen.x, seen.y, seen.theta);
                    controller.restart_lift(p);
                }
                let p = in_goal_frame(&goal, seen.x, seen.y, seen.theta);
                let m = Measurement {
                    t,
                    x: p.x,
                    y: p.y,
                    theta: p.theta,
                    v: seen.v,
                    omega: seen.omega,
                };
                let (input, _) = setup.limits.enforce(controller.step(&m).input);
                let _ = std::hint::black_box(controller.estimates());
                plant.advance(&input, dt).unwrap();
            }
        });
        assert_eq!(allocations, 0, "{}", setup.name);
        let held: u64 = controller.on_bounds().lower.iter().sum::<u64>()
            + controller.on_bounds().upper.iter().sum::<u64>();
        assert!(held > 0, "{}: the projection never acted", setup.name);
        if !setup.goals.is_empty() {
            assert!(switched >= 10, "{}: {switched} goal switches", setup.name);
        }
    }
}

/// Velocity commands received by plant time and the reference they generate, stepped by the
/// tracking laws, in the order of `sim::run`: nothing allocates, the command timeout included.
#[test]
fn velocity_commands_and_their_reference_allocate_nothing() {
    for variant in [Variant::Switching, Variant::Backstepping] {
        let setup = scenario("tracking-velocity-commands.toml", Some(variant))
            .build()
            .unwrap();
        let mut controller = setup.controller.clone();
        let mut plant = Unicycle::new(setup.robot, setup.plant_model, setup.initial_state);
        let mut commands = setup.commands.clone();
        let dt = setup.period();
        let mut received = 0;
        let allocations = count_allocations(|| {
            for k in 0..setup.steps {
                let t = k as f64 * dt;
                if let Some(twist) = commands.due(t) {
                    controller.command_velocity(twist).unwrap();
                    received += 1;
                }
                let s = plant.state();
                let m = Measurement {
                    t,
                    x: s.x,
                    y: s.y,
                    theta: s.theta,
                    v: s.v,
                    omega: s.omega,
                };
                let (input, _) = setup.limits.enforce(controller.step(&m).input);
                plant.advance(&input, dt).unwrap();
            }
        });
        assert_eq!(allocations, 0, "{variant:?}");
        assert_eq!(received, setup.commands.commands().len());
        let g = controller.velocity_reference().unwrap();
        assert_eq!(
            g.timeouts(),
            1,
            "the last command timed out inside the counted loop"
        );
    }
}
