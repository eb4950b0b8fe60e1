//! Measurement, not a test: writer throughput, file bytes per minute and writer CPU at 1 kHz
//! and 10 kHz for the per-cycle mix state + command + estimates (plus a 10 Hz status).
//!
//! Run: `cargo test -p rtdrive-record --test throughput -- --ignored --nocapture`
//!
//! A simulated minute is written as fast as possible on a dedicated thread; its CPU time
//! comes from `getrusage(RUSAGE_THREAD)`, minus the time the same thread spends making the
//! records without writing them (measured separately), so the number is the recorder's own
//! cost: what a daemon's non-real-time thread would spend per minute of run.

mod common;

use std::time::Instant;

use common::*;
use rtdrive_ipc::ControllerStatus;
use rtdrive_record::*;

fn thread_cpu_s() -> f64 {
    // SAFETY: getrusage writes into the zeroed struct we pass; RUSAGE_THREAD is Linux's
    // calling-thread selector.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut ru) };
    assert_eq!(rc, 0);
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// Makes the records of one simulated minute at `rate_hz`, feeding them to `sink`.
fn minute(rate_hz: u64, mut sink: impl FnMut(&Record)) -> u64 {
    let period = 1_000_000_000 / rate_hz;
    let cycles = rate_hz * 60;
    let mut n = 0;
    for k in 0..cycles {
        let t = 1_000_000_000 + period * k;
        for r in cycle(k, t) {
            sink(&r);
            n += 1;
        }
        if (k * 10).is_multiple_of(rate_hz) {
            let s = ControllerStatus {
                seq: k,
                t_ns: t,
                cycles: k,
                ..Default::default()
            };
            sink(&Record::ControllerStatus((&s).into()));
            n += 1;
        }
    }
    n
}

struct Result {
    bytes: u64,
    messages: u64,
    wall_s: f64,
    cpu_s: f64,
}

fn measure(rate_hz: u64, options: RecorderOptions, dir: &std::path::Path) -> Result {
    let path = dir.join(format!(
        "rate{rate_hz}-{:?}-{}-{}.mcap",
        options.compression, options.compression_level, options.chunk_size
    ));
    std::thread::scope(|s| {
        s.spawn(|| {
            // The cost of making the records alone.
            let c0 = thread_cpu_s();
            let mut sink = 0u64;
            minute(rate_hz, |r| sink = sink.wrapping_add(r.log_time_ns()));
            std::hint::black_box(sink);
            let make_s = thread_cpu_s() - c0;

            let w0 = Instant::now();
            let c0 = thread_cpu_s();
            let mut rec = Recorder::create(&path, options, RunInfo::new("bench")).unwrap();
            let messages = minute(rate_hz, |r| rec.write(r).unwrap());
            let summary = rec.finish().unwrap();
            let cpu_s = thread_cpu_s() - c0 - make_s;
            Result {
                bytes: summary.total_bytes(),
                messages,
                wall_s: w0.elapsed().as_secs_f64(),
                cpu_s,
            }
        })
        .join()
        .unwrap()
    })
}

#[test]
#[ignore = "measurement; run with --ignored --nocapture"]
fn writer_throughput_and_bytes_per_minute() {
    let dir = temp_dir("throughput");
    println!(
        "{:>7} {:>12} {:>9} {:>11} {:>8} {:>11} {:>10} {:>10}",
        "rate", "compression", "msgs/min", "MB/min", "B/cycle", "msgs/s", "CPU s/min", "CPU %core"
    );
    for rate in [1_000u64, 10_000] {
        for (label, compression, level, chunk_kib) in [
            ("zstd-1", Compression::Zstd, 1, 256),
            ("zstd-3", Compression::Zstd, 3, 256),
            ("lz4", Compression::Lz4, 0, 256),
            ("none", Compression::None, 0, 256),
            ("zstd-1/64K", Compression::Zstd, 1, 64),
            ("zstd-1/1M", Compression::Zstd, 1, 1024),
        ] {
            let options = RecorderOptions {
                compression,
                compression_level: level,
                chunk_size: chunk_kib * 1024,
                ..Default::default()
            };
            let r = measure(rate, options, &dir);
            println!(
                "{:>5}Hz {:>12} {:>9} {:>11.2} {:>8.0} {:>11.0} {:>10.3} {:>9.2}%",
                rate,
                label,
                r.messages,
                r.bytes as f64 / 1e6,
                r.bytes as f64 / (rate * 60) as f64,
                r.messages as f64 / r.wall_s,
                r.cpu_s,
                100.0 * r.cpu_s / 60.0,
            );
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
