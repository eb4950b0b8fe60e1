//! How long iceoryx2's node-counter segment is open to other users when a node creates it, as
//! another process polling it would see it: from the first `stat` that shows mode 0666 (set by
//! iceoryx2 at the end of the creation) to the first that shows 0600 (this crate's `fchmod`),
//! over fresh prefixes, so that every round creates the segment. An observer thread polls the
//! segment's path without pause on the other core meanwhile (a `stat` takes a microsecond or
//! two: that is the resolution).
//!
//! `cargo run --release -p rtdrive-ipc --example segment_window [ROUNDS]` prints the
//! distribution of that window, and of the span from the return of the creation call to the end
//! of `restrict_global_segments` (which also lists `/dev/shm` for segments of other versions).

use std::os::unix::fs::MetadataExt;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Instant;

use rtdrive_ipc::claim::GLOBAL_SEGMENT_SUFFIX;
use rtdrive_ipc::iceoryx2::prelude::{ipc, NodeName};
use rtdrive_ipc::iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
use rtdrive_ipc::iceoryx2::unique_id_generator::{Entity, UniqueIdGenerator};
use rtdrive_ipc::{global_segments, restrict_global_segments, IpcConfig};

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn prefix(k: usize) -> String {
    let mut p = format!("w{:x}_{k:x}_", std::process::id() % 0xfff);
    p.truncate(12);
    p
}

fn main() {
    let rounds: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(1000);
    let name = NodeName::new("rtdrive-bench-window").unwrap();
    let round = Arc::new(AtomicUsize::new(0));
    // The window the observer saw in the current round, ns (u64::MAX: not yet).
    let seen = Arc::new(AtomicU64::new(u64::MAX));
    let observer = {
        let (round, seen) = (Arc::clone(&round), Arc::clone(&seen));
        std::thread::spawn(move || loop {
            let k = round.load(Ordering::Acquire);
            if k == usize::MAX {
                return;
            }
            let path = format!("/dev/shm/{}{GLOBAL_SEGMENT_SUFFIX}", prefix(k));
            let mut opened_at = None;
            while round.load(Ordering::Acquire) == k {
                let Ok(meta) = std::fs::symlink_metadata(&path) else {
                    continue;
                };
                // iceoryx2 creates it 0200 (not yet initialised), then sets 0666; rtdrive 0600.
                let mode = meta.mode() & 0o777;
                let (open, restricted) = (mode & 0o077 != 0, mode == 0o600);
                if !open && !restricted {
                    continue;
                }
                match (open, opened_at) {
                    (true, None) => opened_at = Some(Instant::now()),
                    (false, Some(t)) => {
                        seen.store(t.elapsed().as_nanos() as u64, Ordering::Release);
                        while round.load(Ordering::Acquire) == k {
                            std::hint::spin_loop();
                        }
                        break;
                    }
                    (false, None) => {
                        // Restricted before the observer saw it open: a window shorter than a
                        // stat.
                        seen.store(0, Ordering::Release);
                        while round.load(Ordering::Acquire) == k {
                            std::hint::spin_loop();
                        }
                        break;
                    }
                    (true, Some(_)) => {}
                }
            }
        })
    };
    let (mut window, mut after) = (Vec::new(), Vec::new());
    for k in 0..rounds {
        let mut c = IpcConfig::for_instance("window");
        c.root_path = format!("/tmp/rtdrive-window-{}/", std::process::id());
        c.prefix = prefix(k);
        let iox = c.iceoryx_config().unwrap();
        seen.store(u64::MAX, Ordering::Release);
        round.store(k, Ordering::Release);
        UniqueSystemId::generate::<ipc::Service>(Entity::Node(name.clone()), &iox).unwrap();
        let t1 = Instant::now();
        restrict_global_segments(&c).unwrap();
        after.push(t1.elapsed().as_secs_f64() * 1e6);
        let until = Instant::now() + std::time::Duration::from_millis(100);
        while seen.load(Ordering::Acquire) == u64::MAX && Instant::now() < until {
            std::hint::spin_loop();
        }
        let w = seen.load(Ordering::Acquire);
        if w != u64::MAX {
            window.push(w as f64 / 1e3);
        }
        for s in global_segments(&c) {
            let _ = std::fs::remove_file(s);
        }
    }
    round.store(usize::MAX, Ordering::Release);
    observer.join().unwrap();
    let _ = std::fs::remove_dir_all(format!("/tmp/rtdrive-window-{}/", std::process::id()));
    let entries = std::fs::read_dir("/dev/shm")
        .map(|d| d.count())
        .unwrap_or(0);
    let seen_open = window.iter().filter(|w| **w > 0.0).count();
    println!("{entries} entries in /dev/shm besides this run's");
    for (what, v) in [
        ("open to others, as a polling observer saw it", &mut window),
        (
            "return of the creation call to the end of restrict_global_segments",
            &mut after,
        ),
    ] {
        v.sort_by(f64::total_cmp);
        println!(
            "{what}: {} rounds, p50 {:.1} us, p99 {:.1} us, max {:.1} us",
            v.len(),
            percentile(v, 0.5),
            percentile(v, 0.99),
            v[v.len() - 1]
        );
    }
    println!("rounds in which the observer saw the segment open at all: {seen_open} of {rounds}");
}
