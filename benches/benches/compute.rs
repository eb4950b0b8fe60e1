//! Compute cost inside one control cycle: one `step` of each law, one plant period.
//! Target: under 1 µs per law step.

use criterion::{criterion_group, criterion_main, Criterion};
use rtdrive_benches::scenario;
use rtdrive_control::scenario::Variant;
use rtdrive_control::{Measurement, Unicycle};
use std::hint::black_box;

fn law_steps(c: &mut Criterion) {
    let mut group = c.benchmark_group("law_step");
    let cases = [
        (
            "kinematic_adaptive_6.1",
            "parking-velocity-limits.toml",
            Variant::Adaptive,
        ),
        (
            "kinematic_adaptive_q_6.1",
            "parking-velocity-limits.toml",
            Variant::AdaptiveQ,
        ),
        (
            "dynamic_adaptive_6.2",
            "dynamic-adaptive.toml",
            Variant::Adaptive,
        ),
        (
            "dynamic_actuator_adaptive_6.3si",
            "dynamic-actuator-adaptive-si.toml",
            Variant::Adaptive,
        ),
        (
            "tracking_switching_6.4",
            "tracking-bounded-torque.toml",
            Variant::Switching,
        ),
        (
            "tracking_backstepping_6.4",
            "tracking-bounded-torque.toml",
            Variant::Backstepping,
        ),
    ];
    for (name, file, variant) in cases {
        let mut s = scenario(file);
        s.variant = variant;
        let setup = s.build().unwrap();
        let mut controller = setup.controller.clone();
        let st = setup.initial_state;
        let m = Measurement {
            t: 0.0,
            x: st.x,
            y: st.y,
            theta: st.theta,
            v: st.v,
            omega: st.omega,
        };
        group.bench_function(name, |b| {
            b.iter(|| {
                let out = controller.step(black_box(&m));
                black_box(setup.limits.enforce(out.input))
            })
        });
    }
    group.finish();
}

fn plant_periods(c: &mut Criterion) {
    let mut group = c.benchmark_group("plant_period");
    for (name, file, rate) in [
        ("kinematic_1khz", "parking-velocity-limits.toml", 1000.0),
        ("dynamic_1khz", "tracking-bounded-torque.toml", 1000.0),
        (
            "dynamic_100hz_10_substeps",
            "tracking-bounded-torque.toml",
            100.0,
        ),
    ] {
        let setup = scenario(file).build().unwrap();
        let input = setup.controller.safe_input();
        let mut plant = Unicycle::new(setup.robot, setup.plant_model, setup.initial_state);
        let dt = 1.0 / rate;
        group.bench_function(name, |b| {
            b.iter(|| {
                plant.set_state(setup.initial_state);
                plant.advance(black_box(&input), dt).unwrap();
                black_box(plant.state())
            })
        });
    }
    group.finish();
}

criterion_group!(benches, law_steps, plant_periods);
criterion_main!(benches);
