//! # rtdrive-config
//!
//! Loads scenario files: reads the TOML, applies `KEY=VALUE` overrides, deserialises into
//! [`Scenario`] and validates it into a runnable [`Setup`], with an error that names the file,
//! the dotted key and what the key allows.
//!
//! Why a crate of its own: the control library does no I/O, and every front end (the `rtdrive`
//! client, the daemons) must report a bad file the same way, so a user fixes it in one go instead
//! of guessing which of forty numbers serde disliked. Overrides are applied to the parsed table
//! *before* deserialising, so an overridden value is checked exactly like one in the file.
//!
//! ```
//! let loaded = rtdrive_config::load_str(rtdrive_config::DEMO_SCENARIO, "demo", &["rate_hz=500"]).unwrap();
//! assert_eq!(loaded.setup.rate_hz, 500.0);
//!
//! let err = rtdrive_config::load_str(rtdrive_config::DEMO_SCENARIO, "demo", &["robot.mass=-1"]).unwrap_err();
//! assert_eq!(err.to_string(), "demo: key `robot.mass`: must be in (0, inf), got -1");
//! ```

pub mod calibration;
mod error;
mod overrides;
mod value_de;

pub use error::ConfigError;

use rtdrive_control::{Scenario, Setup};
use std::path::Path;

/// The bounded-torque tracking scenario (paper 6.4), built in so `rtdrive demo` needs no file.
pub const DEMO_SCENARIO: &str = include_str!("../../../config/tracking-bounded-torque.toml");

/// A scenario as read and the setup validated from it.
#[derive(Debug, Clone)]
pub struct LoadedScenario {
    /// The name errors use for the source: the path as given, or the name passed to [`load_str`].
    pub source: String,
    pub scenario: Scenario,
    pub setup: Setup,
}

impl LoadedScenario {
    /// A digest of the scenario as it will run (after overrides): two processes with equal
    /// digests run the same scenario. FNV-1a over the scenario's JSON serialisation — a stable
    /// format (fields in declaration order, floats shortest-round-trip), unlike `Debug` text,
    /// which may change with any compiler or dependency release.
    pub fn digest(&self) -> u64 {
        // Serialising plain data structs to JSON cannot fail; an empty text would still give a
        // digest that differs from any real scenario's.
        let text = serde_json::to_vec(&self.scenario).unwrap_or_default();
        text.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3)
        })
    }
}

/// Loads and validates a scenario file.
pub fn load(path: impl AsRef<Path>) -> Result<LoadedScenario, ConfigError> {
    load_with_overrides(path, &[] as &[&str])
}

/// Loads a scenario file, applies `KEY=VALUE` overrides (in order) and validates the result.
pub fn load_with_overrides<S: AsRef<str>>(
    path: impl AsRef<Path>,
    overrides: &[S],
) -> Result<LoadedScenario, ConfigError> {
    let path = path.as_ref();
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Read {
        file: file.clone(),
        error,
    })?;
    load_str(&text, &file, overrides)
}

/// Parses scenario text; `name_for_errors` stands for the file in error messages.
pub fn load_str<S: AsRef<str>>(
    text: &str,
    name_for_errors: &str,
    overrides: &[S],
) -> Result<LoadedScenario, ConfigError> {
    let file = name_for_errors.to_string();
    let mut table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| ConfigError::syntax(&file, text, &e))?;
    for o in overrides {
        overrides::apply(&mut table, o.as_ref()).map_err(|e| e.in_file(&file))?;
    }
    let scenario: Scenario =
        value_de::deserialize(table).map_err(|(key, problem)| ConfigError::Key {
            file: file.clone(),
            key,
            problem,
        })?;
    let setup = scenario.build().map_err(|e| ConfigError::Key {
        file: file.clone(),
        key: e.key,
        problem: e.problem,
    })?;
    Ok(LoadedScenario {
        source: file,
        scenario,
        setup,
    })
}

pub mod service;

/// Loads a service file (`None`: the built-in defaults), with `KEY=VALUE` overrides.
///
/// With `[ipc] boot_prefix = true` the loaded `ipc.prefix` is this boot's, read from
/// `<root_path>shm-prefix` when a daemon has drawn it (`rtdrive_ipc::boot_prefix`); otherwise,
/// and whenever that file cannot be read by this user, the configured one is left (no daemon
/// runs with it then, or this user may not act on them: the ownership check says so). Drawing
/// it is the daemons' part (`rtdrive_edge::args::DaemonArgs::load`).
pub fn load_service<S: AsRef<str>>(
    path: Option<&Path>,
    overrides: &[S],
) -> Result<service::ServiceConfig, ConfigError> {
    let (file, text) = match path {
        Some(p) => {
            let file = p.display().to_string();
            let text = std::fs::read_to_string(p).map_err(|error| ConfigError::Read {
                file: file.clone(),
                error,
            })?;
            (file, text)
        }
        None => ("<built-in service defaults>".to_string(), String::new()),
    };
    let mut table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| ConfigError::syntax(&file, &text, &e))?;
    for o in overrides {
        overrides::apply(&mut table, o.as_ref()).map_err(|e| e.in_file(&file))?;
    }
    let config: service::ServiceConfig =
        value_de::deserialize(table).map_err(|(key, problem)| ConfigError::Key {
            file: file.clone(),
            key,
            problem,
        })?;
    config
        .validate()
        .map_err(|(key, problem)| ConfigError::Key { file, key, problem })?;
    let mut config = config;
    // Read only: a client (or a replay) never draws a prefix; what it cannot read it leaves.
    let _ = config
        .ipc
        .resolve_boot_prefix(rtdrive_ipc::BootPrefix::Read);
    Ok(config)
}
