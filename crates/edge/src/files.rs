//! Writing a file so that no reader ever sees half of it, and so that a power cut leaves the
//! old file or the new one, never neither.
//!
//! Reports and histograms are read by other processes (the client, scripts, dashboards) while a
//! run may still be ending. Each is written to a temporary file beside the target — named after
//! the target and this process, so two outputs or two processes never share one — flushed to
//! disk, and renamed over the target. A failed write removes its temporary file.
//!
//! A rename is a change of the directory, not of the file: until the directory itself is
//! synced, a power cut may bring back the directory as it was (the old file, or no file at all,
//! while the new one's blocks are on disk unnamed). So every rename here is followed by an
//! `fsync` of the directory ([`sync_dir`]), and so is the creation of a file that must survive
//! one (a recording).

use std::ffi::OsString;
use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// The temporary file of `path`: `.NAME.PID.tmp` in the same directory.
pub fn temp_path(path: &Path) -> io::Result<PathBuf> {
    let name = path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "path has no file name"))?;
    let mut tmp = OsString::from(".");
    tmp.push(name);
    tmp.push(format!(".{}.tmp", std::process::id()));
    Ok(path.with_file_name(tmp))
}

/// Writes `path` through [`temp_path`] and a rename; `write` fills the file.
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut File) -> io::Result<()>,
) -> io::Result<()> {
    let tmp = temp_path(path)?;
    let result = (|| {
        let mut f = File::create(&tmp)?;
        write(&mut f)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result?;
    sync_dir(path)
}

/// `fsync`s the directory that holds `path`: what makes a rename or a creation in it survive a
/// power cut.
pub fn sync_dir(path: &Path) -> io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    File::open(dir)?.sync_all()
}

/// Keeps the previous run's `path` (e.g. `run.csv`) as `<stem>.previous.<ext>` (`run.previous.csv`),
/// replacing the one before it, so that a restart into the same output directory does not
/// truncate the run before. Only a regular file with more than its first line (a header and at
/// least one row) is kept: a run that wrote nothing does not push out the one that did. A path
/// that is a symlink or a device (an operator's redirection) is left as it is. Returns the kept
/// file.
pub fn keep_previous(path: &Path) -> io::Result<Option<PathBuf>> {
    let meta = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e),
    };
    if !meta.is_file() || !has_more_than_one_line(path)? {
        return Ok(None);
    }
    let previous = previous_path(path)?;
    std::fs::rename(path, &previous)?;
    sync_dir(path)?;
    Ok(Some(previous))
}

/// `run.csv` → `run.previous.csv`.
pub fn previous_path(path: &Path) -> io::Result<PathBuf> {
    let stem = path
        .file_stem()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "path has no file name"))?;
    let mut name = stem.to_owned();
    name.push(".previous");
    if let Some(ext) = path.extension() {
        name.push(".");
        name.push(ext);
    }
    Ok(path.with_file_name(name))
}

/// Whether the file holds something after its first line.
fn has_more_than_one_line(path: &Path) -> io::Result<bool> {
    use std::io::Read;
    let mut f = File::open(path)?;
    let mut buf = [0u8; 64 << 10];
    let mut seen_newline = false;
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            return Ok(false);
        }
        let mut rest = &buf[..n];
        if !seen_newline {
            match rest.iter().position(|&b| b == b'\n') {
                Some(i) => {
                    seen_newline = true;
                    rest = &rest[i + 1..];
                }
                None => continue,
            }
        }
        if !rest.is_empty() {
            return Ok(true);
        }
    }
}

/// [`write_atomically`] of a byte string.
pub fn write_bytes_atomically(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomically(path, |f| f.write_all(bytes))
}

/// Writes a run's calibration — its final estimates as the scenario's `[estimate]` table
/// ([`rtdrive_config::calibration`]) — to `path` (the daemons: `estimates.toml` in `--out`;
/// `rtdrive sim --estimates FILE`), atomically.
pub fn write_calibration(
    path: &Path,
    calibration: &rtdrive_config::calibration::Calibration,
) -> io::Result<()> {
    write_bytes_atomically(path, calibration.to_toml().as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("rtdrive-edge-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn outputs_with_the_same_stem_use_different_temporary_files() {
        let d = dir("stem");
        assert_ne!(
            temp_path(&d.join("x.hgrm")).unwrap(),
            temp_path(&d.join("x.hist")).unwrap()
        );
        write_bytes_atomically(&d.join("x.hgrm"), b"a").unwrap();
        write_bytes_atomically(&d.join("x.hist"), b"b").unwrap();
        assert_eq!(std::fs::read(d.join("x.hgrm")).unwrap(), b"a");
        assert_eq!(std::fs::read(d.join("x.hist")).unwrap(), b"b");
        let names: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 2, "only the two outputs remain: {names:?}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_restart_keeps_the_previous_runs_file_with_rows_and_replaces_an_empty_one() {
        let d = dir("previous");
        let csv = d.join("run.csv");
        assert_eq!(keep_previous(&csv).unwrap(), None, "nothing to keep");
        std::fs::write(&csv, "t,x\n0,1\n0.001,2\n").unwrap();
        let kept = keep_previous(&csv).unwrap();
        assert_eq!(kept, Some(d.join("run.previous.csv")));
        assert!(!csv.exists());
        // The next run wrote only its header (it ended at once): the run with rows stays.
        std::fs::write(&csv, "t,x,y\n").unwrap();
        assert_eq!(keep_previous(&csv).unwrap(), None);
        assert_eq!(
            std::fs::read_to_string(d.join("run.previous.csv")).unwrap(),
            "t,x\n0,1\n0.001,2\n"
        );
        // One with rows replaces the one before it.
        std::fs::write(&csv, "t,x,y\n5,6,7\n").unwrap();
        keep_previous(&csv).unwrap();
        assert_eq!(
            std::fs::read_to_string(d.join("run.previous.csv")).unwrap(),
            "t,x,y\n5,6,7\n"
        );
        // A symlink (an operator's redirection, e.g. to /dev/null) is left in place.
        std::os::unix::fs::symlink("/dev/null", &csv).unwrap();
        assert_eq!(keep_previous(&csv).unwrap(), None);
        assert!(std::fs::symlink_metadata(&csv)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(
            previous_path(Path::new("/o/run")).unwrap(),
            Path::new("/o/run.previous")
        );
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_failed_write_leaves_no_temporary_file_and_keeps_the_old_content() {
        let d = dir("fail");
        let p = d.join("report.json");
        write_bytes_atomically(&p, b"old").unwrap();
        let err = write_atomically(&p, |f| {
            f.write_all(b"half")?;
            Err(io::Error::other("disk full"))
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
        let _ = std::fs::remove_dir_all(&d);
    }
}
