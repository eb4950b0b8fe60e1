//! # rtdrive-testkit
//!
//! What the integration tests of every rtdrive crate share, once:
//!
//! * [`repo_path`] / [`config_path`] — files of this repository (the shipped scenarios), from any
//!   crate's tests, wherever the crate sits in the tree;
//! * [`IsolatedIpc`] — an iceoryx2 setup of a test's own: instance `<tag>-<pid>` and a root path
//!   of its own, removed when dropped, so parallel tests, repeated CI runs and a real rtdrive on
//!   the same machine never meet;
//! * [`assert_loop_counters`] — the invariants of a realtime run's counters, which no timing and
//!   no transport may break (the bench's loops over every transport and the daemons' runs are
//!   held to the same);
//! * [`systemd::FakeSystemd`] — a test that plays systemd's notification protocol for either
//!   daemon, and the checks both are held to;
//! * [`build_product_binaries`] — the client and both daemons, built once per test process
//!   into the directory of the binary under test, as the very build `cargo test --workspace`
//!   makes, so a test of one package runs the same optimised daemons as the others;
//! * [`paste_estimate_table`] — a calibration's `[estimate]` table pasted into a scenario;
//! * [`Rng`] — the seeded generator of the property and fuzz tests;
//! * [`tmpfs::Tmpfs`] — a small disk a test can fill mid-run (root only);
//! * [`hostile::crafted`] — MCAP files made to hurt a reader, with what it must make of each;
//! * [`strace::trace_test`] — a test's own child under `strace`, to see which renames and
//!   creations were followed by an `fsync` of their directory (skips without strace);
//! * [`host::retry_if_disturbed`] — a wall-clock emulator test repeated, at most twice, only when
//!   an independent probe shows the host stopped running the test meanwhile;
//! * the counting allocator is `rtdrive_rt::alloc_counter` (a library module, because the
//!   daemons report their loops' allocations too).
//!
//! A dev-dependency only (`publish = false`): nothing shipped links it.
//!
//! ```
//! let ipc = rtdrive_testkit::IsolatedIpc::new("doc");
//! assert!(ipc.config.instance.starts_with("doc-"));
//! assert!(rtdrive_testkit::config_path("service.toml").is_file());
//! ```

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

pub mod host;
pub mod hostile;
pub mod strace;
pub mod systemd;
pub mod tmpfs;

use rtdrive_ipc::IpcConfig;

/// The repository's root directory.
pub fn repo_root() -> PathBuf {
    // This crate lives in <root>/crates/testkit.
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `<root>/<rel>`.
pub fn repo_path(rel: &str) -> PathBuf {
    repo_root().join(rel)
}

/// `<root>/config/<name>`: a shipped scenario or service file.
pub fn config_path(name: &str) -> PathBuf {
    repo_root().join("config").join(name)
}

/// Builds the product's binaries (`rtdrive`, `rtdrive-controller`, `rtdrive-plant`) into
/// `bin_dir`, the directory of a binary under test (`env!("CARGO_BIN_EXE_…")`'s parent), once
/// per process; panics with cargo's message when the build fails.
///
/// `cargo test -p <package>` builds only that package's binaries, so a test that starts the
/// others builds them. It runs `cargo test --workspace --no-run` in the profile `bin_dir`
/// belongs to: the same profile and feature set as the README's test command, so under that
/// command it finds everything built and takes a second. A narrower `cargo build -p …` would
/// resolve features, and for `target/debug` the profile (dev, unoptimised, instead of test),
/// differently and overwrite the binaries the other packages' tests run with its own.
pub fn build_product_binaries(bin_dir: &Path) {
    static BUILT: OnceLock<()> = OnceLock::new();
    BUILT.get_or_init(|| {
        let mut cmd = Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()));
        cmd.args(["test", "--workspace", "--no-run"])
            .current_dir(repo_root());
        // target/debug holds the test profile's output, target/release the bench profile's
        // (`cargo test --release`), target/<p> a custom profile's.
        match bin_dir.file_name().and_then(|n| n.to_str()) {
            Some("debug") | None => {}
            Some("release") => {
                cmd.arg("--release");
            }
            Some(other) => {
                cmd.args(["--profile", other]);
            }
        }
        if let Some(target) = bin_dir.parent() {
            cmd.env("CARGO_TARGET_DIR", target);
        }
        let out = cmd.output().expect("cargo runs");
        assert!(
            out.status.success(),
            "cannot build the product's binaries: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        for bin in ["rtdrive", "rtdrive-controller", "rtdrive-plant"] {
            assert!(
                bin_dir.join(bin).is_file(),
                "{bin} is not in {} after the build",
                bin_dir.display()
            );
        }
    });
}

/// Scenario text `text` with its `[estimate]` table (from its header to the next table) replaced
/// by `table`, as a user pastes an `estimates.toml` into the scenario it came from.
pub fn paste_estimate_table(text: &str, table: &str) -> String {
    let start = text.find("\n[estimate]").expect("an [estimate] table") + 1;
    let end = text[start + 1..]
        .find("\n[")
        .map_or(text.len(), |i| start + 1 + i + 1);
    format!("{}{table}{}", &text[..start], &text[end..])
}

/// A small seeded generator (SplitMix64), no dependency: the same seed gives the same cases, so
/// a property or fuzz test's failure reproduces.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (0 for `n` = 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }

    /// One element of `v`, uniformly.
    pub fn pick<'a, T>(&mut self, v: &'a [T]) -> &'a T {
        &v[self.below(v.len())]
    }

    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform in `[-a, a]`.
    pub fn sym(&mut self, a: f64) -> f64 {
        (2.0 * self.unit() - 1.0) * a
    }
}

/// A test's own iceoryx2 instance, root path and prefix; removes the root when dropped.
///
/// The prefix is the test process's own (`t<pid hex>_`): iceoryx2's node-counter segment in
/// `/dev/shm` is one per prefix, whatever the root path, so a prefix shared with other test
/// runs (or an older rtdrive) on the machine would be a file shared with them.
///
/// Declare it before the nodes and ports of the test, so that it is dropped last.
pub struct IsolatedIpc {
    /// The configuration to open nodes and ports with.
    pub config: IpcConfig,
}

impl IsolatedIpc {
    /// Instance `<tag>-<pid>`, root path `/tmp/rtdrive-t/<pid>-<tag>/` (at most 48 bytes, as
    /// iceoryx2 requires: keep `tag` short), prefix `t<pid hex>_`.
    pub fn new(tag: &str) -> Self {
        let pid = std::process::id();
        let mut config = IpcConfig::for_instance(format!("{tag}-{pid}"));
        config.root_path = format!("/tmp/rtdrive-t/{pid}-{tag}/");
        config.prefix = format!("t{pid:x}_");
        assert!(
            config.root_path.len() <= 48,
            "root path {} is longer than 48 bytes: use a shorter tag",
            config.root_path
        );
        IsolatedIpc { config }
    }

    /// Same root path and prefix, another instance (`<instance>-<pid>`).
    pub fn sibling(&self, instance: &str) -> IpcConfig {
        let mut c = self.config.clone();
        c.instance = format!("{instance}-{}", std::process::id());
        c
    }

    /// `--service-set ipc.root_path=…` for a daemon or client started by the test.
    pub fn root_path_arg(&self) -> String {
        format!("ipc.root_path={}", self.config.root_path)
    }

    /// `--service-set ipc.prefix=…` for a daemon or client started by the test.
    pub fn prefix_arg(&self) -> String {
        format!("ipc.prefix={}", self.config.prefix)
    }
}

impl Drop for IsolatedIpc {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.config.root_path);
    }
}

/// Asserts the invariants of a realtime run that ended at the plant's `END_OF_RUN` after
/// `steps` periods, from the controller's and the plant's counters (`controller.json`
/// `counters`, `plant.json` `counters`, or the loops' own). `what` names the run in messages.
pub fn assert_loop_counters(
    what: &str,
    steps: u64,
    c: &rtdrive_loop::controller::CounterSnapshot,
    p: &rtdrive_loop::plant::Counters,
) {
    // Plant: every period had a fresh command or was missing one; the grid's ticks and the
    // skipped ones make up the periods and tick 0.
    assert_eq!(p.periods, steps, "{what}");
    assert_eq!(p.commands + p.missing_commands, p.periods, "{what}: {p:?}");
    assert!(p.watchdog_periods_zeroed <= p.missing_commands, "{what}");
    assert_eq!(p.ticks + p.skipped_ticks, p.periods + 1, "{what}: {p:?}");
    // Every command received was applied, superseded, late, invalid or the controller's leaving
    // one (none arrives after the end: the controller stops at END_OF_RUN).
    assert_eq!(
        p.commands
            + p.superseded_commands
            + p.late_commands
            + p.invalid_commands
            + p.controller_left,
        p.commands_received,
        "{what}: {p:?}"
    );
    assert_eq!((p.invalid_commands, p.controller_left), (0, 0), "{what}");
    // A command is received at most once, and only what was sent.
    assert!(p.commands_received <= c.commands, "{what}");
    // Controller: each cycle ran the law, took the safe path, had nothing new, waited for the
    // plant's first state, or ended the run.
    assert_eq!(
        c.steps + c.stale + c.invalid + c.no_new_sample + c.waiting_for_plant + 1,
        c.cycles,
        "{what}: {c:?}"
    );
    // Each law step and each safe output was one publish.
    assert_eq!(
        c.commands + c.publish_errors,
        c.steps + c.stale + c.invalid,
        "{what}: {c:?}"
    );
    assert_eq!((c.invalid, c.receive_errors), (0, 0), "{what}");
    // States handled or skipped never outnumber the states published.
    assert!(c.steps + c.skipped_states < p.ticks, "{what}");
}
