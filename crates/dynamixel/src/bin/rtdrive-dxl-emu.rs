//! `rtdrive-dxl-emu`: the wire-level emulator of two X-series wheel servos on a pty.
//!
//! Prints the slave path (open it as the bridge's `port`), then answers until killed.

use anyhow::Context;
use clap::Parser;
use rtdrive_dynamixel::emulator::{Emulator, EmulatorConfig, Faults, PoseFeed, ServoSpec};

#[derive(Debug, Parser)]
#[command(about = "Emulates two DYNAMIXEL X-series wheel servos (Protocol 2.0) on a pty")]
struct Args {
    /// Scenario whose true `[robot]` (R, L, m, I) the wheels move.
    #[arg(long)]
    scenario: std::path::PathBuf,
    /// Baud rate the replies are paced to.
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
    /// IDs of the right and left servo.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    ids: Vec<u8>,
    /// Servo model: xm430 or xm540.
    #[arg(long, default_value = "xm430")]
    model: String,
    /// USB adapter latency added to each reply, µs.
    #[arg(long, default_value_t = 0)]
    latency_us: u32,
    /// Drop every Nth reply.
    #[arg(long)]
    drop_every: Option<u32>,
    /// Corrupt the CRC of every Nth reply.
    #[arg(long)]
    corrupt_crc_every: Option<u32>,
    /// Stall every Nth reply by --stall-ms.
    #[arg(long)]
    stall_every: Option<u32>,
    /// Stall length, ms.
    #[arg(long, default_value_t = 50)]
    stall_ms: u32,
    /// Latch an Overload error at this time, s.
    #[arg(long)]
    overload_at: Option<f64>,
    /// Which servo overloads: 0 right, 1 left.
    #[arg(long, default_value_t = 0)]
    overload_servo: usize,
    /// Close the pty at this time, s.
    #[arg(long)]
    vanish_at: Option<f64>,
    /// Lose every byte the bridge sends from this time, s, for --deaf-ms.
    #[arg(long)]
    deaf_at: Option<f64>,
    /// How long the servos stay deaf, ms.
    #[arg(long, default_value_t = 200)]
    deaf_ms: u32,
    /// Publish the true pose on rtdrive/<INSTANCE>/pose (as motion capture would).
    #[arg(long, value_name = "INSTANCE")]
    pose_instance: Option<String>,
    /// Pose publishing rate, Hz.
    #[arg(long, default_value_t = 200.0)]
    pose_hz: f64,
    /// Pose delay, ms.
    #[arg(long, default_value_t = 0.0)]
    pose_delay_ms: f64,
    /// Pose position noise (standard deviation), m.
    #[arg(long, default_value_t = 0.0)]
    pose_noise_m: f64,
    /// Pose heading noise (standard deviation), rad.
    #[arg(long, default_value_t = 0.0)]
    pose_noise_rad: f64,
    /// Floor slope, degrees (0: flat).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    slope_deg: f64,
    /// World heading the floor falls towards, degrees.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    downhill_deg: f64,
}

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    let loaded = rtdrive_config::load(&a.scenario)
        .with_context(|| format!("reading {}", a.scenario.display()))?;
    let mut c = EmulatorConfig::new(loaded.setup.robot);
    // The scenario's [robot] is the true robot, its wheel friction included.
    c.friction = loaded.setup.friction;
    if !(a.slope_deg.is_finite() && a.slope_deg.abs() <= 30.0) {
        anyhow::bail!(
            "--slope-deg must be in [-30, 30] degrees, got {}",
            a.slope_deg
        );
    }
    if !a.downhill_deg.is_finite() {
        anyhow::bail!("--downhill-deg must be finite, got {}", a.downhill_deg);
    }
    c.slope = rtdrive_control::plant::Slope {
        angle: a.slope_deg.to_radians(),
        downhill: a.downhill_deg.to_radians(),
    };
    // The robot stands (at rest) at the scenario's initial pose.
    let s0 = loaded.setup.initial_state;
    c.initial = rtdrive_control::PlantState {
        v: 0.0,
        omega: 0.0,
        ..s0
    };
    let [right, left] = a.ids[..] else {
        anyhow::bail!("--ids takes two IDs (right,left), got {:?}", a.ids);
    };
    c.ids = [right, left];
    c.baud = a.baud;
    c.adapter_latency_us = a.latency_us;
    c.servo = match a.model.as_str() {
        "xm430" => ServoSpec::XM430_W350,
        "xm540" => ServoSpec::XM540_W270,
        m => anyhow::bail!("unknown --model {m} (xm430, xm540)"),
    };
    c.faults = Faults {
        drop_every: a.drop_every,
        corrupt_crc_every: a.corrupt_crc_every,
        stall_every: a.stall_every,
        stall_ms: a.stall_ms,
        overload_at_s: a.overload_at,
        overload_servo: a.overload_servo,
        vanish_at_s: a.vanish_at,
        deaf_at_s: a.deaf_at,
        deaf_ms: a.deaf_ms,
    };
    let emu = Emulator::spawn(c)?;
    let _feed = match &a.pose_instance {
        Some(instance) => {
            let ipc = rtdrive_ipc::IpcConfig {
                instance: instance.clone(),
                ..Default::default()
            };
            let mut feed = PoseFeed::new(ipc);
            feed.rate_hz = a.pose_hz;
            feed.delay_ms = a.pose_delay_ms;
            feed.noise_m = a.pose_noise_m;
            feed.noise_rad = a.pose_noise_rad;
            Some(emu.publish_pose(feed)?)
        }
        None => None,
    };
    println!("{}", emu.path());
    let mut readings = 0;
    loop {
        std::thread::sleep(std::time::Duration::from_secs(1));
        let s = emu.state();
        let (n, [p50, p99]) = emu.dead_time_quantiles_ns(readings, [0.5, 0.99]);
        readings += n;
        let us = |v: Option<u64>| v.map_or(f64::NAN, |ns| ns as f64 / 1e3);
        eprintln!(
            "pose ({:.4}, {:.4}, {:.4}) v {:.4} omega {:.4}; dead time (sample -> goal) of the \
             last {} readings p50 {:.1} p99 {:.1} us; {:?}",
            s.x,
            s.y,
            s.theta,
            s.v,
            s.omega,
            n,
            us(p50),
            us(p99),
            emu.stats()
        );
    }
}
