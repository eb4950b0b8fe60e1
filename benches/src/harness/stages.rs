//! The stage runners: one round of the timer baseline, of cyclictest, of the product and of a
//! comparison loop, and one ping-pong stage ([`PINGPONG`]), each into its own directory.
//!
//! Separate because this is what is measured: each runner sets up its processes' endpoints and
//! arguments, runs them (through [`super::process`]) and reads back its rows (through
//! [`super::rows`]); the order of the rounds and their merging are elsewhere.

use std::path::Path;
use std::time::Duration;

use rtdrive_config::service::ServiceConfig;

use super::process::{common_args, run_processes, stage_dir, start_ns, with, PeerSpec};
use super::rows::{loop_rows, row_from, status_of, timer_rows, LOOP_KEYS};
use super::{io_at, Ctx, HarnessError, BUCKETS, CONTROLLER_CPU, PLANT_CPU, WARMUP_ROUND_TRIPS};
use crate::clock::period_ns;
use crate::files::RoleFiles;
use crate::machine::in_force_text;
use crate::peer::{ReleaseArg, WaitMode};
use crate::product::Launcher;
use crate::report::{Row, Stage};
use crate::transport::{free_udp_ports, TransportKind};

pub(super) fn timer_stage(
    ctx: &mut Ctx,
    group: &str,
    round: &str,
    rate: f64,
    dur: f64,
) -> Result<Stage, HarnessError> {
    let dir = stage_dir(ctx, group, round)?;
    let mut args = common_args("timer", dur, start_ns(), CONTROLLER_CPU, &dir);
    args.extend(["--rate".into(), rate.to_string()]);
    let (mut problems, commands) = run_processes(
        &ctx.peer,
        &[PeerSpec {
            name: "timer",
            args,
        }],
        &dir,
        Duration::from_secs_f64(dur) + Duration::from_secs(15),
    );
    let mut st = Stage {
        id: "timer".into(),
        label: "timer baseline".into(),
        dir: ctx.rel(&dir),
        commands,
        expected: vec!["wake_lateness".into()],
        ..Stage::default()
    };
    match RoleFiles::read(&dir, "timer") {
        Ok(f) => timer_rows(ctx, &mut st, &f),
        Err(e) => problems.push(e.to_string()),
    }
    st.status = status_of(&problems);
    Ok(st)
}

pub(super) fn cyclictest_stage(
    ctx: &mut Ctx,
    group: &str,
    round: &str,
    rate: f64,
    dur: f64,
    skip: bool,
) -> Result<Stage, HarnessError> {
    let mut st = Stage {
        id: "cyclictest".into(),
        label: "cyclictest".into(),
        expected: vec!["wake_lateness".into()],
        ..Stage::default()
    };
    if skip {
        st.skipped = true;
        st.status = "skipped (--skip cyclictest)".into();
        return Ok(st);
    }
    let Some(path) = crate::cyclictest::find() else {
        st.skipped = true;
        st.status = "skipped: cyclictest not installed (Debian: apt-get install rt-tests)".into();
        return Ok(st);
    };
    let dir = stage_dir(ctx, group, round)?;
    st.dir = ctx.rel(&dir);
    let period_us = (period_ns(rate) as f64 / 1e3).round().max(1.0) as u64;
    let loops = (dur * rate).round().max(1.0) as u64;
    let prio = ServiceConfig::default()
        .controller
        .rt
        .fifo_priority
        .unwrap_or(80);
    match crate::cyclictest::run(&path, &dir, period_us, loops, prio, CONTROLLER_CPU, BUCKETS) {
        Ok(run) => {
            st.commands = vec![run.command.clone()];
            st.rows.push(Row {
                measure: "wake_lateness".into(),
                key: "wake_lateness".into(),
                summary: run.summary,
                misses: run.misses,
                misses_of: "wake-ups at least a period late (1 µs buckets)".into(),
                hgrm: Some(ctx.rel(&run.hgrm)),
                hist: Some(ctx.rel(&run.hist)),
            });
            st.counters.insert("misses".into(), run.misses);
            st.rt.insert(
                "cyclictest".into(),
                format!("SCHED_FIFO prio {prio}, CPU {CONTROLLER_CPU}, mlockall, cpu_dma_latency 0 (cyclictest's own setup)"),
            );
            st.status = "ok".into();
        }
        Err(e) => st.status = format!("failed: {e}"),
    }
    Ok(st)
}

#[allow(clippy::too_many_arguments)]
pub(super) fn product_stage(
    ctx: &mut Ctx,
    group: &str,
    round: &str,
    launcher: &Result<Launcher, String>,
    release: ReleaseArg,
    rate: f64,
    dur: f64,
    skip: bool,
) -> Result<Stage, HarnessError> {
    let mut st = Stage {
        id: "product".into(),
        label: "product (iceoryx2)".into(),
        expected: LOOP_KEYS.iter().map(|k| k.to_string()).collect(),
        ..Stage::default()
    };
    if skip {
        st.skipped = true;
        st.status = "skipped (--skip product)".into();
        return Ok(st);
    }
    let launcher = match launcher {
        Ok(l) => l,
        Err(e) => {
            st.status = format!("failed: {e}");
            return Ok(st);
        }
    };
    let dir = stage_dir(ctx, group, round)?;
    st.dir = ctx.rel(&dir);
    let instance = format!("bench{}n{}", std::process::id(), ctx.next_id());
    let run = crate::product::run(
        launcher,
        &ctx.scenario,
        rate,
        dur,
        &dir,
        &instance,
        &release.service_sets(),
    );
    st.commands = run.commands.clone();
    loop_rows(ctx, &mut st, run.controller.as_ref(), run.plant.as_ref());
    st.status = status_of(&run.problems);
    Ok(st)
}

fn endpoints(
    ctx: &mut Ctx,
    kind: TransportKind,
) -> Result<([String; 4], [String; 4]), HarnessError> {
    let n = ctx.next_id();
    Ok(match kind {
        TransportKind::Uds => {
            let d = ctx.sock_root.join(n.to_string());
            std::fs::create_dir_all(&d).map_err(io_at(&d))?;
            let (a, b) = (d.join("a.sock"), d.join("b.sock"));
            let s = |p: &Path| p.display().to_string();
            (
                ["--own".into(), s(&a), "--peer".into(), s(&b)],
                ["--own".into(), s(&b), "--peer".into(), s(&a)],
            )
        }
        TransportKind::Udp => {
            let (a, b) = free_udp_ports().map_err(io_at(Path::new("127.0.0.1")))?;
            (
                [
                    "--own".into(),
                    a.to_string(),
                    "--peer".into(),
                    b.to_string(),
                ],
                [
                    "--own".into(),
                    b.to_string(),
                    "--peer".into(),
                    a.to_string(),
                ],
            )
        }
        TransportKind::Iceoryx2 => {
            let inst = format!("bench{}n{n}", std::process::id());
            (
                [
                    "--instance".into(),
                    inst.clone(),
                    String::new(),
                    String::new(),
                ],
                ["--instance".into(), inst, String::new(), String::new()],
            )
        }
    })
}

pub(super) fn transport_label(kind: TransportKind) -> &'static str {
    match kind {
        TransportKind::Uds => "UDS",
        TransportKind::Udp => "UDP",
        TransportKind::Iceoryx2 => "iceoryx2",
    }
}

#[allow(clippy::too_many_arguments)]
pub(super) fn loop_stage(
    ctx: &mut Ctx,
    group: &str,
    round: &str,
    kind: TransportKind,
    release: ReleaseArg,
    rate: f64,
    dur: f64,
) -> Result<Stage, HarnessError> {
    let id = kind.name();
    let dir = stage_dir(ctx, group, round)?;
    let (plant_ep, ctl_ep) = endpoints(ctx, kind)?;
    let start = start_ns();
    let extra = |role: &str, cpu| {
        let mut a = common_args(role, dur, start, cpu, &dir);
        a.extend([
            "--rate".into(),
            rate.to_string(),
            "--transport".into(),
            id.into(),
            "--scenario".into(),
            ctx.scenario.display().to_string(),
        ]);
        a
    };
    let mut ctl_args = extra("controller", CONTROLLER_CPU);
    ctl_args.extend(["--release".into(), release.name().into()]);
    // The plant side takes the mode's poll window too.
    let mut plant_args = extra("plant", PLANT_CPU);
    plant_args.extend(["--release".into(), release.name().into()]);
    let specs = [
        PeerSpec {
            name: "controller",
            args: with(ctl_args, ctl_ep),
        },
        PeerSpec {
            name: "plant",
            args: with(plant_args, plant_ep),
        },
    ];
    let (mut problems, commands) = run_processes(
        &ctx.peer,
        &specs,
        &dir,
        Duration::from_secs_f64(dur) + Duration::from_secs(20),
    );
    let c = RoleFiles::read(&dir, "controller");
    let p = RoleFiles::read(&dir, "plant");
    for r in [&c, &p] {
        if let Err(e) = r {
            problems.push(e.to_string());
        }
    }
    let mut st = Stage {
        id: id.into(),
        label: if kind == TransportKind::Iceoryx2 {
            "loop, iceoryx2 (peers)".into()
        } else {
            format!("loop over {}", transport_label(kind))
        },
        dir: ctx.rel(&dir),
        commands,
        ..Stage::default()
    };
    loop_rows(ctx, &mut st, c.as_ref().ok(), p.as_ref().ok());
    st.status = status_of(&problems);
    Ok(st)
}

/// The ping-pong stages in run order: (transport, wait).
pub const PINGPONG: [(TransportKind, WaitMode); 6] = [
    (TransportKind::Iceoryx2, WaitMode::Spin),
    (TransportKind::Iceoryx2, WaitMode::Block),
    (TransportKind::Uds, WaitMode::Spin),
    (TransportKind::Uds, WaitMode::Block),
    (TransportKind::Udp, WaitMode::Spin),
    (TransportKind::Udp, WaitMode::Block),
];

pub(super) fn pingpong_stage(
    ctx: &mut Ctx,
    kind: TransportKind,
    wait: WaitMode,
    dur: f64,
) -> Result<Stage, HarnessError> {
    let id = format!("{}-{}", kind.name(), wait.name());
    let dir = stage_dir(ctx, "pingpong", &id)?;
    let (ping_ep, pong_ep) = endpoints(ctx, kind)?;
    let start = start_ns();
    let prio = match wait {
        WaitMode::Spin => 0,
        WaitMode::Block => ServiceConfig::default()
            .controller
            .rt
            .fifo_priority
            .unwrap_or(80),
    };
    let extra = |role: &str, cpu| {
        let mut a = common_args(role, dur, start, cpu, &dir);
        a.extend([
            "--transport".into(),
            kind.name().into(),
            "--wait".into(),
            wait.name().into(),
            "--fifo-priority".into(),
            prio.to_string(),
            "--warmup".into(),
            WARMUP_ROUND_TRIPS.to_string(),
        ]);
        a
    };
    let specs = [
        PeerSpec {
            name: "ponger",
            args: with(extra("ponger", CONTROLLER_CPU), pong_ep),
        },
        PeerSpec {
            name: "pinger",
            args: with(extra("pinger", PLANT_CPU), ping_ep),
        },
    ];
    let (mut problems, commands) = run_processes(
        &ctx.peer,
        &specs,
        &dir,
        Duration::from_secs_f64(dur) + Duration::from_secs(20),
    );
    let how = match (kind, wait) {
        (TransportKind::Iceoryx2, WaitMode::Spin) => "spinning (SCHED_OTHER)",
        (TransportKind::Iceoryx2, WaitMode::Block) => "listener wake-up (FIFO)",
        (_, WaitMode::Spin) => "spinning recv (SCHED_OTHER)",
        (_, WaitMode::Block) => "blocking recv (FIFO)",
    };
    let mut st = Stage {
        id,
        label: format!("{}, {how}", transport_label(kind)),
        dir: ctx.rel(&dir),
        commands,
        expected: vec!["oneway".into(), "round_trip".into()],
        ..Stage::default()
    };
    match RoleFiles::read(&dir, "pinger") {
        Ok(f) => {
            let m = f.counter("misses");
            st.rows.extend(row_from(
                ctx,
                &f,
                &["oneway"],
                "oneway",
                "one-way",
                m,
                "lost replies",
            ));
            st.rows.extend(row_from(
                ctx,
                &f,
                &["round_trip"],
                "round_trip",
                "round trip",
                m,
                "lost replies",
            ));
            for (k, v) in &f.counters {
                st.counters.insert(format!("pinger.{k}"), *v);
            }
            st.rt.insert("pinger".into(), in_force_text(&f.rt));
        }
        Err(e) => problems.push(e.to_string()),
    }
    match RoleFiles::read(&dir, "ponger") {
        Ok(f) => {
            for (k, v) in &f.counters {
                st.counters.insert(format!("ponger.{k}"), *v);
            }
            st.rt.insert("ponger".into(), in_force_text(&f.rt));
        }
        Err(e) => problems.push(e.to_string()),
    }
    st.status = status_of(&problems);
    Ok(st)
}
