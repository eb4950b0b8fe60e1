//! Loading the shipped scenarios, and the error for each class of bad input: every message must
//! name the file, the key and what the key allows.

use rtdrive_config::{load, load_with_overrides, ConfigError, DEMO_SCENARIO};
use std::path::{Path, PathBuf};

const NO_OVERRIDES: &[&str] = &[];
/// Files in config/ that are not scenarios.
const NOT_SCENARIOS: &[&str] = &["service.toml", "robot-dynamixel.toml"];

fn config_dir() -> PathBuf {
    rtdrive_testkit::repo_path("config")
}

/// Writes `text` to a fresh file in this process's temp directory.
fn write_temp(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("rtdrive-config-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// The demo scenario with one line replaced (the line must exist).
fn demo_with(name: &str, from: &str, to: &str) -> PathBuf {
    assert!(
        DEMO_SCENARIO.contains(from),
        "demo scenario has no `{from}`"
    );
    write_temp(name, &DEMO_SCENARIO.replacen(from, to, 1))
}

/// Asserts the error names the file and the key, and that its text contains `expected`.
fn assert_key_error(err: ConfigError, path: &Path, key: &str, expected: &str) {
    let msg = err.to_string();
    let prefix = format!("{}: key `{key}`: ", path.display());
    assert!(
        msg.starts_with(&prefix),
        "`{msg}` does not start with `{prefix}`"
    );
    assert!(
        msg.contains(expected),
        "`{msg}` does not contain `{expected}`"
    );
    assert_eq!(err.key(), Some(key));
    assert_eq!(err.file(), path.display().to_string());
}

#[test]
fn every_shipped_scenario_loads_and_builds() {
    let mut count = 0;
    for entry in std::fs::read_dir(config_dir()).unwrap() {
        let path = entry.unwrap().path();
        let is_scenario = path.extension().is_some_and(|e| e == "toml")
            && !NOT_SCENARIOS
                .iter()
                .any(|n| path.file_name().is_some_and(|f| f == *n));
        if is_scenario {
            let loaded = load(&path).unwrap_or_else(|e| panic!("{e}"));
            assert!(loaded.setup.steps > 0, "{}", path.display());
            assert_eq!(loaded.source, path.display().to_string());
            count += 1;
        }
    }
    assert!(count >= 6, "found only {count} scenarios");
}

#[test]
fn the_demo_scenario_is_the_tracking_file() {
    let file = std::fs::read_to_string(config_dir().join("tracking-bounded-torque.toml")).unwrap();
    assert_eq!(DEMO_SCENARIO, file);
    let loaded = rtdrive_config::load_str(DEMO_SCENARIO, "demo", NO_OVERRIDES).unwrap();
    assert_eq!(loaded.setup.law.as_str(), "tracking");
}

#[test]
fn unknown_key_lists_the_allowed_keys() {
    let path = demo_with("unknown.toml", "mass = 5.0", "mass = 5.0\nmas = 5.0");
    let err = load(&path).unwrap_err();
    assert_key_error(
        err,
        &path,
        "robot.mas",
        "unknown key (allowed: wheel_radius, axle_length, mass, inertia, wheel_viscous_friction, \
         wheel_coulomb_friction)",
    );
}

#[test]
fn missing_required_key_is_named() {
    let path = demo_with("no-radius.toml", "wheel_radius = 0.1", "");
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "robot.wheel_radius",
        "missing",
    );
    // Optional in the schema, required by the law: caught by the validation.
    let path = demo_with("no-mass.toml", "mass = 5.0", "");
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "robot.mass",
        "missing: law `tracking` requires it",
    );
    let path = demo_with("no-law.toml", "law = \"tracking\"", "");
    assert_key_error(load(&path).unwrap_err(), &path, "law", "missing");
}

#[test]
fn nan_is_out_of_range() {
    let path = demo_with("nan.toml", "inertia = 1.0", "inertia = nan");
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "robot.inertia",
        "must be in (0, inf), got NaN",
    );
}

#[test]
fn non_positive_mass_and_wheel_radius_are_out_of_range() {
    let path = demo_with("mass.toml", "mass = 5.0", "mass = -1");
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "robot.mass",
        "must be in (0, inf), got -1",
    );
    let path = demo_with("mass0.toml", "mass = 5.0", "mass = 0");
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "robot.mass",
        "must be in (0, inf), got 0",
    );
    let path = demo_with("radius.toml", "wheel_radius = 0.1", "wheel_radius = 0.0");
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "robot.wheel_radius",
        "must be in (0, inf), got 0",
    );
}

#[test]
fn hysteresis_band_must_be_ordered() {
    let path = demo_with("dmin.toml", "d_min = 1.0", "d_min = 3.6");
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "gains.d_min",
        "must be below gains.d_max = 3.6, got 3.6",
    );
}

#[test]
fn variant_must_belong_to_the_law() {
    let path = demo_with(
        "variant.toml",
        "variant = \"switching\"",
        "variant = \"native\"",
    );
    let err = load(&path).unwrap_err();
    assert_key_error(err, &path, "variant", "(allowed: switching, backstepping)");
    let path = demo_with("law.toml", "law = \"tracking\"", "law = \"trackin\"");
    let err = load(&path).unwrap_err();
    assert_key_error(
        err,
        &path,
        "law",
        "unknown value `trackin` (allowed: kinematic, dynamic, dynamic_actuator, tracking)",
    );
}

#[test]
fn wrong_types_say_what_was_expected() {
    let path = demo_with("type.toml", "rate_hz = 1000", "rate_hz = \"fast\"");
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "rate_hz",
        "expected a number, got a string (\"fast\")",
    );
    let path = demo_with("table.toml", "[robot]", "robot = 3\n[robot_]");
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "robot",
        "expected a table (keys: wheel_radius,",
    );
    let path = write_temp(
        "kb.toml",
        &std::fs::read_to_string(config_dir().join("dynamic-adaptive.toml")).unwrap(),
    );
    let err = load_with_overrides(&path, &["gains.kb=[1, \"x\"]"]).unwrap_err();
    assert_key_error(err, &path, "gains.kb[1]", "expected a number, got a string");
    let err = load_with_overrides(&path, &["gains.kb=[1, 2, 3]"]).unwrap_err();
    assert_key_error(
        err,
        &path,
        "gains.kb",
        "expected an array of length 2, got 3 element(s)",
    );
}

#[test]
fn syntax_errors_give_line_and_column() {
    let path = write_temp("syntax.toml", "scenario = \"x\"\nrate_hz = = 3\n");
    let msg = load(&path).unwrap_err().to_string();
    assert!(
        msg.starts_with(&format!("{}: line 2, column ", path.display())),
        "{msg}"
    );
    assert!(msg.contains("invalid TOML"), "{msg}");
}

#[test]
fn unreadable_file_gives_the_os_error() {
    let path = std::env::temp_dir().join(format!(
        "rtdrive-config-missing-{}.toml",
        std::process::id()
    ));
    let msg = load(&path).unwrap_err().to_string();
    assert!(
        msg.starts_with(&format!("{}: cannot read: ", path.display())),
        "{msg}"
    );
    assert!(msg.contains("os error"), "{msg}");
}

#[test]
fn bad_override_syntax_is_an_error() {
    let path = write_temp("ok.toml", DEMO_SCENARIO);
    for (bad, expected) in [
        ("rate_hz", "expected KEY=VALUE"),
        ("=100", "empty KEY"),
        ("gains..sigma=1", "empty segment"),
    ] {
        let msg = load_with_overrides(&path, &[bad]).unwrap_err().to_string();
        assert_eq!(
            msg.split(": ").next(),
            Some(path.display().to_string().as_str()),
            "{msg}"
        );
        assert!(
            msg.contains(&format!("override `{bad}`")) && msg.contains(expected),
            "{msg}"
        );
    }
    let err = load_with_overrides(&path, &["rate_hz.x=1"]).unwrap_err();
    assert_key_error(err, &path, "rate_hz", "not a table");
}

#[test]
fn overrides_change_values() {
    let path = config_dir().join("tracking-bounded-torque.toml");
    let loaded = load_with_overrides(
        &path,
        &["rate_hz=100", "initial.x=-10", "variant=backstepping"],
    )
    .unwrap();
    assert_eq!(loaded.setup.rate_hz, 100.0);
    assert_eq!(loaded.setup.steps, 2500);
    assert_eq!(loaded.scenario.initial.x, Some(-10.0));
    assert_eq!(loaded.setup.initial_state.x, -10.0);
    assert_eq!(loaded.setup.variant.as_str(), "backstepping");
    // A value of a string key stays a string even when it reads as a number.
    let loaded = load_with_overrides(&path, &["scenario=6.4"]).unwrap();
    assert_eq!(loaded.scenario.scenario, "6.4");
    // Overrides apply in order; an override is validated like the file.
    let err = load_with_overrides(&path, &["robot.mass=2", "robot.mass=-2"]).unwrap_err();
    assert_key_error(err, &path, "robot.mass", "must be in (0, inf), got -2");
}

#[test]
fn overrides_create_keys_and_tables() {
    let path = config_dir().join("tracking-bounded-torque.toml");
    // The tracking file has no [estimate] table and no gains.lambda.
    let loaded = load_with_overrides(&path, &["estimate.mass=3", "gains.lambda=0.5"]).unwrap();
    assert_eq!(loaded.scenario.estimate.mass, Some(3.0));
    assert_eq!(loaded.scenario.gains.lambda, Some(0.5));
    let loaded = load_with_overrides(&path, &["limits.tau_wheel_max=7"]).unwrap();
    assert_eq!(loaded.setup.limits.tau_wheel_max, Some(7.0));
}

#[test]
fn overrides_parse_arrays() {
    let path = config_dir().join("dynamic-adaptive.toml");
    let loaded =
        load_with_overrides(&path, &["gains.kb=[2, 3.5]", "gains.gamma_d = [ 1e-1, 4 ]"]).unwrap();
    assert_eq!(loaded.scenario.gains.kb, Some([2.0, 3.5]));
    assert_eq!(loaded.scenario.gains.gamma_d, Some([0.1, 4.0]));
}

#[test]
fn the_scenario_digest_depends_on_values_not_on_formatting() {
    let a = rtdrive_config::load_str(DEMO_SCENARIO, "demo", NO_OVERRIDES).unwrap();
    // The same scenario without comments and blank lines, and with `rate_hz` written as a float
    // expression of the same value: the same digest.
    let plain: String = DEMO_SCENARIO
        .lines()
        .map(|l| l.split('#').next().unwrap().trim_end())
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("\n");
    let b = rtdrive_config::load_str(&plain, "plain", NO_OVERRIDES).unwrap();
    assert_eq!(a.digest(), b.digest());
    // An override that sets the value already in force changes nothing either.
    let rate = a.setup.rate_hz;
    let c = rtdrive_config::load_str(DEMO_SCENARIO, "demo", &[format!("rate_hz={rate}")]).unwrap();
    assert_eq!(a.digest(), c.digest());
    // Any value that differs, even by one ulp, gives another digest.
    let r = a.scenario.robot.wheel_radius;
    let next = f64::from_bits(r.to_bits() + 1);
    let d = rtdrive_config::load_str(
        DEMO_SCENARIO,
        "demo",
        &[format!("robot.wheel_radius={next:?}")],
    )
    .unwrap();
    assert_ne!(a.digest(), d.digest());
}

#[test]
fn loop_delay_is_read_from_the_loop_table_and_checked_against_its_range() {
    let path = config_dir().join("dynamic-adaptive.toml");
    let loaded = load(&path).unwrap();
    assert_eq!(loaded.setup.delay_us, 0.0);
    assert!(loaded.setup.delay.is_zero());
    let loaded = load_with_overrides(&path, &["loop.delay_us=1500"]).unwrap();
    assert_eq!(loaded.setup.delay_us, 1500.0);
    assert_eq!(loaded.setup.delay.periods(), 1);
    // In the file, as a table.
    let text = format!("{DEMO_SCENARIO}\n[loop]\ndelay_us = 250\n");
    let file = write_temp("delay.toml", &text);
    let loaded = load(&file).unwrap();
    assert_eq!(loaded.setup.delay.periods(), 0);
    assert!((loaded.setup.delay.offset_s() - 250e-6).abs() < 1e-15);
    for (bad, shown) in [
        ("-1", "-1"),
        ("nan", "NaN"),
        ("inf", "inf"),
        ("40001", "40001"),
    ] {
        let err = load_with_overrides(&path, &["rate_hz=200", &format!("loop.delay_us={bad}")])
            .unwrap_err();
        assert_key_error(
            err,
            &path,
            "loop.delay_us",
            &format!("must be in [0, 40000] µs (0 to 8 periods at rate_hz = 200), got {shown}"),
        );
    }
    let err = load_with_overrides(&path, &["loop.delay=1"]).unwrap_err();
    assert_eq!(err.key(), Some("loop.delay"));
}

#[test]
fn the_dynamixel_service_file_loads_without_the_tick_window_and_bad_values_name_their_key() {
    use rtdrive_config::service::BackendKind;
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/robot-dynamixel.toml");
    let s = rtdrive_config::load_service(Some(&path), &[] as &[&str]).unwrap();
    assert_eq!(s.plant.backend, BackendKind::Dynamixel);
    let d = s.plant.dynamixel.as_ref().unwrap();
    assert_eq!((d.baud, d.right_id, d.left_id), (4_000_000, 1, 2));
    // The bridge publishes after its bus transaction, not at the tick: no controller window
    // there, the plant's stays (docs/runtime.md, "Poll windows"); the rest as service.toml.
    let t = s.timing(1000.0);
    assert_eq!((t.state_poll_lead_ns, t.state_poll_ns), (0, 0));
    assert_eq!(s.plant_timing(1000.0).command_poll_ns, 50_000);
    assert_eq!(s.controller.rt.cpu, Some(1));
    for (set, key) in [
        ("plant.dynamixel.baud=12345", "plant.dynamixel.baud"),
        ("plant.dynamixel.left_id=1", "plant.dynamixel.left_id"),
        ("plant.dynamixel.left_sign=0.5", "plant.dynamixel.left_sign"),
        (
            "plant.dynamixel.bus_watchdog_ms=5",
            "plant.dynamixel.bus_watchdog_ms",
        ),
        (
            "plant.dynamixel.max_torque=-1",
            "plant.dynamixel.max_torque",
        ),
        (
            "plant.dynamixel.pose_max_age_ms=-1",
            "plant.dynamixel.pose_max_age_ms",
        ),
    ] {
        let e = rtdrive_config::load_service(Some(&path), &[set]).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("robot-dynamixel.toml") && text.contains(key),
            "{set}: {text}"
        );
    }
    // The pose keys: file, key and the allowed range.
    for (set, key, range) in [
        (
            "plant.dynamixel.pose_max_rate_hz=5000",
            "plant.dynamixel.pose_max_rate_hz",
            "[1, 1000] Hz",
        ),
        (
            "plant.dynamixel.pose_future_ms=-1",
            "plant.dynamixel.pose_future_ms",
            "[0, 1000] ms",
        ),
        (
            "plant.dynamixel.pose_max_jump_m=0",
            "plant.dynamixel.pose_max_jump_m",
            "(0, 1000] m",
        ),
        (
            "plant.dynamixel.pose_max_jump_rad=4",
            "plant.dynamixel.pose_max_jump_rad",
            "(0, 3.14159] rad",
        ),
        (
            "plant.dynamixel.pose_relocalize_fixes=1",
            "plant.dynamixel.pose_relocalize_fixes",
            "[2, 1000]",
        ),
        (
            "plant.dynamixel.pose_source=\"mocap\\u0007\"",
            "plant.dynamixel.pose_source",
            "at most 128 bytes without control characters",
        ),
    ] {
        let e = rtdrive_config::load_service(Some(&path), &[set]).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("robot-dynamixel.toml") && text.contains(key) && text.contains(range),
            "{set}: {text}"
        );
    }
    let s = rtdrive_config::load_service(
        Some(&path),
        &[
            "plant.dynamixel.pose_source=\"mocap\"",
            "plant.dynamixel.pose_relocalize_fixes=3",
        ],
    )
    .unwrap();
    let d = s.plant.dynamixel.unwrap();
    assert_eq!(
        (d.pose_source.as_str(), d.pose_relocalize_fixes),
        ("mocap", 3)
    );
    let e = rtdrive_config::load_service(Some(&path), &["plant.dynamixel.baud=12345"])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("robot-dynamixel.toml") && e.contains("plant.dynamixel.baud"),
        "{e}"
    );
    // The backend without its table.
    let e = rtdrive_config::load_service(None, &["plant.backend=\"dynamixel\""]).unwrap_err();
    assert!(e.to_string().contains("plant.dynamixel"), "{e}");
}

#[test]
fn a_bus_watchdog_of_zero_is_refused_unless_allowed_and_the_resume_bound_is_at_most_a_wheel_turn() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/robot-dynamixel.toml");
    let e = rtdrive_config::load_service(Some(&path), &["plant.dynamixel.bus_watchdog_ms=0"])
        .unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("robot-dynamixel.toml")
            && text.contains("plant.dynamixel.bus_watchdog_ms")
            && text.contains("allow_no_bus_watchdog"),
        "{text}"
    );
    let s = rtdrive_config::load_service(
        Some(&path),
        &[
            "plant.dynamixel.bus_watchdog_ms=0",
            "plant.dynamixel.allow_no_bus_watchdog=true",
        ],
    )
    .unwrap();
    let d = s.plant.dynamixel.unwrap();
    assert_eq!(d.bus_watchdog_ms, 0);
    // The resume believes at most one wheel turn of travel (half a turn by default): a power
    // cycle puts Present Position within a turn of anything.
    let r = 0.033;
    let half = d.resume_travel_for_radius(r).unwrap();
    assert!((half - std::f64::consts::PI * r).abs() < 1e-15);
    let mut far = d.clone();
    far.resume_max_travel_m = Some(0.5);
    let (key, problem) = far.resume_travel_for_radius(r).unwrap_err();
    assert_eq!(key, "plant.dynamixel.resume_max_travel_m");
    assert!(problem.contains("one turn"), "{problem}");
    far.resume_max_travel_m = Some(0.1);
    assert_eq!(far.resume_travel_for_radius(r), Ok(0.1));
}

#[test]
fn the_controller_starts_held_by_default_and_its_start_keys_are_checked() {
    use rtdrive_config::service::StartState;
    let s = rtdrive_config::load_service(None, &[] as &[&str]).unwrap();
    assert_eq!(s.controller.start, StartState::Held);
    assert!(!s.controller.resume_after_restart);
    let s = rtdrive_config::load_service(None, &["controller.start=\"active\""]).unwrap();
    assert_eq!(s.controller.start, StartState::Active);
    let e = rtdrive_config::load_service(None, &["controller.start=\"moving\""]).unwrap_err();
    assert!(e.to_string().contains("controller.start"), "{e}");
    let e = rtdrive_config::load_service(None, &["controller.rest_wheel_speed=0"]).unwrap_err();
    assert!(e.to_string().contains("controller.rest_wheel_speed"), "{e}");
}

#[test]
fn recording_caps_are_checked_against_each_other() {
    let path = config_dir().join("service.toml");
    let ok = rtdrive_config::load_service(
        Some(&path),
        &[
            "record.max_bytes=1048576",
            "record.max_total_bytes=10485760",
        ],
    )
    .unwrap();
    assert_eq!(ok.record.max_total_bytes, 10 << 20);
    for sets in [
        // A total cap needs a per-file cap to leave room for the file being written.
        &["record.max_total_bytes=10485760"][..],
        &["record.max_bytes=1048576", "record.max_total_bytes=1048576"][..],
    ] {
        let e = rtdrive_config::load_service(Some(&path), sets).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("service.toml") && text.contains("record.max_total_bytes"),
            "{sets:?}: {text}"
        );
    }
}

#[test]
fn a_zero_lockstep_timeout_is_rejected() {
    let path = config_dir().join("service.toml");
    let e =
        rtdrive_config::load_service(Some(&path), &["plant.lockstep_timeout_ms=0"]).unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("service.toml") && text.contains("plant.lockstep_timeout_ms"),
        "{text}"
    );
}

#[test]
fn a_release_offset_that_cannot_meet_the_plants_tick_is_rejected() {
    let path = config_dir().join("service.toml");
    let offset = |us: &str| {
        rtdrive_config::load_service(
            Some(&path),
            &[
                "controller.release=\"offset\"".to_string(),
                format!("controller.release_offset_us={us}"),
            ],
        )
        .unwrap()
    };
    // 1 kHz: period 1000 µs − guard 50 µs − cycle budget 20 µs.
    assert!(offset("930").validate_timing(1000.0).is_ok());
    let (key, problem) = offset("5000").validate_timing(1000.0).unwrap_err();
    assert_eq!(key, "controller.release_offset_us");
    assert!(
        problem.contains("(0, 930]") && problem.contains("5000"),
        "{problem}"
    );
    assert!(offset("931").validate_timing(1000.0).is_err());
    // 10 kHz: the default quarter period fits, 80 µs does not (100 − 10 − 20).
    let default =
        rtdrive_config::load_service(Some(&path), &["controller.release=\"offset\""]).unwrap();
    assert!(default.validate_timing(10_000.0).is_ok());
    assert!(offset("80").validate_timing(10_000.0).is_err());
    // Released by the state, the offset is not used.
    let on_state = rtdrive_config::load_service(
        Some(&path),
        &[
            "controller.release=\"on_state\"",
            "controller.release_offset_us=5000",
        ],
    )
    .unwrap();
    assert!(on_state.validate_timing(1000.0).is_ok());
}

#[test]
fn poll_windows_default_to_a_bounded_share_of_the_period_and_longer_ones_are_rejected() {
    let path = config_dir().join("service.toml");
    let with = |sets: &[&str]| rtdrive_config::load_service(Some(&path), sets).unwrap();
    // Defaults: lead min(40 µs, period / 10), window min(100 µs, period / 4); plant
    // min(50 µs, period / 4).
    let d = with(&[]);
    let t = d.timing(1000.0);
    assert_eq!((t.state_poll_lead_ns, t.state_poll_ns), (40_000, 100_000));
    assert_eq!(d.plant_timing(1000.0).command_poll_ns, 50_000);
    let t = d.timing(10_000.0);
    assert_eq!((t.state_poll_lead_ns, t.state_poll_ns), (10_000, 25_000));
    assert_eq!(d.plant_timing(10_000.0).command_poll_ns, 25_000);
    assert!(d.validate_timing(10_000.0).is_ok());
    // 0 turns a window off (and its lead with it).
    let off = with(&["controller.state_poll_us=0", "plant.command_poll_us=0"]);
    let t = off.timing(1000.0);
    assert_eq!((t.state_poll_lead_ns, t.state_poll_ns), (0, 0));
    assert_eq!(off.plant_timing(1000.0).command_poll_ns, 0);
    assert!(off.validate_timing(1000.0).is_ok());
    // At most half a period for a window, a quarter for the lead; the error names the key
    // and the range at that rate.
    for (set, key, range) in [
        (
            "controller.state_poll_us=501",
            "controller.state_poll_us",
            "[0, 500]",
        ),
        (
            "controller.state_poll_lead_us=251",
            "controller.state_poll_lead_us",
            "[0, 250]",
        ),
        (
            "plant.command_poll_us=-1",
            "plant.command_poll_us",
            "[0, 500]",
        ),
    ] {
        let (k, problem) = with(&[set]).validate_timing(1000.0).unwrap_err();
        assert_eq!(k, key);
        assert!(
            problem.contains(range) && problem.contains("1000 Hz"),
            "{problem}"
        );
    }
    assert!(with(&["controller.state_poll_us=500"])
        .validate_timing(1000.0)
        .is_ok());
    let (k, _) = with(&["controller.state_poll_us=100"])
        .validate_timing(10_000.0)
        .unwrap_err();
    assert_eq!(
        k, "controller.state_poll_us",
        "100 µs is more than half of 10 kHz's period"
    );
}

#[test]
fn a_scenario_without_the_limits_its_law_commands_is_refused_naming_the_key() {
    // Tracking commands force and moment: both limits are required.
    let path = demo_with("no-tau-v.toml", "tau_v_max = 100.0\n", "");
    let err = load(&path).unwrap_err();
    assert_key_error(err, &path, "limits.tau_v_max", "commands force and moment");
    // A wheel-speed law needs a wheel-speed limit, a wheel-torque law a wheel-torque limit.
    for (file, line, key) in [
        (
            "parking-velocity-limits.toml",
            "wheel_speed_max",
            "limits.wheel_speed_max",
        ),
        (
            "dynamic-actuator-adaptive-si.toml",
            "tau_wheel_max",
            "limits.tau_wheel_max",
        ),
    ] {
        let text = std::fs::read_to_string(config_dir().join(file)).unwrap();
        let kept: String = text
            .lines()
            .filter(|l| !l.starts_with(line))
            .map(|l| format!("{l}\n"))
            .collect();
        assert_ne!(kept, text, "{file} has {line}");
        let path = write_temp(&format!("no-limit-{file}"), &kept);
        let err = load(&path).unwrap_err();
        assert_key_error(err, &path, key, "or `limits.unlimited = true`");
    }
}

#[test]
fn unlimited_runs_without_limits_and_warns_at_every_load() {
    let path = demo_with(
        "unlimited.toml",
        "tau_v_max = 100.0\ntau_omega_max = 50.0\n",
        "unlimited = true\n",
    );
    let loaded = load(&path).unwrap();
    assert_eq!(loaded.setup.limits.tau_v_max, None);
    assert!(
        loaded
            .setup
            .warnings
            .iter()
            .any(|w| w.contains("limits.unlimited = true")
                && w.contains("never run this on hardware")),
        "{:?}",
        loaded.setup.warnings
    );
}

#[test]
fn initial_states_and_references_beyond_any_robot_are_refused() {
    let demo = config_dir().join("tracking-bounded-torque.toml");
    let regulation = config_dir().join("dynamic-adaptive.toml");
    for (path, set, key) in [
        (&demo, "initial.x=1e308", "initial.x"),
        (&demo, "initial.y=-2e6", "initial.y"),
        (&demo, "initial.v=1e5", "initial.v"),
        (&demo, "reference.v=1e300", "reference.v"),
        (&demo, "reference.x=1e7", "reference.x"),
        (&demo, "reference.omega=1e4", "reference.omega"),
        (&regulation, "initial.rho=1e308", "initial.rho"),
    ] {
        let err = load_with_overrides(path, &[set]).unwrap_err();
        assert_key_error(err, path, key, "(the default range (set [workspace]");
    }
}

#[test]
fn a_workspace_bounds_the_initial_state_and_the_reference() {
    let path = config_dir().join("tracking-bounded-torque.toml");
    let ws = [
        "workspace.position_max=20.0",
        "workspace.speed_max=3.0",
        "workspace.yaw_rate_max=2.0",
    ];
    let loaded = load_with_overrides(&path, &ws).unwrap();
    let w = loaded.setup.workspace.unwrap();
    assert_eq!(
        (w.position_max, w.speed_max, w.yaw_rate_max),
        (20.0, 3.0, 2.0)
    );
    fn with<'a>(ws: &[&'a str], extra: &'a str) -> Vec<&'a str> {
        [ws, &[extra]].concat()
    }
    let err = load_with_overrides(&path, &with(&ws, "initial.x=25")).unwrap_err();
    assert_key_error(
        err,
        &path,
        "initial.x",
        "must be in [-20, 20] ([workspace]), got 25",
    );
    let err = load_with_overrides(&path, &with(&ws, "reference.v=3.5")).unwrap_err();
    assert_key_error(
        err,
        &path,
        "reference.v",
        "must be in [-3, 3] ([workspace]), got 3.5",
    );
    let err = load_with_overrides(&path, &with(&ws, "workspace.speed_max=0")).unwrap_err();
    assert_key_error(
        err,
        &path,
        "workspace.speed_max",
        "must be in (0, inf), got 0",
    );
}

fn long_run() -> PathBuf {
    config_dir().join("long-run-regulation.toml")
}

/// `long-run-regulation.toml` with `from` replaced by `to` (which must exist).
fn long_run_with(name: &str, from: &str, to: &str) -> PathBuf {
    let text = std::fs::read_to_string(long_run()).unwrap();
    assert!(text.contains(from), "long-run scenario has no `{from}`");
    write_temp(name, &text.replacen(from, to, 1))
}

#[test]
fn physical_bounds_are_converted_into_each_laws_coordinates() {
    use rtdrive_control::projection::Parameter;
    use rtdrive_control::scenario::EstimateKey;
    let loaded = load(long_run()).unwrap();
    let a = loaded.setup.adaptation.expect("[adaptation]");
    assert!(a.projection);
    assert_eq!(a.boundary_layer, 0.1);
    let laws: Vec<_> = a
        .parameters
        .iter()
        .map(|b| b.map(|b| (b.parameter, b.lo, b.hi)))
        .collect();
    // The actuator law estimates (m, I, R, R/L): R/L in [R_lo/L_hi, R_hi/L_lo].
    assert_eq!(
        laws,
        [
            Some((Parameter::Mass, 1.0, 4.0)),
            Some((Parameter::Inertia, 0.01, 0.1)),
            Some((Parameter::WheelRadius, 0.025, 0.045)),
            Some((Parameter::WheelRadiusOverAxle, 0.025 / 0.4, 0.045 / 0.2)),
        ]
    );
    // L̂ = R̂/(R/L)^ stays in the ratio of those intervals, wider than the one configured.
    assert_eq!(a.configured(EstimateKey::AxleLength), Some((0.2, 0.4)));
    assert_eq!(
        a.estimate_bounds(EstimateKey::AxleLength),
        Some((0.025 / (0.045 / 0.2), 0.045 / (0.025 / 0.4)))
    );
    assert_eq!(a.estimate_bounds(EstimateKey::Mass), Some((1.0, 4.0)));
    // The kinematic law estimates (1/R, L/R).
    let path = config_dir().join("parking-velocity-limits.toml");
    let k = load_with_overrides(
        &path,
        &[
            "adaptation.projection=true",
            "adaptation.wheel_radius=[80.0, 200.0]",
            "adaptation.axle_length=[100.0, 600.0]",
        ],
    )
    .unwrap();
    let a = k.setup.adaptation.unwrap();
    let b = a.parameters[0].unwrap();
    assert_eq!(
        (b.parameter, b.lo, b.hi),
        (Parameter::InverseWheelRadius, 1.0 / 200.0, 1.0 / 80.0)
    );
    let b = a.parameters[1].unwrap();
    assert_eq!(
        (b.parameter, b.lo, b.hi),
        (Parameter::AxleOverWheelRadius, 100.0 / 200.0, 600.0 / 80.0)
    );
    assert!(a.parameters[2].is_none() && a.parameters[3].is_none());
    assert_eq!(
        a.estimate_bounds(EstimateKey::WheelRadius),
        Some((1.0 / (1.0 / 80.0), 1.0 / (1.0 / 200.0)))
    );
}

#[test]
fn a_robot_outside_its_own_bounds_is_refused() {
    let path = long_run();
    assert_key_error(
        load_with_overrides(&path, &["robot.mass=5"]).unwrap_err(),
        &path,
        "robot.mass",
        "must lie inside its own bounds adaptation.mass = [1.0, 4.0] (the projection of the \
         estimates assumes the true parameters inside them, SPEC §7.3), got 5.0",
    );
    // Monitoring only, the bounds still describe the robot.
    assert_key_error(
        load_with_overrides(&path, &["robot.inertia=0.2", "adaptation.projection=false"])
            .unwrap_err(),
        &path,
        "robot.inertia",
        "must lie inside its own bounds adaptation.inertia = [0.01, 0.1]",
    );
    // Inside the bounds but in the projection's boundary layer: the argument needs the inner set.
    let err = load_with_overrides(&path, &["robot.mass=1.05"]).unwrap_err();
    assert_key_error(
        err,
        &path,
        "robot.mass",
        "the robot's mass = 1.05 lies outside [1.15, 3.85], its bounds [1.0, 4.0] less the \
         projection's boundary layer (adaptation.boundary_layer = 0.1)",
    );
    assert!(
        load_with_overrides(&path, &["robot.mass=1.05", "adaptation.projection=false"]).is_ok()
    );
    // A ratio the law estimates: R/L from the true R and L against its converted bounds.
    let err = load_with_overrides(
        &path,
        &["robot.wheel_radius=0.044", "robot.axle_length=0.201"],
    )
    .unwrap_err();
    assert_key_error(
        err,
        &path,
        "robot.axle_length",
        "the robot's wheel_radius/axle_length = 0.2189054726368159 lies outside",
    );
}

#[test]
fn projected_estimates_must_start_inside_their_bounds() {
    let path = long_run();
    assert_key_error(
        load_with_overrides(&path, &["estimate.mass=21"]).unwrap_err(),
        &path,
        "estimate.mass",
        "must lie inside adaptation.mass = [1.0, 4.0]: projection = true keeps the estimates \
         there, got 21.0",
    );
    // Unprojected, the bounds only watch.
    assert!(
        load_with_overrides(&path, &["estimate.mass=21", "adaptation.projection=false"]).is_ok()
    );
}

#[test]
fn adaptation_bounds_every_estimate_of_the_law_with_a_physical_interval() {
    let path = long_run_with("no-inertia-bound.toml", "inertia = [0.01, 0.1]", "");
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "adaptation.inertia",
        "missing: law `dynamic_actuator` estimates Î (inertia), and [adaptation] bounds every \
         estimate of the law",
    );
    let path = long_run();
    for (set, key, expected) in [
        (
            "adaptation.mass=[4.0, 1.0]",
            "adaptation.mass",
            "must be [lo, hi] with 0 < lo < hi (a physical interval), got [4.0, 1.0]",
        ),
        (
            "adaptation.wheel_radius=[0.0, 0.04]",
            "adaptation.wheel_radius",
            "with 0 < lo < hi",
        ),
        (
            "adaptation.boundary_layer=1",
            "adaptation.boundary_layer",
            "must be in (0, 1)",
        ),
        (
            "adaptation.projection=maybe",
            "adaptation.projection",
            "expected a boolean",
        ),
    ] {
        assert_key_error(
            load_with_overrides(&path, &[set]).unwrap_err(),
            &path,
            key,
            expected,
        );
    }
    // Bounds that overflow in the law's coordinate (L/R of the kinematic law).
    let path = config_dir().join("parking-velocity-limits.toml");
    let err = load_with_overrides(
        &path,
        &[
            "adaptation.projection=true",
            "adaptation.wheel_radius=[1e-300, 1000.0]",
            "adaptation.axle_length=[1.0, 1e300]",
        ],
    )
    .unwrap_err();
    assert_key_error(
        err,
        &path,
        "adaptation.axle_length",
        "do not convert into a finite interval",
    );
    // The table must say whether it projects.
    let path = config_dir().join("dynamic-adaptive.toml");
    assert_key_error(
        load_with_overrides(&path, &["adaptation.mass=[1.0, 40.0]"]).unwrap_err(),
        &path,
        "adaptation.projection",
        "missing",
    );
    // The tracking law has nothing to bound.
    let path = demo_with(
        "tracking-adaptation.toml",
        "[limits]",
        "[adaptation]\nprojection = true\n\n[limits]",
    );
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "adaptation",
        "law `tracking` estimates no parameters",
    );
}

#[test]
fn noise_is_seeded_and_bounded_by_the_range_of_what_it_blurs() {
    let path = long_run();
    let n = load(&path).unwrap().setup.noise.expect("[noise]");
    assert_eq!((n.seed, n.encoder_steps), (25, Some(4096)));
    assert_eq!((n.wheel_radius, n.axle_length), (0.033, 0.287));
    for (set, key, expected) in [
        (
            "noise.position_std=3",
            "noise.position_std",
            "must be in [0, 2] ([workspace]), got 3",
        ),
        (
            "noise.heading_std=-0.1",
            "noise.heading_std",
            "must be in [0, 3.14",
        ),
        (
            "noise.encoder_steps=0",
            "noise.encoder_steps",
            "must be in [1, 4294967295] counts per wheel revolution, got 0",
        ),
        (
            "noise.encoder_steps=-3",
            "noise.encoder_steps",
            "must be in [1, 4294967295] counts per wheel revolution, got -3",
        ),
        (
            "noise.seed=-1",
            "noise.seed",
            "must be in [0, 9223372036854775807], got -1",
        ),
        (
            "noise.wheel_speed_step=0",
            "noise.wheel_speed_step",
            "must be in (0, inf), got 0",
        ),
    ] {
        assert_key_error(
            load_with_overrides(&path, &[set]).unwrap_err(),
            &path,
            key,
            expected,
        );
    }
    let path = long_run_with("unseeded.toml", "seed = 25", "");
    assert_key_error(load(&path).unwrap_err(), &path, "noise.seed", "missing");
}

#[test]
fn goals_are_in_time_order_inside_the_workspace_and_for_regulation_only() {
    let loaded = load(long_run()).unwrap();
    let goals = loaded.setup.goals.goals();
    assert_eq!(goals.len(), 11);
    assert_eq!(
        (goals[0].t, goals[0].pose.x, goals[0].pose.theta),
        (300.0, 0.5, 0.5)
    );
    assert_eq!(loaded.setup.goal_tolerance, Some(0.01));
    assert!(
        loaded.setup.warnings.is_empty(),
        "{:?}",
        loaded.setup.warnings
    );
    // Ten minutes by --set: the goals after the end are named, not refused.
    let short = load_with_overrides(long_run(), &["rate_hz=10000", "duration_s=600"]).unwrap();
    assert!(
        short.setup.warnings.iter().any(|w| w
            .contains("10 of the 11 [[goals]] come at or after the run's end (duration_s = 600)")),
        "{:?}",
        short.setup.warnings
    );
    let path = long_run_with("goals-out-of-order.toml", "t = 600", "t = 200");
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "goals[1].t",
        "must come after goals[0].t = 300: goals are listed in time order, got 200",
    );
    let path = long_run_with("goal-outside.toml", "x = 0.8", "x = 2.5");
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "goals[3].x",
        "must be in [-2, 2] ([workspace]), got 2.5",
    );
    let path = long_run();
    assert_key_error(
        load_with_overrides(&path, &["goal_tolerance=0"]).unwrap_err(),
        &path,
        "goal_tolerance",
        "must be in (0, inf), got 0",
    );
    let path = demo_with(
        "tracking-goals.toml",
        "[limits]",
        "[[goals]]\nt = 1.0\nx = 1.0\ny = 0.0\ntheta = 0.0\n\n[limits]",
    );
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "goals",
        "law `tracking` follows its [reference]",
    );
}

#[test]
fn the_paper_scenarios_have_no_bounds_noise_or_goals_and_serialise_as_before() {
    for file in [
        "parking-velocity-limits.toml",
        "parking-guaranteed-limits.toml",
        "dynamic-adaptive.toml",
        "dynamic-actuator-adaptive.toml",
        "dynamic-actuator-adaptive-si.toml",
        "tracking-bounded-torque.toml",
    ] {
        let loaded = load(config_dir().join(file)).unwrap();
        let s = &loaded.setup;
        assert!(s.adaptation.is_none() && s.noise.is_none(), "{file}");
        assert!(s.goals.is_empty() && s.goal_tolerance.is_none(), "{file}");
        // The digest of a scenario (its JSON) is that of a build without these tables.
        let json = serde_json::to_string(&loaded.scenario).unwrap();
        for key in ["adaptation", "noise", "goals", "goal_tolerance"] {
            assert!(
                !json.contains(&format!("\"{key}\"")),
                "{file}: {key} in {json}"
            );
        }
    }
}

#[test]
fn motion_limits_and_wheel_friction_are_checked_naming_file_key_and_range() {
    // The defaults: half the drives' authority (6.4: τ_v ≤ 100 N on 5 kg → 20 m/s²), jerk ten
    // times that per second.
    let path = config_dir().join("tracking-bounded-torque.toml");
    let setup = load(&path).unwrap().setup;
    assert!(
        (setup.motion.linear.accel - 10.0).abs() < 1e-12,
        "{:?}",
        setup.motion
    );
    assert!(
        (setup.motion.linear.jerk - 100.0).abs() < 1e-12,
        "{:?}",
        setup.motion
    );
    assert!(
        setup.friction.is_zero(),
        "the paper's robot has no friction"
    );
    for (set, key, expected) in [
        (
            "motion.accel_max=21.0",
            "motion.accel_max",
            "must be in (0, 20]",
        ),
        ("motion.jerk_max=-1.0", "motion.jerk_max", ""),
        ("motion.v_max=nan", "motion.v_max", ""),
        (
            "robot.wheel_coulomb_friction=-0.1",
            "robot.wheel_coulomb_friction",
            "",
        ),
        (
            "robot.wheel_viscous_friction=inf",
            "robot.wheel_viscous_friction",
            "",
        ),
    ] {
        let err = load_with_overrides(&path, &[set]).unwrap_err();
        assert_key_error(err, &path, key, expected);
    }
}

#[test]
fn the_stop_settings_default_to_holding_and_bad_values_name_their_key_and_range() {
    let s = rtdrive_config::load_service(None, &[] as &[&str]).unwrap();
    assert_eq!(
        s.stop.torque_off_after_s, None,
        "a service never lets go while it holds"
    );
    assert!(
        s.stop.settle_max_s > 0.0 && s.stop.settle_max_s < 10.0,
        "inside TimeoutStopSec"
    );
    let path = config_dir().join("service.toml");
    let shipped = rtdrive_config::load_service(Some(&path), &[] as &[&str]).unwrap();
    assert_eq!(shipped.stop, s.stop, "service.toml says the defaults");
    for (set, key, range) in [
        ("stop.bandwidth_hz=0", "stop.bandwidth_hz", "(0, 50] Hz"),
        ("stop.bandwidth_hz=1e9", "stop.bandwidth_hz", "(0, 50] Hz"),
        (
            "stop.torque_off_after_s=-1",
            "stop.torque_off_after_s",
            "[0, 86400] s",
        ),
        ("stop.settle_max_s=nan", "stop.settle_max_s", "(0, 60] s"),
        ("stop.settle_max_s=0", "stop.settle_max_s", "(0, 60] s"),
    ] {
        let e = rtdrive_config::load_service(Some(&path), &[set]).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains(&path.display().to_string()), "{set}: {msg}");
        assert!(msg.contains(key) && msg.contains(range), "{set}: {msg}");
    }
    let e = rtdrive_config::load_service(Some(&path), &["stop.brake=true"]).unwrap_err();
    assert!(e.to_string().contains("brake"), "{e}");
}

#[test]
fn velocity_commands_are_in_time_order_within_the_motion_limits_and_for_tracking_only() {
    let loaded = load(config_dir().join("tracking-velocity-commands.toml")).unwrap();
    let commands = loaded.setup.commands.commands();
    assert_eq!(commands.len(), 8);
    assert_eq!(
        (commands[0].t, commands[0].twist.v, commands[0].twist.omega),
        (0.0, 0.3, 0.2)
    );
    assert_eq!(loaded.setup.cmd_timeout_s, 1.0);
    let commands = "[[commands]]\nt = 0.5\nv = 0.3\nomega = 0.2\n\n\
                    [[commands]]\nt = 1.0\nv = 2.5\nomega = 0.0\n\n[limits]";
    // The demo's [reference] and [[commands]] both: which one to track is not guessed.
    let path = demo_with(
        "reference-and-commands.toml",
        "[limits]",
        &commands.replacen("v = 2.5", "v = 0.1", 1),
    );
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "reference",
        "a run with [[commands]] tracks the reference of its velocity commands",
    );
    let no_reference = DEMO_SCENARIO
        .replacen("[reference]", "[unused]", 1)
        .replacen("[limits]", commands, 1);
    let strip = |text: &str| -> String {
        // Drop the [unused] table (the demo's reference) and its five keys.
        let mut out = Vec::new();
        let mut skip = 0;
        for line in text.lines() {
            if line.starts_with("[unused]") {
                skip = 6;
            }
            if skip > 0 {
                skip -= 1;
                continue;
            }
            out.push(line);
        }
        out.join("\n")
    };
    let text = strip(&no_reference);
    let path = write_temp("command-beyond-limit.toml", &text);
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "commands[1].v",
        "must be in [-2, 2] (motion.v_max, the shaper's speed limit), got 2.5",
    );
    let path = write_temp(
        "commands-out-of-order.toml",
        &text.replacen("t = 1.0\nv = 2.5", "t = 0.25\nv = 0.1", 1),
    );
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "commands[1].t",
        "must come after commands[0].t = 0.5: commands are listed in time order, got 0.25",
    );
    let good = text.replacen("v = 2.5", "v = 0.1", 1);
    let path = write_temp(
        "bad-timeout.toml",
        &good.replacen("duration_s = 25", "duration_s = 25\ncmd_timeout_ms = -1", 1),
    );
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "cmd_timeout_ms",
        "must be in [0, 3600000], got -1 (0 disables the timeout)",
    );
    let path = write_temp("commands.toml", &good);
    let loaded = load(&path).unwrap();
    assert_eq!(loaded.setup.commands.commands().len(), 2);
    assert_eq!(loaded.setup.cmd_timeout_s, 0.5, "the default, 500 ms");
    // A regulation law refuses velocity commands, naming the key.
    let path = long_run_with(
        "regulation-commands.toml",
        "[[goals]]",
        "[[commands]]\nt = 0.0\nv = 0.1\nomega = 0.0\n\n[[goals]]",
    );
    assert_key_error(
        load(&path).unwrap_err(),
        &path,
        "commands",
        "regulates to a goal pose: velocity commands drive the reference of law `tracking`",
    );
}
