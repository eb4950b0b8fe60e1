//! [`Claim`]: one daemon per instance and role, decided before anything is opened; and
//! [`check_ownership`]: iceoryx2's files belong to the user who runs rtdrive.
//!
//! ## Why a lock and not a look
//!
//! "Is a controller of this instance already running?" answered by listing iceoryx2's nodes
//! leaves a window between the look and the node's creation: two controllers started at the
//! same moment both see none, both create nodes and services, and race inside iceoryx2's
//! service creation, where either may lose with an error that names neither the instance nor
//! the other process. An exclusive `flock(2)` on a file per instance and role has no window:
//! the kernel grants it to exactly one process, holds it for that process's life and releases
//! it when the process ends however it ends (SIGKILL included), so a crash leaves no stale
//! claim to clean. The holder writes its pid into the file so that a loser can name it. The
//! files (`<root_path><prefix><instance>.<role>.claim`, a few bytes) stay after the run:
//! removing a lock file that another process may have just opened would let two processes
//! hold "the" lock.
//!
//! ## Why ownership is checked
//!
//! iceoryx2 0.10 creates its node-counter segment
//! (`/dev/shm/<prefix><type hash>_node.<version>.global_mgmt`) with mode 0666 whatever the umask (`enable_global_access(true)` in its
//! `src/node/global_management_segment.rs`), and it outlives every run. Another local user who
//! pre-creates or overwrites it, or the root path, makes every later node creation fail with
//! `UnableToGenerateUniqueNodeId` — or, worse, shares a namespace with rtdrive. So every node
//! this crate opens restricts the segment to its user right after iceoryx2 made it
//! ([`restrict_global_segments`], from [`crate::open_node`]), and a process that finds the
//! segment or the root path owned by another user, or the segment still writable by others,
//! refuses to start and names the file, its owner and the fix, so the operator knows what to
//! remove, rather than failing later inside iceoryx2.

use std::fs::{DirBuilder, File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::config::{ConfigError, IpcConfig};
use crate::names::Role;

/// Where POSIX shared-memory objects appear as files on Linux.
const SHM_DIR: &str = "/dev/shm";

/// How long a loser waits for the holder to write its pid (it does so right after locking).
const PID_WAIT: Duration = Duration::from_millis(200);

/// How long a segment of ours that others may write is given to be restricted by the process
/// that is creating it right now (it does so within microseconds) before it is refused.
const RESTRICT_WAIT: Duration = Duration::from_millis(200);

/// The exclusive claim of one instance's `role`, held until dropped or the process ends.
#[derive(Debug)]
pub struct Claim {
    path: PathBuf,
    // Holds the lock: closing the descriptor releases it.
    _file: File,
}

impl Claim {
    /// Claims `role` of `config`'s instance for this process, or names the process that holds it.
    ///
    /// Creates the root path if it is missing (mode 0755, as iceoryx2 would), then checks
    /// ownership ([`check_ownership`]).
    pub fn take(config: &IpcConfig, role: Role) -> Result<Claim, ClaimError> {
        let root = config.root_path()?;
        if let Err(e) = DirBuilder::new().recursive(true).mode(0o755).create(&root) {
            return Err(OwnershipError::Io(FileError {
                path: root.into(),
                op: "create",
                source: e,
            })
            .into());
        }
        check_ownership(config)?;
        let instance = config.instance_name()?;
        let path = PathBuf::from(format!("{root}{}{instance}.{role}.claim", config.prefix));
        let io = |op, source| {
            ClaimError::Io(FileError {
                path: path.clone(),
                op,
                source,
            })
        };
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .mode(0o644)
            .custom_flags(libc::O_CLOEXEC | libc::O_NOFOLLOW)
            .open(&path)
            .map_err(|e| io("open", e))?;
        check_owner(&path, &file.metadata().map_err(|e| io("stat", e))?)?;
        // SAFETY: a valid open descriptor; LOCK_NB makes this non-blocking.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let e = std::io::Error::last_os_error();
            if e.raw_os_error() != Some(libc::EWOULDBLOCK) {
                return Err(io("lock", e));
            }
            return Err(ClaimError::Held {
                instance: config.instance.clone(),
                role,
                pid: holder_pid(&mut file),
            });
        }
        file.set_len(0).map_err(|e| io("truncate", e))?;
        file.seek(SeekFrom::Start(0))
            .and_then(|_| writeln!(file, "{}", std::process::id()))
            .and_then(|_| file.flush())
            .map_err(|e| io("write", e))?;
        Ok(Claim { path, _file: file })
    }

    /// The claim file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// The pid the holder wrote, waiting briefly for a holder that has locked but not yet written.
fn holder_pid(file: &mut File) -> Option<i32> {
    let until = Instant::now() + PID_WAIT;
    loop {
        let mut text = String::new();
        let read = file
            .seek(SeekFrom::Start(0))
            .and_then(|_| file.read_to_string(&mut text));
        if let (Ok(_), Ok(pid)) = (read, text.trim().parse::<i32>()) {
            return Some(pid);
        }
        if Instant::now() >= until {
            return None;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// [`Claim::take`] failed.
#[derive(Debug, thiserror::Error)]
pub enum ClaimError {
    /// Another process holds the claim.
    #[error("instance `{instance}` already has a running {role} ({}): stop it first, or start this one with another --instance", match pid { Some(p) => format!("pid {p}"), None => "pid not known yet".to_owned() })]
    Held {
        /// The instance.
        instance: String,
        /// The claimed role.
        role: Role,
        /// The holder's pid, as it wrote it.
        pid: Option<i32>,
    },
    /// The root path or the global file belongs to another user.
    #[error(transparent)]
    Ownership(#[from] OwnershipError),
    /// The [`IpcConfig`] is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The claim file could not be used.
    #[error(transparent)]
    Io(#[from] FileError),
}

/// A file or directory could not be used.
#[derive(Debug, thiserror::Error)]
#[error("cannot {op} {}: {source}", path.display())]
pub struct FileError {
    /// The file or directory.
    pub path: PathBuf,
    /// What was being done.
    pub op: &'static str,
    /// The system's reason.
    #[source]
    pub source: std::io::Error,
}

/// A file iceoryx2 relies on is not this user's to use.
#[derive(Debug, thiserror::Error)]
pub enum OwnershipError {
    /// The file belongs to another user.
    #[error(
        "{} belongs to user {owner} (mode {mode:04o}), not to {me} who runs this: {}",
        path.display(),
        fix_for(path, owner)
    )]
    ForeignOwner {
        /// The file or directory.
        path: PathBuf,
        /// Its owner's name (or uid).
        owner: String,
        /// The effective user of this process.
        me: String,
        /// Its permission bits.
        mode: u32,
    },
    /// iceoryx2's node-counter segment may be written by other users.
    #[error(
        "{} may be written by other users (mode {mode:04o}): any of them could overwrite it and \
         keep every rtdrive process from starting; it was left so by a crash while it was \
         created, or by an rtdrive before this one (which restricts it to 0600 right after \
         creating it): stop rtdrive's units, remove it (rm {}) and start again",
        path.display(),
        path.display()
    )]
    WritableSegment {
        /// The segment.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// The root path may be entered by other users while the prefix is drawn per boot.
    #[error(
        "{} may be entered by other users (mode {mode:04o}), and ipc.boot_prefix keeps the \
         prefix in it: use a root_path only its owner and group may enter (chmod 0750; the units' \
         RuntimeDirectory /run/rtdrive/ is made so)",
        path.display()
    )]
    OpenRoot {
        /// The directory.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// The root path may be written by any user.
    #[error(
        "{} is writable by every user (mode {mode:04o}): another user could pre-create iceoryx2's \
         files in it; use a root_path only its owner may write (chmod o-w)",
        path.display()
    )]
    WorldWritable {
        /// The directory.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// The root path could not be examined or created.
    #[error(transparent)]
    Io(#[from] FileError),
    /// The [`IpcConfig`] is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
}

impl OwnershipError {
    /// Whether this is the "another user's files" case (the client's permission denied).
    pub fn is_foreign_owner(&self) -> bool {
        matches!(self, OwnershipError::ForeignOwner { .. })
    }
}

fn fix_for(path: &Path, owner: &str) -> String {
    if path.starts_with(SHM_DIR) {
        format!(
            "permission denied; if {owner} runs rtdrive here, run this as that user (sudo -u {owner} rtdrive …); \
             otherwise the file was planted: stop rtdrive's units, remove it and start again"
        )
    } else {
        format!(
            "permission denied; run this as that user (sudo -u {owner} rtdrive …), or give this \
             user its own [ipc] root_path and prefix"
        )
    }
}

/// Checks that `config`'s root path and iceoryx2's node-counter segment in `/dev/shm` (each if
/// it exists) belong to this process's effective user, that the root path is not writable by
/// every user (nor enterable, with [`IpcConfig::boot_prefix`]), and that the segment is not
/// writable by other users (a segment being created right now is given [`RESTRICT_WAIT`] to be
/// restricted by its creator).
pub fn check_ownership(config: &IpcConfig) -> Result<(), OwnershipError> {
    let root = PathBuf::from(config.root_path()?);
    let io = |path: &Path, op, source| {
        OwnershipError::Io(FileError {
            path: path.to_owned(),
            op,
            source,
        })
    };
    match std::fs::symlink_metadata(&root) {
        Ok(meta) => {
            check_owner(&root, &meta)?;
            let mode = meta.mode() & 0o7777;
            if mode & 0o002 != 0 {
                return Err(OwnershipError::WorldWritable { path: root, mode });
            }
            if config.boot_prefix && mode & 0o007 != 0 {
                return Err(OwnershipError::OpenRoot { path: root, mode });
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(io(&root, "stat", e)),
    }
    for path in global_segments(config) {
        let until = Instant::now() + RESTRICT_WAIT;
        loop {
            match std::fs::symlink_metadata(&path) {
                Ok(meta) => {
                    check_owner(&path, &meta)?;
                    let mode = meta.mode() & 0o7777;
                    if mode & 0o022 == 0 {
                        break;
                    }
                    if Instant::now() >= until {
                        return Err(OwnershipError::WritableSegment { path, mode });
                    }
                    std::thread::sleep(Duration::from_millis(2));
                }
                // Removed between listing and looking: nothing to check.
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => break,
                Err(e) => return Err(io(&path, "stat", e)),
            }
        }
    }
    Ok(())
}

/// The name of the node-counter segment iceoryx2 0.10.0 makes, after the prefix: the SHA-1 of
/// its storage type's name and the version (`the_global_segment_iceoryx2_creates_is_the_one_checked`
/// holds it to what iceoryx2 creates). Known, it is restricted without listing `/dev/shm` first,
/// which on a machine with many objects there took longer than the restriction itself.
pub const GLOBAL_SEGMENT_SUFFIX: &str =
    "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_node.0_10_0.global_mgmt";

/// Restricts iceoryx2's node-counter segments of `config`'s prefix that belong to this user to
/// mode 0600 (see the module docs): first the one of this iceoryx2 version, by its name, then
/// any other the listing finds; a segment of another user, or one that is not a regular file,
/// is left alone. [`crate::open_node`] calls it right after the segment is made.
pub fn restrict_global_segments(config: &IpcConfig) -> Result<(), FileError> {
    let known = PathBuf::from(format!(
        "{SHM_DIR}/{}{GLOBAL_SEGMENT_SUFFIX}",
        config.prefix
    ));
    restrict(&known)?;
    for path in global_segments(config) {
        if path != known {
            restrict(&path)?;
        }
    }
    Ok(())
}

/// Mode 0600 for the segment at `path` if it is this user's regular file and open to others.
fn restrict(path: &Path) -> Result<(), FileError> {
    let err = |op, source| FileError {
        path: path.to_owned(),
        op,
        source,
    };
    let file = match OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW | libc::O_NONBLOCK | libc::O_CLOEXEC)
        .open(path)
    {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        // Another user's, 0600: not ours to change (the ownership check names it).
        Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => return Ok(()),
        Err(e) if e.raw_os_error() == Some(libc::ELOOP) => return Ok(()),
        Err(e) => return Err(err("open", e)),
    };
    let meta = file.metadata().map_err(|e| err("stat", e))?;
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    if !meta.is_file() || meta.uid() != me || meta.mode() & 0o077 == 0 {
        return Ok(());
    }
    // SAFETY: a valid open descriptor.
    if unsafe { libc::fchmod(file.as_raw_fd(), 0o600) } != 0 {
        return Err(err("chmod", std::io::Error::last_os_error()));
    }
    Ok(())
}

/// iceoryx2's node-counter segments of `config`'s prefix in `/dev/shm`, one per iceoryx2
/// version that used the prefix: `<prefix><type hash>_node.<version>.global_mgmt`, where the
/// type hash is the 40 hex digits of the SHA-1 of the segment's Rust type name. The segment does
/// not live under the root path: every root path with this prefix shares it.
pub fn global_segments(config: &IpcConfig) -> Vec<PathBuf> {
    let Ok(dir) = std::fs::read_dir(SHM_DIR) else {
        return Vec::new();
    };
    let is_segment = |name: &str| {
        let Some(rest) = name.strip_prefix(config.prefix.as_str()) else {
            return false;
        };
        let Some((hash, tail)) = rest.split_once("_node.") else {
            return false;
        };
        hash.len() == 40
            && hash.bytes().all(|b| b.is_ascii_hexdigit())
            && tail.ends_with(".global_mgmt")
    };
    let mut found: Vec<PathBuf> = dir
        .filter_map(Result::ok)
        .filter(|e| is_segment(&e.file_name().to_string_lossy()))
        .map(|e| e.path())
        .collect();
    found.sort();
    found
}

fn check_owner(path: &Path, meta: &std::fs::Metadata) -> Result<(), OwnershipError> {
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    if meta.uid() == me {
        return Ok(());
    }
    Err(OwnershipError::ForeignOwner {
        path: path.to_owned(),
        owner: user_name(meta.uid()),
        me: user_name(me),
        mode: meta.mode() & 0o7777,
    })
}

/// The login name of `uid`, or the number when it has none.
fn user_name(uid: libc::uid_t) -> String {
    let mut buf = vec![0u8; 1024];
    // SAFETY: zeroed passwd is a valid out-parameter for getpwuid_r.
    let mut pwd: libc::passwd = unsafe { std::mem::zeroed() };
    let mut result: *mut libc::passwd = std::ptr::null_mut();
    // SAFETY: every pointer is valid for the call; buf outlives the use of pwd's strings.
    let rc = unsafe {
        libc::getpwuid_r(
            uid,
            &mut pwd,
            buf.as_mut_ptr().cast(),
            buf.len(),
            &mut result,
        )
    };
    if rc == 0 && !result.is_null() {
        // SAFETY: getpwuid_r succeeded, so pw_name points to a NUL-terminated string in buf.
        let name = unsafe { std::ffi::CStr::from_ptr(pwd.pw_name) };
        return name.to_string_lossy().into_owned();
    }
    format!("uid {uid}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(tag: &str) -> IpcConfig {
        let mut c = IpcConfig::for_instance(format!("claim-{tag}-{}", std::process::id()));
        c.root_path = format!("/tmp/rtdrive-claim-{tag}-{}/", std::process::id());
        // This process's own node-counter segment (one per prefix on the machine).
        c.prefix = format!("c{:x}_", std::process::id());
        c
    }

    #[test]
    fn a_second_claim_of_one_role_names_the_holder_and_a_released_claim_can_be_taken_again() {
        let c = config("second");
        let first = Claim::take(&c, Role::Controller).unwrap();
        match Claim::take(&c, Role::Controller) {
            Err(ClaimError::Held { pid, role, .. }) => {
                assert_eq!(pid, Some(std::process::id() as i32));
                assert_eq!(role, Role::Controller);
            }
            other => panic!("expected Held, got {other:?}"),
        }
        let err = Claim::take(&c, Role::Controller).unwrap_err().to_string();
        assert!(
            err.contains(&format!(
                "instance `{}` already has a running controller (pid {})",
                c.instance,
                std::process::id()
            )),
            "{err}"
        );
        // Another role of the same instance is a separate claim.
        let plant = Claim::take(&c, Role::Plant).unwrap();
        drop(first);
        let again = Claim::take(&c, Role::Controller).unwrap();
        drop((again, plant));
        std::fs::remove_dir_all(&c.root_path).unwrap();
    }

    #[test]
    fn the_global_segment_iceoryx2_creates_is_the_one_checked() {
        let mut c = config("segment");
        c.prefix = format!("s{:x}_", std::process::id());
        assert!(global_segments(&c).is_empty());
        let node = crate::open_node(&c, "rtdrive-bench-segment").unwrap();
        let found = global_segments(&c);
        assert_eq!(found.len(), 1, "{found:?}");
        // The name restrict_global_segments tries first, before listing /dev/shm.
        assert_eq!(
            found[0].file_name().unwrap().to_str().unwrap(),
            format!("{}{GLOBAL_SEGMENT_SUFFIX}", c.prefix)
        );
        // A longer prefix that starts with this one is another namespace.
        let mut longer = c.clone();
        longer.prefix = format!("{}x", c.prefix);
        assert!(global_segments(&longer).is_empty());
        check_ownership(&c).unwrap();
        drop(node);
        let _ = std::fs::remove_file(&found[0]);
        std::fs::remove_dir_all(&c.root_path).unwrap();
    }

    #[test]
    fn a_node_leaves_the_global_segment_closed_to_other_users_and_one_left_open_is_refused() {
        use std::os::unix::fs::PermissionsExt;
        let mut c = config("restricted");
        c.prefix = format!("r{:x}_", std::process::id());
        let node = crate::open_node(&c, "rtdrive-bench-restricted").unwrap();
        let segment = global_segments(&c).pop().expect("the segment");
        let mode = std::fs::metadata(&segment).unwrap().mode() & 0o777;
        assert_eq!(
            mode, 0o600,
            "iceoryx2 makes it 0666; open_node restricts it"
        );
        // Another node of the same user opens it as before.
        drop(crate::open_node(&c, "rtdrive-bench-restricted2").unwrap());
        // Left open (a crash between iceoryx2's creation and the restriction, an older rtdrive):
        // refused at start, naming the file and the fix.
        std::fs::set_permissions(&segment, std::fs::Permissions::from_mode(0o666)).unwrap();
        let err = Claim::take(&c, Role::Controller).unwrap_err();
        let text = err.to_string();
        assert!(
            matches!(
                err,
                ClaimError::Ownership(OwnershipError::WritableSegment { mode: 0o666, .. })
            ),
            "{err:?}"
        );
        assert!(text.contains(segment.to_str().unwrap()), "{text}");
        assert!(text.contains("remove it"), "{text}");
        drop(node);
        let _ = std::fs::remove_file(&segment);
        std::fs::remove_dir_all(&c.root_path).unwrap();
    }

    #[test]
    fn an_overwritten_global_segment_fails_node_creation_naming_the_file_and_the_fix() {
        let mut c = config("overwritten");
        c.prefix = format!("o{:x}_", std::process::id());
        drop(crate::open_node(&c, "rtdrive-bench-overwritten").unwrap());
        let segment = global_segments(&c).pop().expect("the segment");
        // What any local user may do to the 0666 file.
        std::fs::write(&segment, b"garbage garbage garbage").unwrap();
        let err = crate::open_node(&c, "rtdrive-bench-overwritten").unwrap_err();
        let _ = std::fs::remove_file(&segment);
        let _ = std::fs::remove_dir_all(&c.root_path);
        assert!(
            matches!(err, crate::NodeError::GlobalSegment { .. }),
            "{err:?}"
        );
        let text = err.to_string();
        assert!(text.contains(segment.to_str().unwrap()), "{text}");
        assert!(text.contains("remove it and start again"), "{text}");
    }

    #[test]
    fn a_world_writable_root_path_is_refused_naming_it() {
        use std::os::unix::fs::PermissionsExt;
        let c = config("writable");
        std::fs::create_dir_all(&c.root_path).unwrap();
        std::fs::set_permissions(&c.root_path, std::fs::Permissions::from_mode(0o777)).unwrap();
        let err = Claim::take(&c, Role::Plant).unwrap_err();
        assert!(
            matches!(
                err,
                ClaimError::Ownership(OwnershipError::WorldWritable { mode: 0o777, .. })
            ),
            "{err:?}"
        );
        assert!(err.to_string().contains(&c.root_path), "{err}");
        std::fs::remove_dir_all(&c.root_path).unwrap();
    }

    #[test]
    fn a_root_path_of_another_user_is_refused_naming_its_owner() {
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            eprintln!("skipped: changing a directory's owner needs root");
            return;
        }
        let c = config("foreign");
        std::fs::create_dir_all(&c.root_path).unwrap();
        let path = std::ffi::CString::new(c.root_path.clone()).unwrap();
        // SAFETY: a valid NUL-terminated path; uid/gid 65534 is `nobody` on Debian.
        assert_eq!(unsafe { libc::chown(path.as_ptr(), 65534, 65534) }, 0);
        let err = Claim::take(&c, Role::Controller).unwrap_err();
        let text = err.to_string();
        assert!(
            matches!(err, ClaimError::Ownership(ref o) if o.is_foreign_owner()),
            "{err:?}"
        );
        assert!(text.contains(&c.root_path), "{text}");
        assert!(text.contains("belongs to user nobody"), "{text}");
        assert!(text.contains("sudo -u nobody"), "{text}");
        std::fs::remove_dir_all(&c.root_path).unwrap();
    }

    #[test]
    fn a_global_segment_planted_by_another_user_is_refused_naming_the_file() {
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            eprintln!("skipped: planting another user's file needs root");
            return;
        }
        let mut c = config("planted");
        c.prefix = format!("p{:x}_", std::process::id());
        let planted = PathBuf::from(format!(
            "{SHM_DIR}/{}9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_node.0_10_0.global_mgmt",
            c.prefix
        ));
        std::fs::write(&planted, b"").unwrap();
        let path = std::ffi::CString::new(planted.to_str().unwrap()).unwrap();
        // SAFETY: a valid NUL-terminated path; uid/gid 65534 is `nobody` on Debian.
        assert_eq!(unsafe { libc::chown(path.as_ptr(), 65534, 65534) }, 0);
        assert_eq!(global_segments(&c), vec![planted.clone()]);
        let text = Claim::take(&c, Role::Plant).unwrap_err().to_string();
        std::fs::remove_file(&planted).unwrap();
        assert!(text.contains(planted.to_str().unwrap()), "{text}");
        assert!(text.contains("belongs to user nobody"), "{text}");
        assert!(text.contains("remove it"), "{text}");
        // Without it, the same configuration is claimed.
        drop(Claim::take(&c, Role::Plant).unwrap());
        std::fs::remove_dir_all(&c.root_path).unwrap();
    }
}
