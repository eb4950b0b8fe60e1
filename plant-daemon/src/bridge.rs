//! `[plant] backend = "dynamixel"`: the service file's `[plant.dynamixel]` table turned into the
//! bridge's [`DynamixelConfig`], and the external pose input of the bridge.
//!
//! The nominal geometry (odometry, force/moment split) is `[plant.dynamixel] wheel_radius` /
//! `axle_length` when given, else the scenario's `[estimate]`, else its `[robot]`. Odometry
//! starts from the first external pose when a fresh one is there, else from the odometry the
//! bridge saved before a restart ([`OdometryFile`], `odometry_file`), else from `start_pose`;
//! never from the scenario's `[initial]`, which a real robot does not know.

use rtdrive_config::service::{DynamixelMode, DynamixelSettings};
use rtdrive_config::ConfigError;
use rtdrive_dynamixel::{DynamixelConfig, Law};
use rtdrive_edge::args::DaemonConfig;

use crate::monitor::log;
use rtdrive_dynamixel::odometry::{AnchorCell, OdometryAnchor};
use rtdrive_dynamixel::pose::{PoseCounts, PoseInput, ReceiverConfig};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The bridge's configuration, its law (mode), and whether to read the pose service.
pub fn dynamixel_config(cfg: &DaemonConfig) -> Result<(DynamixelConfig, Law, bool), ConfigError> {
    let d: DynamixelSettings =
        cfg.service
            .plant
            .dynamixel
            .clone()
            .ok_or_else(|| ConfigError::Key {
                file: "<service>".into(),
                key: "plant.dynamixel".into(),
                problem: "backend = \"dynamixel\" needs a [plant.dynamixel] table".into(),
            })?;
    let (c, law, pose) = convert(&d, cfg)?;
    check_bus_budget(&c, law, cfg.scenario.setup.rate_hz)?;
    if c.bus_watchdog_ms == 0 {
        log(format_args!(
            "warning: plant.dynamixel.bus_watchdog_ms = 0 (allow_no_bus_watchdog = true): the \
             servos' Bus Watchdog is off, so if this computer stalls or dies the wheels keep \
             their last goal; and a power cycle of the servos cannot be told from a restart"
        ));
    }
    if cfg.service.controller.release == rtdrive_loop::timing::ReleaseMode::Offset {
        let offset_ns = cfg
            .service
            .timing(cfg.scenario.setup.rate_hz)
            .release_offset_ns;
        if let Some(w) = offset_release_warning(&c, law, offset_ns) {
            log(format_args!("warning: {w}"));
        }
    }
    Ok((c, law, pose))
}

/// The bus time before a period's state is published: the tick's goal write and the read with
/// its reply, on the wire (the serial adapter's latency comes on top).
fn state_bus_ns(c: &DynamixelConfig, law: Law) -> u64 {
    rtdrive_dynamixel::serial::wire_time_ns(c.goal_write_bytes(law) + c.read_bytes(), c.baud)
}

/// An offset-released controller wakes `offset_ns` after the tick; released before the bridge
/// can have published the period's state it answers the previous one, and every command
/// arrives a period late (measured at 4 Mbps, 1 kHz, the default 250 µs offset: 9 991 of
/// 10 000 commands late, the servos' dead time a whole period; on-state 269 missing, dead
/// time p50 ≈ 0.37 ms). Not refused: the comparison is worth running; warned of at every start.
fn offset_release_warning(c: &DynamixelConfig, law: Law, offset_ns: u64) -> Option<String> {
    let bus_ns = state_bus_ns(c, law);
    (offset_ns < bus_ns + OFFSET_MARGIN_NS).then(|| {
        format!(
            "controller.release = \"offset\" releases the controller {} µs after the tick, \
             before this bridge can have published the tick's state (the bus alone takes {} µs at \
             {} baud): its commands will arrive a period late; use release = \"on_state\" (the \
             default) or a release_offset_us above {}",
            offset_ns / 1000,
            bus_ns / 1000,
            c.baud,
            (bus_ns + OFFSET_MARGIN_NS) / 1000
        )
    })
}

/// Room for the serial adapter's latency and the bridge's wake-up after the bus time.
const OFFSET_MARGIN_NS: u64 = 200_000;

/// The share of each period the bus may be busy: the rest is for the controller's answer, the
/// USB adapter's latency and the host's wake-ups.
const BUS_BUDGET: f64 = 0.5;

/// Refuses a baud rate too slow for one transaction per period at `rate_hz`: such a bus would
/// overrun every period (the loop skipping ticks), which no later setting recovers.
fn check_bus_budget(c: &DynamixelConfig, law: Law, rate_hz: f64) -> Result<(), ConfigError> {
    // The busiest period: its transaction, the command's goal write and a check of the tables.
    let bytes = c.period_bytes(law) + rtdrive_dynamixel::DynamixelBackend::check_bytes(c);
    let busy_s = rtdrive_dynamixel::serial::wire_time_ns(bytes, c.baud) as f64 * 1e-9;
    let period_s = 1.0 / rate_hz;
    if busy_s <= BUS_BUDGET * period_s {
        return Ok(());
    }
    let min_baud = (bytes as f64 * 10.0 / (BUS_BUDGET * period_s)).ceil();
    Err(ConfigError::Key {
        file: "<service>".into(),
        key: "plant.dynamixel.baud".into(),
        problem: format!(
            "{} baud is too slow for {rate_hz} Hz: the bus carries {bytes} bytes per period, \
             {:.0} µs of the {:.0} µs period (at most {:.0} % allowed); use at least {min_baud} \
             baud (set the servos' Baud Rate register to match) or a lower rate_hz",
            c.baud,
            busy_s * 1e6,
            period_s * 1e6,
            BUS_BUDGET * 100.0
        ),
    })
}

fn convert(
    d: &DynamixelSettings,
    cfg: &DaemonConfig,
) -> Result<(DynamixelConfig, Law, bool), ConfigError> {
    let setup = &cfg.scenario.setup;
    let est = &cfg.scenario.scenario.estimate;
    let r = d
        .wheel_radius
        .or(est.wheel_radius)
        .unwrap_or(setup.robot.wheel_radius);
    let l = d
        .axle_length
        .or(est.axle_length)
        .unwrap_or(setup.robot.axle_length);
    let law = match d.mode {
        Some(DynamixelMode::Current) => Law::Torque,
        Some(DynamixelMode::Velocity) => Law::Speed,
        None => Law::of_model(setup.plant_model),
    };
    let mut c = DynamixelConfig::new(&d.port, r, l);
    c.baud = d.baud;
    c.right_id = d.right_id;
    c.left_id = d.left_id;
    c.right_sign = d.right_sign;
    c.left_sign = d.left_sign;
    c.current_unit_ma = d.current_unit_ma;
    c.torque_constant = d.torque_constant;
    c.velocity_unit_rpm = d.velocity_unit_rpm;
    c.ticks_per_rev = d.ticks_per_rev;
    c.max_torque = d.max_torque;
    c.max_speed = d.max_speed;
    c.reply_timeout_us = d.reply_timeout_us;
    c.bus_watchdog_ms = d.bus_watchdog_ms;
    c.max_missed_periods = d.max_missed_periods;
    c.fast_sync_read = d.fast_sync_read;
    c.zero_return_delay = d.zero_return_delay;
    c.start_pose = d.start_pose;
    c.pose_max_age_ms = d.pose_max_age_ms;
    c.pose_source = d.pose_source.clone();
    c.pose_max_rate_hz = d.pose_max_rate_hz;
    c.pose_future_ms = d.pose_future_ms;
    c.pose_max_jump_m = d.pose_max_jump_m;
    c.pose_max_jump_rad = d.pose_max_jump_rad;
    c.pose_relocalize_fixes = d.pose_relocalize_fixes;
    // A fix beyond the robot's workspace is refused (a hardware run has one: the scenario's
    // `[workspace]` is required there).
    c.workspace_position_max = cfg.scenario.setup.workspace.map(|w| w.position_max);
    c.resume_max_travel_m =
        Some(
            d.resume_travel_for_radius(r)
                .map_err(|(key, problem)| ConfigError::Key {
                    file: "<service>".into(),
                    key,
                    problem,
                })?,
        );
    Ok((c, law, d.pose_max_age_ms > 0.0))
}

/// The bridge's external pose input: `rtdrive/<instance>/pose` received on a thread of its own
/// (`rtdrive_dynamixel::pose`: the one source `pose_source`, at most `pose_max_rate_hz`, the
/// rest counted and logged once a second), its first wake-up done (a pose published before the
/// plant started is there for the bridge's start).
pub fn pose_input(cfg: &DaemonConfig, d: &DynamixelConfig) -> anyhow::Result<PoseInput> {
    let ipc = &cfg.service.ipc;
    let node = match ipc.instance_name() {
        Ok(i) => rtdrive_ipc::node_name(rtdrive_ipc::Role::Plant, &i),
        Err(_) => "rtdrive-plant".into(),
    };
    if d.pose_source.is_empty() {
        log(format_args!(
            "pose: no plant.dynamixel.pose_source: no localiser's pose is taken, only the \
             operator's (`rtdrive reset --pose`); every other publisher's is counted and dropped"
        ));
    } else {
        log(format_args!(
            "pose: taken from the node `{}` only, at most {} Hz; future > {} ms, jumps > {} m / {} \
             rad refused ({} agreeing fixes re-localise), |x|, |y| <= {} m",
            d.pose_source,
            d.pose_max_rate_hz,
            d.pose_future_ms,
            d.pose_max_jump_m,
            d.pose_max_jump_rad,
            d.pose_relocalize_fixes,
            d.pose_limits().position_max
        ));
    }
    let rc = ReceiverConfig {
        source: d.pose_source.clone(),
        max_rate_hz: d.pose_max_rate_hz,
    };
    PoseInput::spawn(ipc, &node, rc, |line| log(format_args!("{line}")))
        .map_err(|e| anyhow::anyhow!("cannot start the pose input: {e}"))
}

/// The pose counts in one line (the plant's log at its end).
pub fn pose_counts_line(c: &PoseCounts) -> String {
    format!(
        "{} samples received ({} more overwritten unread), {} handed to the bridge, {} superseded \
         (above pose_max_rate_hz), {} foreign, {} not valid; the bridge took {} ({} the \
         operator's, {} re-localisations) and refused {} in the future, {} outside the \
         workspace, {} jumps, {} stale",
        c.received,
        c.overwritten,
        c.handed,
        c.superseded,
        c.foreign,
        c.not_valid,
        c.accepted,
        c.operator,
        c.relocalizations,
        c.future,
        c.outside,
        c.jumps,
        c.stale
    )
}

/// How often the saved odometry is brought up to date while the bridge runs.
const ODOMETRY_SAVE_EVERY: Duration = Duration::from_millis(200);

/// The bridge's odometry across restarts: the anchor saved by the previous run (read at start)
/// and the saving of this run's, by the daemon's non-real-time thread from the bridge's
/// [`AnchorCell`]. Every save replaces the file whole (a temporary file beside it, renamed over
/// it), so a kill at any moment leaves the previous or the new anchor, never a torn one; the
/// wheel turns since the last save are what the restarted bridge adds ([`rtdrive_dynamixel::odometry`]).
pub struct OdometryFile {
    path: PathBuf,
    cell: Arc<AnchorCell>,
    saved: Option<OdometryAnchor>,
    last_save: Option<Instant>,
    resume_logged: bool,
    failing: bool,
}

impl OdometryFile {
    /// `[plant.dynamixel] odometry_file` of `cfg` (relative to `--out`, else the working
    /// directory), with the anchor saved there, if any; `None` when the key is empty.
    pub fn open(cfg: &DaemonConfig) -> Option<OdometryFile> {
        let d = cfg.service.plant.dynamixel.as_ref()?;
        if d.odometry_file.is_empty() {
            return None;
        }
        let file = Path::new(&d.odometry_file);
        let path = match &cfg.out {
            Some(out) if file.is_relative() => out.join(file),
            _ => file.to_path_buf(),
        };
        let saved = match load_anchor(&path) {
            Ok(a) => a,
            Err(e) => {
                log(format_args!(
                    "warning: odometry: cannot use {}: {e}; starting at start_pose",
                    path.display()
                ));
                None
            }
        };
        if let Some(a) = &saved {
            log(format_args!(
                "odometry: saved at ({:.4}, {:.4}, {:.4}) with the servos at {:?} in {}",
                a.pose[0],
                a.pose[1],
                a.pose[2],
                a.positions,
                path.display()
            ));
        }
        Some(OdometryFile {
            path,
            cell: Arc::new(AnchorCell::default()),
            saved,
            last_save: None,
            resume_logged: false,
            failing: false,
        })
    }

    /// The anchor the bridge resumes from.
    pub fn saved(&self) -> Option<OdometryAnchor> {
        self.saved
    }

    /// The cell the bridge publishes into ([`rtdrive_dynamixel::DynamixelBackend::set_anchor_output`]).
    pub fn cell(&self) -> Arc<AnchorCell> {
        Arc::clone(&self.cell)
    }

    /// Logs what the start did with the saved anchor, and saves the current one when it is
    /// due; call it from the daemon's non-real-time loop.
    pub fn poll(&mut self) {
        if !self.resume_logged {
            if let Some(r) = self.cell.resumed() {
                log(format_args!("odometry: {r}"));
                self.resume_logged = true;
            }
        }
        if self
            .last_save
            .is_none_or(|t| t.elapsed() >= ODOMETRY_SAVE_EVERY)
        {
            self.save();
        }
    }

    /// Saves the last anchor (at exit, after the bridge stopped).
    pub fn finish(&mut self) {
        self.poll();
        self.save();
    }

    fn save(&mut self) {
        self.last_save = Some(Instant::now());
        // Before the bridge's first reading there is nothing new: the saved anchor stays.
        let Some(a) = self.cell.read() else {
            return;
        };
        if self.saved == Some(a) {
            return;
        }
        match save_anchor(&self.path, &a) {
            Ok(()) => {
                self.saved = Some(a);
                if self.failing {
                    log(format_args!(
                        "odometry: saving into {} again",
                        self.path.display()
                    ));
                }
                self.failing = false;
            }
            Err(e) => {
                if !self.failing {
                    log(format_args!(
                        "error: odometry: cannot save into {}: {e} (a restart will start at                          start_pose)",
                        self.path.display()
                    ));
                }
                self.failing = true;
            }
        }
    }
}

/// The anchor saved at `path`: `Ok(None)` when there is no file.
pub fn load_anchor(path: &Path) -> Result<Option<OdometryAnchor>, String> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e.to_string()),
    };
    let a: OdometryAnchor = serde_json::from_str(&text).map_err(|e| e.to_string())?;
    if !a.pose.iter().all(|v| v.is_finite()) {
        return Err(format!("the saved pose {:?} is not finite", a.pose));
    }
    Ok(Some(a))
}

/// Replaces the file at `path` with `a` (JSON, every f64 round-trips exactly), atomically and
/// durably ([`rtdrive_edge::files::write_bytes_atomically`]: a temporary file synced, renamed
/// over it, the directory synced), so that a power cut leaves the last saved pose or the one
/// before, never an empty file; the temporary file never stays.
pub fn save_anchor(path: &Path, a: &OdometryAnchor) -> std::io::Result<()> {
    let text = serde_json::to_string(a).map_err(std::io::Error::other)?;
    rtdrive_edge::files::write_bytes_atomically(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_saved_anchor_loads_back_bit_for_bit_and_leaves_no_temporary_file() {
        let dir = std::env::temp_dir().join(format!("rtdrive-odometry-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("odometry.json");
        assert_eq!(load_anchor(&path), Ok(None));
        let a = OdometryAnchor {
            pose: [0.1 + 0.2, -1e-300, std::f64::consts::PI],
            positions: [i32::MAX, i32::MIN],
            ids: [1, 2],
        };
        save_anchor(&path, &a).unwrap();
        assert_eq!(load_anchor(&path), Ok(Some(a)));
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["odometry.json"]);
        // A file that is not an anchor is an error naming why, never a pose.
        std::fs::write(&path, "{\"pose\": [1, 2]}").unwrap();
        assert!(load_anchor(&path).is_err());
        // Unwritable: the error is returned and nothing is left behind.
        let gone = dir.join("missing").join("odometry.json");
        assert!(save_anchor(&gone, &a).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_baud_too_slow_for_one_transaction_per_period_is_refused_naming_the_minimum() {
        let mut c = DynamixelConfig::new("/dev/null", 0.033, 0.287);
        // Current mode, Fast Sync Read: 2 × 20 + 16 + 36 bytes, and a check of the tables
        // (16 + 18 bytes) in the busiest period: 1260 µs at 1 Mbps.
        assert_eq!(c.period_bytes(Law::Torque), 92);
        assert_eq!(rtdrive_dynamixel::DynamixelBackend::check_bytes(&c), 34);
        c.baud = 1_000_000;
        let err = check_bus_budget(&c, Law::Torque, 1000.0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("plant.dynamixel.baud"), "{err}");
        assert!(err.contains("126 bytes per period"), "{err}");
        assert!(err.contains("1260 µs of the 1000 µs period"), "{err}");
        assert!(err.contains("use at least 2520000 baud"), "{err}");
        // At 500 Hz 1 Mbps is refused too (1260 µs of 2000 µs); 2 Mbps at 500 Hz and 4 Mbps
        // at 1 kHz fit.
        let err = check_bus_budget(&c, Law::Torque, 500.0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("use at least 1260000 baud"), "{err}");
        c.baud = 2_000_000;
        check_bus_budget(&c, Law::Torque, 500.0).unwrap();
        c.baud = 4_000_000;
        check_bus_budget(&c, Law::Torque, 1000.0).unwrap();
    }

    #[test]
    fn an_offset_release_before_the_bridge_can_publish_its_state_is_warned_of() {
        let mut c = DynamixelConfig::new("/dev/null", 0.033, 0.287);
        c.baud = 4_000_000;
        // The tick's 20-byte goal write, the 16-byte read and its 36-byte reply: 180 µs.
        assert_eq!(state_bus_ns(&c, Law::Torque), 180_000);
        let w = offset_release_warning(&c, Law::Torque, 250_000).unwrap();
        assert!(w.contains("250 µs after the tick"), "{w}");
        assert!(w.contains("the bus alone takes 180 µs"), "{w}");
        assert!(w.contains("release_offset_us above 380"), "{w}");
        assert_eq!(offset_release_warning(&c, Law::Torque, 400_000), None);
    }
}
