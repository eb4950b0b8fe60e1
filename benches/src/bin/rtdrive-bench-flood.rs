//! `rtdrive-bench-flood`: a foreign process that floods an instance's public input services —
//! setpoints and poses — at a fixed rate, for the flood benchmark (`benches/scripts/
//! flood-cost.sh`) and for trying a running instance by hand.
//!
//! Every `--setpoints` publisher sends `--rate` goal setpoints a second (the goal `--goal`, by
//! default the origin, where the regulation scenarios already drive: the flood changes what
//! the controller's setpoint thread has to do, not where the robot goes), every `--poses`
//! publisher as many poses (`--pose`, stamped at their publish). Samples go out in bursts once
//! a millisecond (a 10 kHz flood is 10 samples a millisecond per publisher), on the absolute
//! grid of `CLOCK_MONOTONIC`. Ports that cannot be created yet (the daemons not up) are
//! retried every 100 ms. At the end it prints one JSON line: samples sent per kind, the
//! seconds it ran and the rate achieved.
//!
//! It runs at normal priority, on whichever core the scheduler gives it: a flood is a process
//! that competes with the daemons as an ordinary one would.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Parser;
use rtdrive_edge::exit::Exit;
use rtdrive_ipc::{
    open_node, IpcConfig, PosePublisher, PoseSample, Setpoint, SetpointKind, SetpointPublisher,
};
use rtdrive_rt::monotonic_now_ns;

/// Floods an instance's setpoint and pose services at a fixed rate.
#[derive(Debug, Parser)]
#[command(name = "rtdrive-bench-flood")]
struct Args {
    /// The instance (`--instance`, `--root-path`, `--prefix`).
    #[command(flatten)]
    attach: rtdrive_benches::instance_args::InstanceArgs,
    /// Samples a second per publisher, 1..=1000000.
    #[arg(long, default_value_t = 10_000)]
    rate: u32,
    /// How long, s (0 < s <= 3600).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Setpoint publishers (goals), 0..=8.
    #[arg(long, default_value_t = 1)]
    setpoints: usize,
    /// Pose publishers, 0..=8.
    #[arg(long, default_value_t = 1)]
    poses: usize,
    /// The goal every setpoint gives: x,y,theta (m, m, rad).
    #[arg(long, default_value = "0,0,0", value_parser = triple)]
    goal: [f64; 3],
    /// The pose every pose sample gives: x,y,theta (m, m, rad).
    #[arg(long, default_value = "0,0,0", value_parser = triple)]
    pose: [f64; 3],
    /// The iceoryx2 node name of the flood (a pose source is recognised by its node's name).
    #[arg(long, default_value = "rtdrive-bench-flood")]
    node: String,
}

fn triple(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("`{s}`: {e} (expected x,y,theta)"))?;
    match v.as_slice() {
        [x, y, t] if v.iter().all(|c| c.is_finite()) => Ok([*x, *y, *t]),
        _ => Err(format!("`{s}`: expected three finite numbers x,y,theta")),
    }
}

fn check(args: &Args) -> Result<(), String> {
    if !(1..=1_000_000).contains(&args.rate) {
        return Err(format!("--rate {}: allowed 1..=1000000", args.rate));
    }
    if !(args.seconds > 0.0 && args.seconds <= 3600.0) {
        return Err(format!("--seconds {}: allowed 0 < s <= 3600", args.seconds));
    }
    if args.setpoints > 8 || args.poses > 8 {
        return Err(format!(
            "--setpoints {} / --poses {}: allowed 0..=8 each",
            args.setpoints, args.poses
        ));
    }
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Err(e) = check(&args) {
        eprintln!("rtdrive-bench-flood: error: {e}");
        return Exit::BadConfig.into();
    }
    let ipc = match args.attach.ipc() {
        Ok(ipc) => ipc,
        Err(e) => {
            eprintln!("rtdrive-bench-flood: error: {e}");
            return Exit::BadConfig.into();
        }
    };
    match flood(&args, &ipc) {
        Ok(()) => Exit::Success.into(),
        Err(e) => {
            eprintln!("rtdrive-bench-flood: error: {e}");
            Exit::RuntimeFailure.into()
        }
    }
}

fn flood(args: &Args, ipc: &IpcConfig) -> anyhow::Result<()> {
    let node = open_node(ipc, &args.node)?;
    let mut setpoints: Vec<SetpointPublisher> = Vec::new();
    let mut poses: Vec<PosePublisher> = Vec::new();
    let per_ms = |ms: u64| (u64::from(args.rate) * ms / 1000) as usize;
    let (mut sent_setpoints, mut sent_poses, mut failed) = (0u64, 0u64, 0u64);
    let (mut seq, mut burst_ms) = (0u64, 0u64);
    let start = Instant::now();
    let end = start + Duration::from_secs_f64(args.seconds);
    let mut last_attempt: Option<Instant> = None;
    while Instant::now() < end {
        let ports_missing = setpoints.len() < args.setpoints || poses.len() < args.poses;
        if ports_missing && last_attempt.is_none_or(|t| t.elapsed() >= Duration::from_millis(100)) {
            last_attempt = Some(Instant::now());
            while setpoints.len() < args.setpoints {
                match SetpointPublisher::create(&node, ipc) {
                    Ok(p) => setpoints.push(p),
                    Err(_) => break,
                }
            }
            while poses.len() < args.poses {
                match PosePublisher::create(&node, ipc) {
                    Ok(p) => poses.push(p),
                    Err(_) => break,
                }
            }
        }
        // The samples due by now on the millisecond grid: a late wake-up sends its backlog.
        let now_ms = start.elapsed().as_millis() as u64 + 1;
        let due = per_ms(now_ms) - per_ms(burst_ms);
        burst_ms = now_ms;
        for _ in 0..due {
            seq += 1;
            for p in &setpoints {
                let mut sp = Setpoint::new(SetpointKind::Goal);
                sp.seq = seq;
                sp.goal = args.goal;
                match p.publish(&sp) {
                    Ok(_) => sent_setpoints += 1,
                    Err(_) => failed += 1,
                }
            }
            let now = monotonic_now_ns();
            for p in &poses {
                let sample = PoseSample {
                    seq,
                    t_measured_ns: now,
                    x: args.pose[0],
                    y: args.pose[1],
                    theta: args.pose[2],
                    ..Default::default()
                };
                match p.publish(&sample) {
                    Ok(_) => sent_poses += 1,
                    Err(_) => failed += 1,
                }
            }
        }
        let next = start + Duration::from_millis(burst_ms);
        if let Some(wait) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    let per_publisher = |sent: u64, n: usize| {
        if n == 0 {
            0.0
        } else {
            sent as f64 / n as f64 / seconds
        }
    };
    println!(
        "{}",
        serde_json::json!({
            "setpoints": sent_setpoints,
            "poses": sent_poses,
            "failed": failed,
            "setpoint_publishers": setpoints.len(),
            "pose_publishers": poses.len(),
            "seconds": seconds,
            "setpoint_rate_hz": per_publisher(sent_setpoints, setpoints.len()),
            "pose_rate_hz": per_publisher(sent_poses, poses.len()),
        })
    );
    Ok(())
}
