//! A shared-memory prefix drawn anew at every boot ([`IpcConfig::boot_prefix`]).
//!
//! ## Why
//!
//! Every iceoryx2 object of an installation lives in `/dev/shm`, one flat namespace that every
//! local user may create files in, named `<prefix>…`. Whoever knows the prefix before the
//! daemons start can create one of those objects first (iceoryx2's node-counter segment, say)
//! and keep them from starting — and a fixed prefix can be read from the names in `/dev/shm` by
//! anyone who listed it once while the daemons ran. So with `boot_prefix = true` the prefix is
//! not configured but drawn: the first daemon to start after a boot draws `rt<8 hex digits>_`
//! from the kernel's random source and keeps it in `<root_path>shm-prefix` (mode 0640, in a
//! root path that must be its user's and closed to others: the units' `RuntimeDirectory`,
//! `/run/rtdrive`, mode 0750), with the kernel's boot id beside it. Every other process of the
//! installation reads it there; after a reboot the boot id differs and a new prefix is drawn,
//! so the names someone saw before the reboot are worthless after it, and the new one cannot
//! be read by them.
//!
//! ## How
//!
//! [`IpcConfig::resolve_boot_prefix`] replaces `prefix` with this boot's. [`BootPrefix::Draw`]
//! (the daemons, and `rtdrive run`, which starts them) draws it when the file is missing or of
//! another boot, under an exclusive `flock(2)` on the root path so that two daemons starting
//! at once agree; [`BootPrefix::Read`] (the client's `status`, `goal`, `stop`) only reads it,
//! leaving `prefix` alone when no daemon has drawn one this boot (then no daemon runs). The
//! file is written to a temporary file and renamed into place, so a reader never sees half of
//! it.

use std::fs::{DirBuilder, File, OpenOptions};
use std::io::{Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

use crate::config::IpcConfig;

/// The file in the root path that holds this boot's prefix.
pub const BOOT_PREFIX_FILE: &str = "shm-prefix";

/// Where the kernel says which boot this is (a UUID drawn at every boot).
const BOOT_ID: &str = "/proc/sys/kernel/random/boot_id";

/// What [`IpcConfig::resolve_boot_prefix`] may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BootPrefix {
    /// Draw this boot's prefix if no process has yet (the daemons).
    Draw,
    /// Only read it (a client acting on running daemons).
    Read,
}

/// The boot prefix could not be drawn or read.
#[derive(Debug, thiserror::Error)]
pub enum BootPrefixError {
    /// A file or directory could not be used.
    #[error("cannot {op} {}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What was being done.
        op: &'static str,
        /// The system's reason.
        #[source]
        source: std::io::Error,
    },
    /// The root path or the prefix file is not this user's alone.
    #[error(
        "{} {problem} (mode {mode:04o}): the prefix in it would be another \
         user's to read or choose; {fix}",
        path.display()
    )]
    NotPrivate {
        /// The file or directory.
        path: PathBuf,
        /// What is wrong.
        problem: String,
        /// Its permission bits.
        mode: u32,
        /// What to do.
        fix: &'static str,
    },
    /// The prefix file does not hold a prefix.
    #[error(
        "{} does not hold a prefix and a boot id ({found:?}): remove it; the \
         next daemon to start draws a new one",
        path.display()
    )]
    Malformed {
        /// The file.
        path: PathBuf,
        /// What it holds (its start).
        found: String,
    },
}

/// The prefix file's contents: `<prefix> <boot id>\n`.
fn parse(text: &str) -> Option<(&str, &str)> {
    let (prefix, boot) = text.trim_end_matches('\n').split_once(' ')?;
    let hex = prefix.strip_prefix("rt")?.strip_suffix('_')?;
    let well_formed = hex.len() == 8
        && hex.bytes().all(|b| b.is_ascii_hexdigit())
        && !boot.is_empty()
        && boot.len() <= 64
        && boot.bytes().all(|b| b.is_ascii_hexdigit() || b == b'-');
    well_formed.then_some((prefix, boot))
}

/// This boot's id.
fn boot_id() -> Result<String, BootPrefixError> {
    std::fs::read_to_string(BOOT_ID)
        .map(|s| s.trim().to_string())
        .map_err(|source| BootPrefixError::Io {
            path: BOOT_ID.into(),
            op: "read",
            source,
        })
}

/// Four bytes from the kernel's random source, as `rt<8 hex digits>_`.
fn draw() -> Result<String, BootPrefixError> {
    let mut bytes = [0u8; 4];
    File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .map_err(|source| BootPrefixError::Io {
            path: "/dev/urandom".into(),
            op: "read",
            source,
        })?;
    Ok(format!(
        "rt{:02x}{:02x}{:02x}{:02x}_",
        bytes[0], bytes[1], bytes[2], bytes[3]
    ))
}

fn effective_uid() -> libc::uid_t {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() }
}

/// The prefix file's text if it is this user's, a regular file, and writable by no one else;
/// `Ok(None)` when it does not exist.
fn read_private(path: &Path) -> Result<Option<String>, BootPrefixError> {
    let io = |op, source| BootPrefixError::Io {
        path: path.to_owned(),
        op,
        source,
    };
    let mut file = match OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC | libc::O_NONBLOCK)
        .open(path)
    {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io("open", e)),
    };
    let meta = file.metadata().map_err(|e| io("stat", e))?;
    let mode = meta.mode() & 0o7777;
    let problem = if !meta.is_file() {
        Some("is not a regular file".to_string())
    } else if meta.uid() != effective_uid() {
        Some(format!("belongs to uid {}, not to this user", meta.uid()))
    } else if mode & 0o022 != 0 {
        Some("may be written by other users".to_string())
    } else {
        None
    };
    if let Some(problem) = problem {
        return Err(BootPrefixError::NotPrivate {
            path: path.to_owned(),
            problem,
            mode,
            fix: "stop rtdrive's units, remove it and start again",
        });
    }
    let mut text = String::new();
    (&mut file)
        .take(256)
        .read_to_string(&mut text)
        .map_err(|e| io("read", e))?;
    Ok(Some(text))
}

impl IpcConfig {
    /// The file that holds this boot's prefix: `<root_path>shm-prefix`.
    pub fn boot_prefix_file(&self) -> Result<PathBuf, crate::config::ConfigError> {
        Ok(PathBuf::from(format!(
            "{}{BOOT_PREFIX_FILE}",
            self.root_path()?
        )))
    }

    /// With [`IpcConfig::boot_prefix`], replaces `prefix` by this boot's (see the module docs);
    /// without it, does nothing. Returns the prefix file when one was used.
    pub fn resolve_boot_prefix(
        &mut self,
        mode: BootPrefix,
    ) -> Result<Option<PathBuf>, BootPrefixError> {
        if !self.boot_prefix {
            return Ok(None);
        }
        let root = self.root_path().map_err(|e| BootPrefixError::Io {
            path: self.root_path.clone().into(),
            op: "use",
            source: std::io::Error::new(std::io::ErrorKind::InvalidInput, e.to_string()),
        })?;
        let root = PathBuf::from(root);
        let file = root.join(BOOT_PREFIX_FILE);
        let boot = boot_id()?;
        if mode == BootPrefix::Read {
            // A client: whatever it cannot read, the ownership check explains.
            if let Ok(Some(text)) = read_private(&file) {
                if let Some((prefix, b)) = parse(&text) {
                    if b == boot {
                        self.prefix = prefix.to_string();
                        return Ok(Some(file));
                    }
                }
            }
            return Ok(None);
        }
        let io = |path: &Path, op, source| BootPrefixError::Io {
            path: path.to_owned(),
            op,
            source,
        };
        match DirBuilder::new().recursive(true).mode(0o750).create(&root) {
            Ok(()) => {}
            Err(e) => return Err(io(&root, "create", e)),
        }
        let meta = std::fs::symlink_metadata(&root).map_err(|e| io(&root, "stat", e))?;
        let dir_mode = meta.mode() & 0o7777;
        let problem = if !meta.is_dir() {
            Some("is not a directory".to_string())
        } else if meta.uid() != effective_uid() {
            Some(format!("belongs to uid {}, not to this user", meta.uid()))
        } else if dir_mode & 0o007 != 0 {
            Some("is open to other users".to_string())
        } else {
            None
        };
        if let Some(problem) = problem {
            return Err(BootPrefixError::NotPrivate {
                path: root,
                problem,
                mode: dir_mode,
                fix: "use a root_path only its owner and group may enter (chmod 0750; the units' \
                      RuntimeDirectory /run/rtdrive/ is made so)",
            });
        }
        // Two daemons starting at once draw under one lock, so both use one prefix.
        let lock = File::open(&root).map_err(|e| io(&root, "open", e))?;
        // SAFETY: a valid open descriptor; the lock is released when `lock` is closed.
        if unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX) } != 0 {
            return Err(io(&root, "lock", std::io::Error::last_os_error()));
        }
        if let Some(text) = read_private(&file)? {
            match parse(&text) {
                Some((prefix, b)) if b == boot => {
                    self.prefix = prefix.to_string();
                    return Ok(Some(file));
                }
                Some(_) => {} // another boot's: drawn anew
                None => {
                    return Err(BootPrefixError::Malformed {
                        path: file,
                        found: text.chars().take(40).collect(),
                    })
                }
            }
        }
        let prefix = draw()?;
        let tmp = root.join(format!(".{BOOT_PREFIX_FILE}.{}.tmp", std::process::id()));
        let written = (|| {
            let mut f = OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(true)
                .mode(0o640)
                .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
                .open(&tmp)?;
            writeln!(f, "{prefix} {boot}")?;
            f.sync_all()?;
            std::fs::rename(&tmp, &file)?;
            File::open(&root)?.sync_all()
        })();
        if let Err(e) = written {
            let _ = std::fs::remove_file(&tmp);
            return Err(io(&file, "write", e));
        }
        drop(lock);
        self.prefix = prefix;
        Ok(Some(file))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn config(tag: &str) -> IpcConfig {
        let mut c = IpcConfig::for_instance("boot");
        c.root_path = format!("/tmp/rtdrive-boot-{tag}-{}/", std::process::id());
        c.boot_prefix = true;
        let _ = std::fs::remove_dir_all(&c.root_path);
        c
    }

    #[test]
    fn the_first_process_draws_the_prefix_and_every_other_reads_the_same() {
        let c = config("draw");
        let mut reader = c.clone();
        assert_eq!(reader.resolve_boot_prefix(BootPrefix::Read).unwrap(), None);
        assert_eq!(reader.prefix, c.prefix, "nothing drawn yet: left alone");
        let mut first = c.clone();
        let file = first
            .resolve_boot_prefix(BootPrefix::Draw)
            .unwrap()
            .unwrap();
        assert!(
            parse(&format!("{} 0a-1b", first.prefix)).is_some(),
            "{}",
            first.prefix
        );
        assert_ne!(first.prefix, c.prefix);
        first.validate().unwrap();
        let meta = std::fs::metadata(&file).unwrap();
        assert_eq!(meta.mode() & 0o777, 0o640);
        let root = std::fs::metadata(&c.root_path).unwrap();
        assert_eq!(root.mode() & 0o777, 0o750);
        for mode in [BootPrefix::Draw, BootPrefix::Read] {
            let mut other = c.clone();
            other.resolve_boot_prefix(mode).unwrap();
            assert_eq!(other.prefix, first.prefix);
        }
        // Another boot's file: a new prefix is drawn (the old one may have been seen).
        std::fs::write(
            &file,
            format!("{} 00000000-0000-0000-0000-000000000000\n", first.prefix),
        )
        .unwrap();
        let mut next_boot = c.clone();
        next_boot.resolve_boot_prefix(BootPrefix::Draw).unwrap();
        assert_ne!(next_boot.prefix, first.prefix);
        // Without boot_prefix nothing changes.
        let mut fixed = c.clone();
        fixed.boot_prefix = false;
        assert_eq!(fixed.resolve_boot_prefix(BootPrefix::Draw).unwrap(), None);
        assert_eq!(fixed.prefix, c.prefix);
        std::fs::remove_dir_all(&c.root_path).unwrap();
    }

    #[test]
    fn daemons_starting_at_once_draw_one_prefix() {
        let c = config("race");
        let prefixes: Vec<String> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..8)
                .map(|_| {
                    let mut c = c.clone();
                    s.spawn(move || {
                        c.resolve_boot_prefix(BootPrefix::Draw).unwrap();
                        c.prefix
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert!(prefixes.iter().all(|p| *p == prefixes[0]), "{prefixes:?}");
        std::fs::remove_dir_all(&c.root_path).unwrap();
    }

    #[test]
    fn a_root_path_open_to_others_or_a_prefix_file_others_may_write_is_refused_naming_the_fix() {
        let c = config("open");
        std::fs::create_dir_all(&c.root_path).unwrap();
        std::fs::set_permissions(&c.root_path, std::fs::Permissions::from_mode(0o755)).unwrap();
        let err = c.clone().resolve_boot_prefix(BootPrefix::Draw).unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains(&c.root_path) && text.contains("chmod 0750"),
            "{text}"
        );
        std::fs::set_permissions(&c.root_path, std::fs::Permissions::from_mode(0o750)).unwrap();
        let file = c.boot_prefix_file().unwrap();
        std::fs::write(&file, "rt00000000_ 0a\n").unwrap();
        std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o666)).unwrap();
        let text = c
            .clone()
            .resolve_boot_prefix(BootPrefix::Draw)
            .unwrap_err()
            .to_string();
        assert!(text.contains("may be written by other users"), "{text}");
        assert!(text.contains("remove it"), "{text}");
        std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o600)).unwrap();
        std::fs::write(&file, "garbage\n").unwrap();
        let text = c
            .clone()
            .resolve_boot_prefix(BootPrefix::Draw)
            .unwrap_err()
            .to_string();
        assert!(text.contains("does not hold a prefix"), "{text}");
        std::fs::remove_dir_all(&c.root_path).unwrap();
    }
}
