//! `rtdrive-bench-command`: how long a velocity command takes from its publish to the first wheel
//! torque that reflects it, on a running instance of a tracking law (`config/velocity-drive.toml`).
//!
//! # How
//!
//! Under a zero twist, once the robot has come to rest, the law's torque changes smoothly: each
//! command is the straight-line extrapolation of the two before it to within `--still` (the
//! tracking error decays over seconds, a cycle is a millisecond). The tool waits for `--quiet`
//! such commands in a row, stamps a velocity command of `--v` m/s (its `t_sent_ns`, taken just
//! before the publish, as `rtdrive drive` sends it) and reads the controller's commands on
//! `telemetry/command` until the first one published after the stamp that leaves the
//! extrapolation by more than `--moved`: the law's first step toward the new target. Its `t_publish_ns` (taken by the
//! controller just before its real-time publish to the plant) minus the stamp is the latency.
//! Then a zero twist brings the robot back to rest, and the next step begins. The latency
//! includes the setpoint thread's receipt, the handoff to the control cycle and the wait for
//! the next cycle; the telemetry copy's own delay is not in it (both stamps are taken before
//! the telemetry path).
//!
//! The first shaped step's torque is the feedforward of the jerk-limited reference
//! (m·j_max·T ≈ 0.0125 N for velocity-drive.toml at 1 kHz), far above `--moved`'s 1e-5. A
//! command lost by the telemetry copy ends the extrapolation: the next two rebuild it, so such
//! a step reads up to two periods late (the gaps are counted).
//!
//! Prints one JSON line: the latencies' p50, p90, p99 and max in µs, the steps measured, the
//! steps given up (no reflecting command within a second), and the commands lost by the
//! telemetry copy (sequence gaps; a lost first command makes that step read one period late).

use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Parser;
use rtdrive_edge::exit::Exit;
use rtdrive_ipc::{
    open_node, CommandSubscriber, IpcConfig, Setpoint, SetpointKind, SetpointPublisher,
    WheelTorqueCommand,
};

/// Measures velocity command → first reflecting wheel torque on a running instance.
#[derive(Debug, Parser)]
#[command(name = "rtdrive-bench-command")]
struct Args {
    /// The instance (`--instance`, `--root-path`, `--prefix`).
    #[command(flatten)]
    attach: rtdrive_benches::instance_args::InstanceArgs,
    /// Steps to measure, 1..=100000.
    #[arg(long, default_value_t = 200)]
    steps: u32,
    /// Forward speed of each step, m/s (0 < v <= 1).
    #[arg(long, default_value_t = 0.05)]
    v: f64,
    /// How long each step is held before the zero twist, ms (1..=10000).
    #[arg(long, default_value_t = 30)]
    hold_ms: u64,
    /// Commands in a row that must follow their extrapolation to within `--still` before a
    /// step (1..=100000).
    #[arg(long, default_value_t = 200)]
    quiet: u32,
    /// Departure from the extrapolation that counts as smooth, N or N·m.
    #[arg(long, default_value_t = 1e-7)]
    still: f64,
    /// Departure from the extrapolation that counts as reflecting the command, N or N·m.
    #[arg(long, default_value_t = 1e-5)]
    moved: f64,
}

fn check(a: &Args) -> Result<(), String> {
    if !(1..=100_000).contains(&a.steps) {
        return Err(format!("--steps {}: allowed 1..=100000", a.steps));
    }
    if !(a.v > 0.0 && a.v <= 1.0) {
        return Err(format!("--v {}: allowed 0 < v <= 1", a.v));
    }
    if !(1..=10_000).contains(&a.hold_ms) || !(1..=100_000).contains(&a.quiet) {
        return Err("--hold-ms allowed 1..=10000, --quiet 1..=100000".into());
    }
    if !(a.still > 0.0 && a.moved > a.still && a.moved.is_finite()) {
        return Err(format!(
            "--still {} / --moved {}: allowed 0 < still < moved",
            a.still, a.moved
        ));
    }
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Err(e) = check(&args) {
        eprintln!("rtdrive-bench-command: error: {e}");
        return Exit::BadConfig.into();
    }
    let ipc = match args.attach.ipc() {
        Ok(ipc) => ipc,
        Err(e) => {
            eprintln!("rtdrive-bench-command: error: {e}");
            return Exit::BadConfig.into();
        }
    };
    match measure(&args, &ipc) {
        Ok(()) => Exit::Success.into(),
        Err(e) => {
            eprintln!("rtdrive-bench-command: error: {e}");
            Exit::RuntimeFailure.into()
        }
    }
}

/// The telemetry commands, read as they come, with the sequence gaps counted and the two
/// commands before the newest kept for the extrapolation (cleared by a gap).
struct Commands {
    rx: CommandSubscriber,
    last_seq: Option<u64>,
    lost: u64,
    before: [Option<[f64; 2]>; 2],
}

impl Commands {
    /// The next command and its departure from the extrapolation of the two before it
    /// (`None` after a gap, or for a command that is not the law's), waiting up to `timeout`.
    fn next(
        &mut self,
        timeout: Duration,
    ) -> anyhow::Result<Option<(WheelTorqueCommand, Option<f64>)>> {
        let until = Instant::now() + timeout;
        loop {
            if let Some(c) = self.rx.try_receive()? {
                let consecutive = self.last_seq.is_some_and(|s| c.seq == s + 1);
                if let Some(s) = self.last_seq {
                    self.lost += c.seq.saturating_sub(s + 1);
                }
                self.last_seq = Some(c.seq);
                let law = c.flags
                    & (WheelTorqueCommand::STALE_INPUT
                        | WheelTorqueCommand::INVALID_INPUT
                        | WheelTorqueCommand::LEAVING)
                    == 0;
                if !(consecutive && law) {
                    self.before = [None, None];
                }
                let departure = match self.before {
                    [Some(a), Some(b)] => Some(
                        (c.u[0] - (2.0 * b[0] - a[0]))
                            .abs()
                            .max((c.u[1] - (2.0 * b[1] - a[1])).abs()),
                    ),
                    _ => None,
                };
                self.before = [self.before[1], law.then_some(c.u)];
                return Ok(Some((c, departure)));
            }
            if Instant::now() >= until {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}

fn velocity(v: f64) -> Setpoint {
    Setpoint {
        velocity: [v, 0.0],
        ..Setpoint::new(SetpointKind::Velocity)
    }
}

fn measure(a: &Args, ipc: &IpcConfig) -> anyhow::Result<()> {
    let node = open_node(ipc, "rtdrive-bench-command")?;
    let tx = SetpointPublisher::builder(&node, ipc)
        .notifier(false)
        .create()?;
    let rx = CommandSubscriber::builder(&node, ipc)
        .buffer_size(rtdrive_ipc::qos::TELEMETRY_COMMAND.subscriber_max_buffer_size)
        .create()?;
    let mut commands = Commands {
        rx,
        last_seq: None,
        lost: 0,
        before: [None, None],
    };
    let mut seq = 0u64;
    let mut send = |sp: Setpoint| -> anyhow::Result<u64> {
        seq += 1;
        let sp = Setpoint { seq, ..sp };
        let stamp = sp.t_sent_ns;
        tx.publish(&sp)?;
        Ok(stamp)
    };
    let mut latencies_ns: Vec<u64> = Vec::new();
    let (mut given_up, mut unquiet) = (0u32, 0u32);
    send(velocity(0.0))?;
    for _ in 0..a.steps {
        // Smooth: `quiet` commands in a row that follow their extrapolation.
        let mut smooth = 0u32;
        let until = Instant::now() + Duration::from_secs(30);
        while smooth < a.quiet {
            if Instant::now() >= until {
                anyhow::bail!(
                    "the torque never settled ({smooth} commands in a row within {} of their \
                     extrapolation): is the instance active, on a tracking law, at rest?",
                    a.still
                );
            }
            let Some((_, departure)) = commands.next(Duration::from_secs(1))? else {
                anyhow::bail!("no command from the controller for a second");
            };
            if departure.is_some_and(|d| d <= a.still) {
                smooth += 1;
            } else {
                smooth = 0;
                unquiet += 1;
            }
        }
        let stamp = send(velocity(a.v))?;
        let until = Instant::now() + Duration::from_secs(1);
        let mut found = None;
        while Instant::now() < until {
            let Some((c, departure)) = commands.next(Duration::from_millis(100))? else {
                continue;
            };
            if c.t_publish_ns > stamp && departure.is_some_and(|d| d > a.moved) {
                found = Some(c.t_publish_ns - stamp);
                break;
            }
        }
        match found {
            Some(ns) => latencies_ns.push(ns),
            None => given_up += 1,
        }
        // The hold, reading on (a subscriber that sleeps through it would lose the commands
        // its queue cannot keep, and count them).
        let hold_until = Instant::now() + Duration::from_millis(a.hold_ms);
        while Instant::now() < hold_until {
            commands.next(hold_until.saturating_duration_since(Instant::now()))?;
        }
        send(velocity(0.0))?;
    }
    latencies_ns.sort_unstable();
    let q = |p: f64| -> Option<f64> {
        (!latencies_ns.is_empty()).then(|| {
            let i = ((latencies_ns.len() as f64 * p).ceil() as usize).clamp(1, latencies_ns.len());
            latencies_ns[i - 1] as f64 / 1e3
        })
    };
    println!(
        "{}",
        serde_json::json!({
            "steps": latencies_ns.len(),
            "given_up": given_up,
            "telemetry_commands_lost": commands.lost,
            "unsettled_commands": unquiet,
            "p50_us": q(0.5),
            "p90_us": q(0.9),
            "p99_us": q(0.99),
            "max_us": q(1.0),
            "v": a.v,
        })
    );
    Ok(())
}
