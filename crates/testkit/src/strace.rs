//! What a power cut would keep cannot be tested by cutting the power; what the code asks of the
//! kernel can: [`trace_test`] runs one (ignored) test of the calling test binary as a child
//! under `strace -f`, and [`unsynced_renames`] / [`dir_syncs`] read the trace: which renames
//! were not followed by an `fsync` of their directory, which directories were synced.
//!
//! `strace` is optional: without it (or where ptrace is not allowed) [`trace_test`] says why,
//! for the test to report and skip. Each thread is traced into a file of its own (`-ff`), so a
//! call is never split by another thread's; the lines come back thread by thread, each
//! thread's in its order.

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

/// Runs the test `name` of the test binary `exe` (marked `#[ignore]`, so it runs only when
/// asked) under `strace -f -e trace=<syscalls>`, with `env` set. The trace's lines, or why it
/// could not run (strace missing, ptrace refused), or the child's failure.
pub fn trace_test(
    exe: &Path,
    name: &str,
    env: &[(&str, &str)],
    syscalls: &str,
) -> Result<Result<Vec<String>, String>, String> {
    if Command::new("strace").arg("-V").output().is_err() {
        return Err("strace is not installed".into());
    }
    // One file per thread (`-ff`): the calls of one thread are never split by another's.
    let dir = std::env::temp_dir().join(format!("rtdrive-strace-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let log = dir.join("trace");
    let mut cmd = Command::new("strace");
    cmd.args(["-ff", "-qq", "-e"])
        .arg(format!("trace={syscalls}"))
        .arg("-o")
        .arg(&log)
        .arg(exe)
        .args([
            "--exact",
            name,
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ]);
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().map_err(|e| format!("strace: {e}"))?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    // Each thread's calls in its order, `<tid> <call>` as `strace -f` writes them.
    let mut lines = Vec::new();
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    files.sort();
    for f in files {
        let tid = f
            .extension()
            .map(|e| e.to_string_lossy().into_owned())
            .unwrap_or_default();
        let text = std::fs::read_to_string(&f).unwrap_or_default();
        lines.extend(text.lines().map(|l| format!("{tid} {l}")));
    }
    let _ = std::fs::remove_dir_all(&dir);
    if !out.status.success() {
        // strace's own complaint (no ptrace in this container, say) is a reason to skip.
        if let Some(why) = stderr.lines().find(|l| l.starts_with("strace: ")) {
            return Err(format!("strace cannot trace here: {why}"));
        }
        return Ok(Err(format!(
            "the traced test failed: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            stderr
        )));
    }
    Ok(Ok(lines))
}

/// The first quoted string of a trace line's arguments.
fn quoted(args: &str, nth: usize) -> Option<String> {
    let mut parts = args.split('"');
    parts.nth(1 + 2 * nth).map(str::to_string)
}

/// `(pid, call, arguments, result)` of a trace line such as
/// `123 openat(AT_FDCWD, "/x", O_RDONLY|O_CLOEXEC) = 3`.
fn parse(line: &str) -> Option<(&str, &str, &str, &str)> {
    let (pid, rest) = line.split_once(' ')?;
    let (call, rest) = rest.split_once('(')?;
    // strace pads short calls: `fsync(3)                          = 0`.
    let (args, result) = rest.rsplit_once(" = ")?;
    let args = args.trim_end().strip_suffix(')')?;
    Some((pid, call, args, result.split_whitespace().next()?))
}

/// The directories `fsync`ed in `trace`, each with the index of its line, resolving the
/// descriptor to the path it was opened from.
pub fn dir_syncs(trace: &[String]) -> Vec<(usize, String)> {
    let mut open: HashMap<(String, String), String> = HashMap::new();
    let mut syncs = Vec::new();
    for (i, line) in trace.iter().enumerate() {
        let Some((pid, call, args, result)) = parse(line) else {
            continue;
        };
        match call {
            "openat" | "open" => {
                if let (Some(path), true) = (quoted(args, 0), result.parse::<i32>().is_ok()) {
                    open.insert((pid.to_string(), result.to_string()), path);
                }
            }
            "fsync" | "fdatasync" if result == "0" => {
                let fd = args.trim().to_string();
                if let Some(path) = open.get(&(pid.to_string(), fd)) {
                    if Path::new(path).is_dir() {
                        syncs.push((i, path.clone()));
                    }
                }
            }
            _ => {}
        }
    }
    syncs
}

/// The number of successful renames in `trace`, and those (`from -> to`) not followed by an
/// `fsync` of the target's directory.
pub fn unsynced_renames(trace: &[String]) -> (usize, Vec<String>) {
    let syncs = dir_syncs(trace);
    let mut renames = 0;
    let mut unsynced = Vec::new();
    for (i, line) in trace.iter().enumerate() {
        let Some((_, call, args, result)) = parse(line) else {
            continue;
        };
        if !call.starts_with("rename") || result != "0" {
            continue;
        }
        let (Some(from), Some(to)) = (quoted(args, 0), quoted(args, 1)) else {
            continue;
        };
        renames += 1;
        let dir = match Path::new(&to).parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => Path::new(".").to_path_buf(),
        };
        let synced = syncs
            .iter()
            .any(|(j, p)| *j > i && Path::new(p) == dir.as_path());
        if !synced {
            unsynced.push(format!("{from} -> {to}"));
        }
    }
    (renames, unsynced)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rename_counts_as_synced_only_after_its_directory_is() {
        let dir = std::env::temp_dir();
        let d = dir.display();
        let trace: Vec<String> = [
            format!("7 rename(\"{d}/.a.tmp\", \"{d}/a\") = 0"),
            format!("7 openat(AT_FDCWD, \"{d}\", O_RDONLY|O_CLOEXEC) = 5"),
            "7 fsync(5)                          = 0".to_string(),
            format!("7 rename(\"{d}/.b.tmp\", \"{d}/b\") = 0"),
        ]
        .into_iter()
        .collect();
        let (n, unsynced) = unsynced_renames(&trace);
        assert_eq!(n, 2);
        assert_eq!(unsynced, [format!("{d}/.b.tmp -> {d}/b")]);
    }
}
