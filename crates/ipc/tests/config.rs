//! Configuration, instance names and node creation.

mod common;

use common::TestEnv;
use rtdrive_ipc::iceoryx2::prelude::SemanticString;
use rtdrive_ipc::*;

#[test]
fn bad_instance_names_are_rejected_with_a_clear_error() {
    let cases: &[(&str, &str)] = &[
        ("", "empty"),
        ("has space", "character ' ' at byte 3"),
        ("slash/inside", "character '/'"),
        ("dötted", "character 'ö'"),
        (&"x".repeat(65), "65 bytes long, at most 64"),
    ];
    for (name, expected) in cases {
        let err = InstanceName::new(name).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("invalid rtdrive instance name"), "{text}");
        assert!(text.contains(expected), "{name:?}: {text}");

        // The same error surfaces through the config, node creation and the builders.
        let mut env = TestEnv::new("badname");
        env.config.instance = (*name).to_owned();
        assert_eq!(
            env.config.validate().unwrap_err(),
            ConfigError::Instance(err.clone())
        );
        let node_err = open_node(&env.config, "rtdrive-client-x").unwrap_err();
        assert_eq!(node_err.to_string(), text);
    }
    for good in ["a", "default", "sim-1_B", &"z".repeat(64)] {
        assert_eq!(InstanceName::new(good).unwrap().as_str(), good);
    }
}

#[test]
fn builder_rejects_a_bad_instance_even_on_a_good_node() {
    let env = TestEnv::new("badbuild");
    let node = open_node(&env.config, "rtdrive-client-badbuild").unwrap();
    let mut bad = env.config.clone();
    bad.instance = "no way".into();
    let err = StateSubscriber::create(&node, &bad).err().unwrap();
    assert!(
        matches!(err, OpenError::Config(ConfigError::Instance(_))),
        "{err:?}"
    );
}

#[test]
fn config_deserialises_with_defaults_and_rejects_unknown_keys() {
    let c: IpcConfig = toml::from_str("instance = \"lab\"\nstate_buffer = 2\n").unwrap();
    assert_eq!(c.instance, "lab");
    assert_eq!(c.state_buffer, 2);
    assert_eq!(c.root_path, IpcConfig::default().root_path);
    assert_eq!(c.prefix, "rtdrive_");
    assert!(!c.iceoryx_signal_handling);

    let err = toml::from_str::<IpcConfig>("instanse = \"typo\"\n").unwrap_err();
    assert!(err.to_string().contains("unknown field"), "{err}");
}

#[test]
fn node_name_must_be_accepted_by_iceoryx2() {
    let env = TestEnv::new("nodename");
    let err = open_node(&env.config, &"n".repeat(200)).unwrap_err();
    assert!(matches!(err, NodeError::InvalidNodeName { .. }), "{err:?}");
}

#[test]
fn iceoryx_config_uses_our_root_and_prefix() {
    let env = TestEnv::new("iox");
    let iox = env.config.iceoryx_config().unwrap();
    assert_eq!(
        iox.global.root_path().as_bytes(),
        env.config.root_path.as_bytes()
    );
    assert_eq!(iox.global.prefix.as_bytes(), env.config.prefix.as_bytes());
    let node = open_node(&env.config, "rtdrive-client-iox").unwrap();
    assert_eq!(node.config().global.root_path(), iox.global.root_path());
    assert!(std::path::Path::new(&env.config.root_path)
        .join("nodes")
        .is_dir());
}
