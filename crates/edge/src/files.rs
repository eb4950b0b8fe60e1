//! Writing a file so that no reader ever sees half of it.
//!
//! Reports and histograms are read by other processes (the client, scripts, dashboards) while a
//! run may still be ending. Each is written to a temporary file beside the target — named after
//! the target and this process, so two outputs or two processes never share one — flushed to
//! disk, and renamed over the target. A failed write removes its temporary file.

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
    result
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
