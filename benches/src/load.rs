//! The optional background load of `rtdrive bench --load`.
//!
//! # Overview
//!
//! [`Stressor::start`] runs, for the whole benchmark, a CPU and memory stressor on both cores at
//! `SCHED_OTHER`: `stress-ng --cpu N --vm N --vm-bytes 128M --taskset 0,1` when `stress-ng` is
//! installed, else a built-in one (per core, one thread spinning on arithmetic and one walking a
//! 64 MiB buffer with writes, to thrash the caches and the memory bus). [`Stressor::stop`] ends
//! it: `SIGTERM` to the process group the harness created for stress-ng (by its id), or a stop
//! flag for the built-in threads.
//!
//! # Why
//!
//! A quiet machine shows the best case; a real robot computer also runs perception, logging and
//! a network stack. OSADL's latency plots are taken under exactly this kind of CPU and memory
//! load. `SCHED_FIFO` threads preempt the stressor, so what remains is the cost of cache and
//! memory-bus interference, interrupts and the kernel's own non-preemptible sections — the
//! load a real-time design must survive. Spinning receivers run at `SCHED_OTHER` and share the
//! cores with the stressor, which is expected to hurt them.

use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

/// A running stressor.
pub enum Stressor {
    /// `stress-ng`, in its own process group.
    StressNg {
        /// The child.
        child: Child,
        /// Its command line.
        command: String,
    },
    /// The built-in threads.
    BuiltIn {
        /// Raised to stop them.
        stop: Arc<AtomicBool>,
        /// The threads.
        threads: Vec<JoinHandle<()>>,
        /// What runs.
        description: String,
    },
}

/// `stress-ng` on `PATH`, if installed.
pub fn find_stress_ng() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join("stress-ng"))
        .find(|p| p.is_file())
}

/// The stress-ng arguments for `cpus` (one CPU and one VM worker per core).
pub fn stress_ng_arguments(cpus: &[usize]) -> Vec<String> {
    let list: Vec<String> = cpus.iter().map(|c| c.to_string()).collect();
    let n = cpus.len().max(1).to_string();
    vec![
        "--cpu".into(),
        n.clone(),
        "--vm".into(),
        n,
        "--vm-bytes".into(),
        "128M".into(),
        "--taskset".into(),
        list.join(","),
        "--quiet".into(),
    ]
}

const BUFFER_BYTES: usize = 64 << 20;

fn pin(cpu: usize) {
    let _ = rtdrive_rt::setup::pin_current_thread_to_cpu(cpu);
}

impl Stressor {
    /// Starts a stressor on `cpus`: stress-ng if installed, else the built-in one.
    pub fn start(cpus: &[usize]) -> std::io::Result<Stressor> {
        if let Some(path) = find_stress_ng() {
            let args = stress_ng_arguments(cpus);
            let child = Command::new(&path)
                .args(&args)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .process_group(0)
                .spawn()?;
            return Ok(Stressor::StressNg {
                child,
                command: format!("{} {}", path.display(), args.join(" ")),
            });
        }
        Ok(Self::built_in(cpus))
    }

    /// The built-in stressor on `cpus`.
    pub fn built_in(cpus: &[usize]) -> Stressor {
        let stop = Arc::new(AtomicBool::new(false));
        let mut threads = Vec::new();
        for &cpu in cpus {
            let s = Arc::clone(&stop);
            threads.push(std::thread::spawn(move || {
                pin(cpu);
                let mut x = 1u64;
                while !s.load(Ordering::Relaxed) {
                    for _ in 0..10_000 {
                        x = x
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                    }
                    std::hint::black_box(x);
                }
            }));
            let s = Arc::clone(&stop);
            threads.push(std::thread::spawn(move || {
                pin(cpu);
                let mut buf = vec![0u8; BUFFER_BYTES];
                let mut v = 0u8;
                while !s.load(Ordering::Relaxed) {
                    v = v.wrapping_add(1);
                    for i in (0..buf.len()).step_by(64) {
                        buf[i] = v;
                    }
                    std::hint::black_box(&buf);
                }
            }));
        }
        Stressor::BuiltIn {
            stop,
            threads,
            description: format!(
                "built-in: 1 spinning + 1 memory-walking thread (64 MiB) per CPU {cpus:?}, SCHED_OTHER"
            ),
        }
    }

    /// What runs.
    pub fn description(&self) -> String {
        match self {
            Stressor::StressNg { command, .. } => command.clone(),
            Stressor::BuiltIn { description, .. } => description.clone(),
        }
    }

    /// Stops the stressor and waits for it.
    pub fn stop(self) {
        match self {
            Stressor::StressNg { mut child, .. } => {
                // The group was created for this child (process_group(0)): its id is the pid.
                let pgid = child.id() as libc::pid_t;
                // SAFETY: signalling a process group we created.
                unsafe {
                    libc::kill(-pgid, libc::SIGTERM);
                }
                let _ = child.wait();
            }
            Stressor::BuiltIn { stop, threads, .. } => {
                stop.store(true, Ordering::Relaxed);
                for t in threads {
                    let _ = t.join();
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stress_ng_arguments_cover_the_cores() {
        assert_eq!(
            stress_ng_arguments(&[0, 1]).join(" "),
            "--cpu 2 --vm 2 --vm-bytes 128M --taskset 0,1 --quiet"
        );
    }

    #[test]
    fn built_in_stressor_starts_and_stops() {
        let s = Stressor::built_in(&[0]);
        assert!(s.description().contains("built-in"));
        s.stop();
    }
}
