//! Service and node names of one rtdrive *instance*.
//!
//! Several rtdrive setups (a simulation run, a hardware run, CI jobs) may share one
//! machine. Each is an *instance* with its own name, and every service lives under
//! `rtdrive/<instance>/…`:
//!
//! | service                                   | payload                                   | publisher | readers |
//! |-------------------------------------------|-------------------------------------------|-----------|---------|
//! | `rtdrive/<instance>/rt/<pairing>/state`   | [`StateSample`](crate::StateSample)       | the plant's RT thread | the controller's RT thread only |
//! | `rtdrive/<instance>/rt/<pairing>/command` | [`WheelTorqueCommand`](crate::WheelTorqueCommand) | the controller's RT thread | the plant's RT thread only |
//! | `rtdrive/<instance>/telemetry/state`      | [`StateSample`](crate::StateSample)       | the plant's telemetry thread | anyone |
//! | `rtdrive/<instance>/telemetry/command`    | [`WheelTorqueCommand`](crate::WheelTorqueCommand) | the controller's telemetry thread | anyone |
//! | `rtdrive/<instance>/telemetry/status`     | [`ControllerStatus`](crate::ControllerStatus) | the controller's non-RT thread | anyone |
//! | `rtdrive/<instance>/telemetry/plant_status` | [`PlantStatus`](crate::PlantStatus)     | the plant's non-RT thread | anyone |
//! | `rtdrive/<instance>/telemetry/odometry`   | [`Odometry`](crate::Odometry)             | the plant's telemetry thread | anyone |
//! | `rtdrive/<instance>/setpoint`             | [`Setpoint`](crate::Setpoint)             | clients, gateways | the controller's setpoint thread |
//! | `rtdrive/<instance>/pose`                 | [`PoseSample`](crate::PoseSample)         | a localiser | the bridge |
//!
//! The two real-time services belong to one *pairing* ([`Pairing`]): a controller draws a
//! new one at every start and names its services after it, so no other process — a gateway
//! that opened the documented names, the dead predecessor's ports, a foreign publisher that
//! took a slot after a crash — is ever on them. Everything another process may read is on the
//! `telemetry/` services, everything it may send on `setpoint` (and `pose`); non-RT threads
//! carry both across (`docs/runtime.md`, "Services").
//!
//! Each data (publish-subscribe) service has an iceoryx2 *event* service of the same
//! name used for wake-ups; iceoryx2 keeps the two apart by messaging pattern.
//!
//! Instance names are restricted to `[A-Za-z0-9_-]{1,64}` so that they are safe in
//! service names, node names and file names alike. [`InstanceName`] stores the name
//! inline (no heap), which lets the error types of the hot path name their service
//! without allocating.
//!
//! Daemons name their iceoryx2 node `rtdrive-<role>-<instance>` ([`node_name`]); the
//! client finds running daemons by that name (see [`crate::discovery`]).

use core::fmt;

/// Longest accepted instance name, in bytes.
pub const MAX_INSTANCE_LEN: usize = 64;

/// First component of every rtdrive service name.
pub const SERVICE_ROOT: &str = "rtdrive";

/// First component of every rtdrive node name.
pub const NODE_PREFIX: &str = "rtdrive-";

/// Why an instance name was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum InstanceNameError {
    /// The name is empty.
    #[error("invalid rtdrive instance name: it is empty (use letters, digits, '_' or '-')")]
    Empty,
    /// The name is longer than [`MAX_INSTANCE_LEN`].
    #[error(
        "invalid rtdrive instance name {name:?}: {len} bytes long, at most {MAX_INSTANCE_LEN} allowed"
    )]
    TooLong {
        /// The rejected name.
        name: String,
        /// Its length in bytes.
        len: usize,
    },
    /// The name contains a character outside `[A-Za-z0-9_-]`.
    #[error(
        "invalid rtdrive instance name {name:?}: character {ch:?} at byte {index} is not allowed \
         (only A-Z, a-z, 0-9, '_' and '-')"
    )]
    InvalidChar {
        /// The rejected name.
        name: String,
        /// The first offending character.
        ch: char,
        /// Its byte offset.
        index: usize,
    },
}

/// A validated instance name, stored inline (`Copy`, no heap).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct InstanceName {
    len: u8,
    bytes: [u8; MAX_INSTANCE_LEN],
}

impl InstanceName {
    /// Validates `name` (non-empty, `[A-Za-z0-9_-]`, at most [`MAX_INSTANCE_LEN`] bytes).
    pub fn new(name: &str) -> Result<Self, InstanceNameError> {
        if name.is_empty() {
            return Err(InstanceNameError::Empty);
        }
        if let Some((index, ch)) = name
            .char_indices()
            .find(|(_, c)| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-'))
        {
            return Err(InstanceNameError::InvalidChar {
                name: name.to_owned(),
                ch,
                index,
            });
        }
        if name.len() > MAX_INSTANCE_LEN {
            return Err(InstanceNameError::TooLong {
                name: name.to_owned(),
                len: name.len(),
            });
        }
        let mut bytes = [0u8; MAX_INSTANCE_LEN];
        bytes[..name.len()].copy_from_slice(name.as_bytes());
        Ok(Self {
            // fits: checked against MAX_INSTANCE_LEN (64) above
            len: name.len() as u8,
            bytes,
        })
    }

    /// The name as a string slice.
    pub fn as_str(&self) -> &str {
        // Only ASCII bytes were copied in `new`, so this never fails.
        core::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or("")
    }
}

impl fmt::Display for InstanceName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl fmt::Debug for InstanceName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "InstanceName({:?})", self.as_str())
    }
}

impl TryFrom<&str> for InstanceName {
    type Error = InstanceNameError;
    fn try_from(value: &str) -> Result<Self, Self::Error> {
        Self::new(value)
    }
}

impl core::str::FromStr for InstanceName {
    type Err = InstanceNameError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s)
    }
}

/// Validates an instance name; shorthand for [`InstanceName::new`].
pub fn validate_instance(name: &str) -> Result<InstanceName, InstanceNameError> {
    InstanceName::new(name)
}

/// The identity of one controller's pairing with the plant: a random non-zero number the
/// controller draws at every start. It names the pair's real-time services
/// (`rtdrive/<instance>/rt/<pairing>/…`, 16 hex digits) and is stamped on every command
/// ([`WheelTorqueCommand::origin`](crate::WheelTorqueCommand::origin)); the plant learns it from
/// the instance's runtime directory and applies commands of that origin only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Pairing(pub u64);

impl Pairing {
    /// A new random pairing (`getrandom`; the clock and the pid if the kernel has no entropy
    /// to give). Never 0 (what loops that are their own pair stamp) nor `u64::MAX` (a plant
    /// that is not paired).
    pub fn draw() -> Pairing {
        let mut buf = [0u8; 8];
        // SAFETY: writes at most 8 bytes into `buf`.
        let n = unsafe { libc::getrandom(buf.as_mut_ptr().cast(), buf.len(), libc::GRND_NONBLOCK) };
        let mut id = if n == 8 {
            u64::from_ne_bytes(buf)
        } else {
            let t = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos() as u64)
                .unwrap_or(0);
            t ^ u64::from(std::process::id()).rotate_left(40)
        };
        if id == 0 || id == u64::MAX {
            id = 1;
        }
        Pairing(id)
    }

    /// Parses the 16 hex digits of [`Display`](fmt::Display); `None` for anything else, 0 or
    /// `u64::MAX`.
    pub fn parse(text: &str) -> Option<Pairing> {
        if text.len() != 16 || !text.bytes().all(|b| b.is_ascii_hexdigit()) {
            return None;
        }
        u64::from_str_radix(text, 16)
            .ok()
            .filter(|&v| v != 0 && v != u64::MAX)
            .map(Pairing)
    }
}

impl fmt::Display for Pairing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:016x}", self.0)
    }
}

/// The services of an instance.
///
/// `State` and `Command` are two services each: the pair's real-time one (with a
/// [`Pairing`] in the [`IpcConfig`](crate::IpcConfig), see [`IpcConfig::rt`](crate::IpcConfig::rt))
/// and the telemetry copy (without one). Every other kind is one service.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ServiceKind {
    /// Plant state ([`StateSample`](crate::StateSample)).
    State,
    /// Controller output ([`WheelTorqueCommand`](crate::WheelTorqueCommand)).
    Command,
    /// Goals, references, stop and law switches ([`Setpoint`](crate::Setpoint)).
    Setpoint,
    /// Controller status ([`ControllerStatus`](crate::ControllerStatus)).
    Status,
    /// Plant status ([`PlantStatus`](crate::PlantStatus)).
    PlantStatus,
    /// External pose from a localisation process ([`PoseSample`](crate::PoseSample)).
    Pose,
    /// The robot's odometry ([`Odometry`](crate::Odometry)).
    Odometry,
}

impl ServiceKind {
    /// All services, in a fixed order.
    pub const ALL: [ServiceKind; 7] = [
        ServiceKind::State,
        ServiceKind::Command,
        ServiceKind::Setpoint,
        ServiceKind::Status,
        ServiceKind::PlantStatus,
        ServiceKind::Pose,
        ServiceKind::Odometry,
    ];

    /// Last component of the service name.
    pub const fn as_str(self) -> &'static str {
        match self {
            ServiceKind::State => "state",
            ServiceKind::Command => "command",
            ServiceKind::Setpoint => "setpoint",
            ServiceKind::Status => "status",
            ServiceKind::PlantStatus => "plant_status",
            ServiceKind::Pose => "pose",
            ServiceKind::Odometry => "odometry",
        }
    }

    /// Whether the kind has a real-time service of a pairing (state and command).
    pub const fn has_rt(self) -> bool {
        matches!(self, ServiceKind::State | ServiceKind::Command)
    }

    /// Whether the kind lives under `telemetry/` (without a pairing for state and command).
    pub const fn is_telemetry(self) -> bool {
        matches!(
            self,
            ServiceKind::State
                | ServiceKind::Command
                | ServiceKind::Status
                | ServiceKind::PlantStatus
                | ServiceKind::Odometry
        )
    }
}

impl fmt::Display for ServiceKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One service of one instance; displays as `rtdrive/<instance>/rt/<pairing>/<kind>` (the
/// pair's real-time state and command), `rtdrive/<instance>/telemetry/<kind>` (state, command
/// and the statuses for everyone) or `rtdrive/<instance>/<kind>` (setpoint, pose).
///
/// `Copy` and heap-free, so errors on the real-time path can carry it.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub struct ServiceId {
    /// The instance.
    pub instance: InstanceName,
    /// The service.
    pub kind: ServiceKind,
    /// The pairing of a real-time service (`None`: the telemetry or public service).
    pub pairing: Option<Pairing>,
}

impl ServiceId {
    /// The public service `kind` of `instance` (the telemetry copy for state and command).
    pub fn new(instance: InstanceName, kind: ServiceKind) -> Self {
        Self {
            instance,
            kind,
            pairing: None,
        }
    }

    /// The service `kind` of `instance` for `pairing`: the pair's real-time service for state
    /// and command, the public one for the other kinds.
    pub fn with_pairing(
        instance: InstanceName,
        kind: ServiceKind,
        pairing: Option<Pairing>,
    ) -> Self {
        Self {
            instance,
            kind,
            pairing: pairing.filter(|_| kind.has_rt()),
        }
    }

    /// Whether this is a pair's real-time service.
    pub fn is_rt(&self) -> bool {
        self.pairing.is_some()
    }

    /// The full iceoryx2 service name, `rtdrive/<instance>/<kind>`.
    pub fn name(&self) -> String {
        self.to_string()
    }
}

impl fmt::Display for ServiceId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.pairing {
            Some(p) => write!(f, "{SERVICE_ROOT}/{}/rt/{p}/{}", self.instance, self.kind),
            None if self.kind.is_telemetry() => {
                write!(
                    f,
                    "{SERVICE_ROOT}/{}/telemetry/{}",
                    self.instance, self.kind
                )
            }
            None => write!(f, "{SERVICE_ROOT}/{}/{}", self.instance, self.kind),
        }
    }
}

/// The public name of `kind`: `rtdrive/<instance>/telemetry/<kind>` or `rtdrive/<instance>/<kind>`.
pub fn service_name(instance: &InstanceName, kind: ServiceKind) -> String {
    ServiceId::new(*instance, kind).name()
}

/// `rtdrive/<instance>/telemetry/state`.
pub fn state(instance: &InstanceName) -> String {
    service_name(instance, ServiceKind::State)
}

/// `rtdrive/<instance>/telemetry/command`.
pub fn command(instance: &InstanceName) -> String {
    service_name(instance, ServiceKind::Command)
}

/// `rtdrive/<instance>/rt/<pairing>/<kind>`: a pair's real-time state or command service.
pub fn rt_service_name(instance: &InstanceName, kind: ServiceKind, pairing: Pairing) -> String {
    ServiceId::with_pairing(*instance, kind, Some(pairing)).name()
}

/// `rtdrive/<instance>/setpoint`.
pub fn setpoint(instance: &InstanceName) -> String {
    service_name(instance, ServiceKind::Setpoint)
}

/// `rtdrive/<instance>/telemetry/status`.
pub fn status(instance: &InstanceName) -> String {
    service_name(instance, ServiceKind::Status)
}

/// `rtdrive/<instance>/telemetry/plant_status`.
pub fn plant_status(instance: &InstanceName) -> String {
    service_name(instance, ServiceKind::PlantStatus)
}

/// `rtdrive/<instance>/telemetry/odometry`.
pub fn odometry(instance: &InstanceName) -> String {
    service_name(instance, ServiceKind::Odometry)
}

/// `rtdrive/<instance>/pose`.
pub fn pose(instance: &InstanceName) -> String {
    service_name(instance, ServiceKind::Pose)
}

/// The role of a process in an instance; part of its node name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    /// The controller daemon.
    Controller,
    /// The plant daemon (simulator or robot driver).
    Plant,
    /// The command-line client.
    Client,
    /// A benchmark harness.
    Bench,
}

impl Role {
    /// All roles.
    pub const ALL: [Role; 4] = [Role::Controller, Role::Plant, Role::Client, Role::Bench];

    /// The role's component of the node name.
    pub const fn as_str(self) -> &'static str {
        match self {
            Role::Controller => "controller",
            Role::Plant => "plant",
            Role::Client => "client",
            Role::Bench => "bench",
        }
    }

    fn parse(s: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.as_str() == s)
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// `rtdrive-<role>-<instance>`, the node name a process of `role` uses.
pub fn node_name(role: Role, instance: &InstanceName) -> String {
    format!("{NODE_PREFIX}{role}-{instance}")
}

/// Splits a node name made by [`node_name`] back into role and instance.
///
/// Returns `None` for names not of that form (other iceoryx2 users, unnamed nodes).
pub fn parse_node_name(name: &str) -> Option<(Role, InstanceName)> {
    let rest = name.strip_prefix(NODE_PREFIX)?;
    // Roles contain no '-', instances may: split at the first '-'.
    let (role, instance) = rest.split_once('-')?;
    Some((Role::parse(role)?, InstanceName::new(instance).ok()?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        let i = InstanceName::new("sim-1_A").unwrap();
        assert_eq!(state(&i), "rtdrive/sim-1_A/telemetry/state");
        assert_eq!(command(&i), "rtdrive/sim-1_A/telemetry/command");
        assert_eq!(plant_status(&i), "rtdrive/sim-1_A/telemetry/plant_status");
        assert_eq!(setpoint(&i), "rtdrive/sim-1_A/setpoint");
        let p = Pairing(0x00ab_cdef_0123_4567);
        assert_eq!(
            rt_service_name(&i, ServiceKind::Command, p),
            "rtdrive/sim-1_A/rt/00abcdef01234567/command"
        );
        assert_eq!(Pairing::parse(&p.to_string()), Some(p));
        assert_eq!(Pairing::parse("0000000000000000"), None);
        assert_eq!(Pairing::parse("xyz"), None);
        // A pairing names only the real-time kinds.
        assert_eq!(
            ServiceId::with_pairing(i, ServiceKind::Setpoint, Some(p)).name(),
            "rtdrive/sim-1_A/setpoint"
        );
        assert_ne!(Pairing::draw().0, 0);
        assert_eq!(
            node_name(Role::Controller, &i),
            "rtdrive-controller-sim-1_A"
        );
        assert_eq!(
            parse_node_name("rtdrive-controller-sim-1_A"),
            Some((Role::Controller, i))
        );
        assert_eq!(parse_node_name("rtdrive-robot-x"), None);
        assert_eq!(parse_node_name("something"), None);
        assert_eq!(
            InstanceName::new(&"a".repeat(64)).unwrap().as_str().len(),
            64
        );
    }
}
