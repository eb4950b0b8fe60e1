//! A short run of the whole harness (`--quick --rates 1000`: 1 s per stage, in two interleaved
//! rounds of 0.5 s merged exactly): every file is written and every table cell is filled, for
//! both release modes of the product and of the socket loops. Nothing about the values is asserted beyond "there
//! are samples": timings depend on the machine.
//!
//! The product stage needs the client and the daemons; they are built here
//! (`rtdrive_testkit::build_product_binaries`) because `cargo test -p` builds only the binaries
//! of the package under test. Without
//! `cyclictest` (package `rt-tests`) its stage must say "cyclictest not installed".

use std::path::{Path, PathBuf};

use clap::Parser;
use rtdrive_benches::harness::{self, BenchArgs};

#[derive(Debug, Parser)]
struct Cli {
    #[command(flatten)]
    bench: BenchArgs,
}

fn bin_dir() -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_rtdrive-bench-peer"))
        .parent()
        .unwrap()
        .to_path_buf()
}

#[test]
fn quick_run_writes_every_file_and_fills_every_cell() {
    let bins = bin_dir();
    rtdrive_testkit::build_product_binaries(&bins);
    let out = std::env::temp_dir().join(format!("rtdrive-bench-smoke-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let args = Cli::try_parse_from([
        "bench",
        "--quick",
        "--rates",
        "1000",
        "--out",
        out.to_str().unwrap(),
        "--bin-dir",
        bins.to_str().unwrap(),
        "--scenario",
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/tracking-bounded-torque.toml"
        ),
        // Bounded wall time even on a busy machine: no waiting for quiet cores.
        "--quiet-wait",
        "0",
    ])
    .unwrap()
    .bench;
    let report = harness::run(&args).expect("the harness runs");

    // Every table cell and every required ratio has a value.
    assert!(
        report.missing_cells.is_empty(),
        "missing cells: {:#?}",
        report.missing_cells
    );
    let rate = &report.rates[0];
    let ids: Vec<&str> = rate.stages.iter().map(|s| s.id.as_str()).collect();
    assert_eq!(
        ids,
        [
            "timer",
            "cyclictest",
            "product",
            "product-offset",
            "uds",
            "uds-offset",
            "udp",
            "udp-offset"
        ]
    );
    assert_eq!(rate.rounds, 2);
    // The state-released and the offset-released controllers really ran as asked.
    for (id, wait) in [("uds", "on_state"), ("uds-offset", "offset")] {
        let c: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join(format!("1000hz/{id}/round-0/controller.json")))
                .unwrap(),
        )
        .unwrap();
        assert_eq!(c["wait"], wait, "{id}");
    }
    for (id, release) in [("product", "on_state"), ("product-offset", "offset")] {
        let st = rate.stage(id).unwrap();
        assert!(
            st.commands[0].contains(&format!("controller.release={release}")),
            "{id}: {:?}",
            st.commands
        );
    }
    for st in rate.stages.iter().chain(&report.pingpong.stages) {
        if st.skipped {
            continue;
        }
        assert_eq!(st.status, "ok", "{}: {}", st.id, st.status);
        if !report.pingpong.stages.iter().any(|p| p.id == st.id) {
            // Merged from both rounds, each with its steal time; counts add up exactly.
            assert_eq!(st.rounds.len(), 2, "{}", st.id);
            assert!(st.rounds.iter().all(|r| r.cpu.len() == 2), "{}", st.id);
        }
        for key in &st.expected {
            let row = st
                .row(key)
                .unwrap_or_else(|| panic!("{} has no {key}", st.id));
            assert!(row.summary.count > 0, "{} {key}: no samples", st.id);
            assert!(row.summary.min <= row.summary.p50 && row.summary.p50 <= row.summary.max);
            // The merged count is the sum of the rounds' counts (the raw histograms added).
            if let Some(hgrm) = &row.hgrm {
                let stem = hgrm.file_stem().unwrap().to_str().unwrap().to_string();
                let (role, measure) = stem.split_once('-').unwrap();
                let in_rounds: u64 = st
                    .rounds
                    .iter()
                    .map(|r| round_count(&out.join(&r.dir), role, measure))
                    .sum();
                if !st.rounds.is_empty() {
                    assert_eq!(row.summary.count, in_rounds, "{} {key}", st.id);
                }
            }
            // Each histogram is on disk in both formats.
            for f in [&row.hgrm, &row.hist] {
                let f = out.join(
                    f.as_ref()
                        .unwrap_or_else(|| panic!("{} {key}: file", st.id)),
                );
                assert!(f.is_file(), "{} missing", f.display());
            }
        }
    }
    let cyclictest = rate.stage("cyclictest").unwrap();
    if rtdrive_benches::cyclictest::find().is_none() {
        assert!(cyclictest.status.contains("cyclictest not installed"));
    } else {
        assert_eq!(cyclictest.status, "ok");
        assert!(rate.ratios.timer_p99_vs_cyclictest.is_some());
    }
    let ids: Vec<&str> = report
        .pingpong
        .stages
        .iter()
        .map(|s| s.id.as_str())
        .collect();
    assert_eq!(
        ids,
        [
            "iceoryx2-spin",
            "iceoryx2-block",
            "uds-spin",
            "uds-block",
            "udp-spin",
            "udp-block"
        ]
    );

    // The files of the run.
    for f in ["summary.json", "machine.json", "report.txt", "report.md"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let ratios = &summary["rates"][0]["ratios"];
    for k in [
        "wake_p99_vs_timer",
        "wake_p999_vs_timer",
        "e2e_p99_vs_uds",
        "oneway_p50_vs_uds",
        "e2e_p50_on_state_vs_uds_on_state",
        "e2e_p99_on_state_vs_uds_on_state",
        "e2e_p50_on_state_vs_offset",
        "e2e_p99_on_state_vs_offset",
        "e2e_p50_on_state_of_period",
        "e2e_p99_on_state_of_period",
    ] {
        assert!(ratios[k].as_f64().is_some(), "ratios.{k} = {}", ratios[k]);
    }
    let machine: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("machine.json")).unwrap()).unwrap();
    for k in [
        "cpu_model",
        "kernel_release",
        "preemption",
        "clocksource",
        "governor",
        "cores",
        "rt_settings",
        "rt_in_force",
    ] {
        assert!(!machine[k].is_null(), "machine.{k} missing");
    }
    for png in [
        "1000hz-wake_lateness-histogram.png",
        "1000hz-e2e-histogram.png",
        "1000hz-e2e-percentiles.png",
        "1000hz-wake_lateness-percentiles.png",
        "pingpong-oneway-percentiles.png",
        "pingpong-oneway-histogram.png",
    ] {
        let p = out.join("plots").join(png);
        assert!(
            std::fs::metadata(&p).is_ok_and(|m| m.len() > 0),
            "{} missing",
            p.display()
        );
    }
    let rounds = &summary["rates"][0]["stages"][0]["rounds"];
    assert!(
        rounds[1]["cpu"][1]["steal_pct"].as_f64().is_some(),
        "steal per round: {rounds}"
    );
    let text = std::fs::read_to_string(out.join("report.txt")).unwrap();
    assert!(text.contains("product wake-up lateness p99   / timer baseline p99"));
    assert!(text.contains("steal per round"));
    assert!(text.contains("product end-to-end p50, on_state, 1000 Hz"));
    // A ratio reads n/a exactly when it could not be computed (a stage missing, e.g. cyclictest
    // not installed), and is a number otherwise.
    for (label, value) in rate.ratios.lines() {
        let line = text
            .lines()
            .find(|l| l.trim_start().starts_with(label))
            .unwrap_or_else(|| panic!("report.txt has no line for {label:?}"));
        assert_eq!(
            line.trim_end().ends_with("n/a"),
            value.is_none(),
            "{line:?} against {value:?}"
        );
    }
    let _ = std::fs::remove_dir_all(&out);
}

/// How many samples of `role`'s `measure` one round recorded. cyclictest writes only its 1 µs
/// bucket file (no `<role>.json`); every other role writes its summary JSON.
fn round_count(dir: &std::path::Path, role: &str, measure: &str) -> u64 {
    if role == "cyclictest" {
        let path = rtdrive_benches::files::measure_path(dir, role, measure, "hist");
        let f = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let h = rtdrive_rt::cycle::read_cyclictest(std::io::BufReader::new(f)).unwrap();
        rtdrive_benches::stats::bucket_summary(&h, 0).count
    } else {
        rtdrive_benches::files::RoleFiles::read(dir, role)
            .unwrap_or_else(|e| panic!("{} {role}: {e}", dir.display()))
            .histograms[measure]
            .count
    }
}
