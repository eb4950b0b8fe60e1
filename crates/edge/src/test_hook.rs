//! A test hook: stall a daemon's real-time thread alone.
//!
//! With `RTDRIVE_TEST_STALL_MS=<ms>` in the environment, SIGUSR2 makes the real-time thread
//! sleep that long once, at its next cycle, while the daemon's other threads run on. A test
//! uses it to show that the systemd watchdog is not petted while only the loop is stuck
//! (SIGSTOP would stop every thread, the petting one included, and prove nothing). Without the
//! variable nothing is installed; with it, the loop's check is one relaxed atomic load.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// The environment variable that arms the hook.
pub const STALL_ENV: &str = "RTDRIVE_TEST_STALL_MS";

/// An armed hook (see the module docs).
#[derive(Debug)]
pub struct StallHook {
    requested: Arc<AtomicBool>,
    stall: std::time::Duration,
}

impl StallHook {
    /// Installs the SIGUSR2 handler when [`STALL_ENV`] is set; `None` otherwise.
    pub fn from_env() -> std::io::Result<Option<StallHook>> {
        let Some(ms) = std::env::var(STALL_ENV)
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
        else {
            return Ok(None);
        };
        let requested = Arc::new(AtomicBool::new(false));
        signal_hook::flag::register(signal_hook::consts::SIGUSR2, Arc::clone(&requested))?;
        Ok(Some(StallHook {
            requested,
            stall: std::time::Duration::from_millis(ms),
        }))
    }

    /// Sleeps the calling thread for the configured time if SIGUSR2 came since the last call.
    pub fn check(&self) {
        if self.requested.swap(false, Ordering::Relaxed) {
            std::thread::sleep(self.stall);
        }
    }
}

/// The environment variable that arms the [`SyscallWatch`]: the file it writes.
pub const SYSCALLS_ENV: &str = "RTDRIVE_TEST_SYSCALLS";
/// After how many cycles of the real-time thread with its peer (a state received, a controller
/// paired) the watch starts (default 2000): the pair's own connections are made by then.
pub const SYSCALLS_AFTER_ENV: &str = "RTDRIVE_TEST_SYSCALLS_AFTER";

/// A test hook: every system call of a real-time thread beyond those its cycle needs, seen by
/// the kernel and written down.
///
/// With [`SYSCALLS_ENV`]`=<file>` in the environment, the real-time thread calls
/// [`SyscallWatch::check`] once per cycle with its peer; after [`SYSCALLS_AFTER_ENV`] of them
/// it installs on
/// itself (and on no other thread) a seccomp filter that lets the cycle's own calls through —
/// the clock and timer sleeps, `ppoll`/`poll` (the waits), the socket calls of iceoryx2's
/// events (`sendto`/`recvfrom`/`sendmsg`/`recvmsg`, the notify and the drain of a wake-up) —
/// and hands every other one to a supervisor thread (`SECCOMP_RET_USER_NOTIF`), which writes
/// its number and name to the file and lets it run on (`SECCOMP_USER_NOTIF_FLAG_CONTINUE`).
/// Nothing is refused: the watch changes what the thread may do in no way; a call it sees costs
/// the thread one round trip to the supervisor (at most its 1 ms poll for the very first one).
///
/// The file holds `armed <tid>` once the filter is on (or `unsupported <why>` when the kernel
/// refuses it), then one line `<nr> <name> <path> @<CLOCK_MONOTONIC ns>` per call seen (the
/// path a call names, `-` for none) and `end @<ns>` at the loop's end. Without the variable nothing is
/// installed and `check` is never called.
#[derive(Debug)]
pub struct SyscallWatch {
    path: std::path::PathBuf,
    after: u64,
    cycles: u64,
    fd: Arc<std::sync::atomic::AtomicI32>,
    tid: Arc<std::sync::atomic::AtomicI64>,
    armed: bool,
}

/// The calls a cycle needs: the clock, the timer sleep, the waits and iceoryx2's event sockets.
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
pub const CYCLE_SYSCALLS: &[(libc::c_long, &str)] = &[
    (libc::SYS_clock_gettime, "clock_gettime"),
    (libc::SYS_clock_nanosleep, "clock_nanosleep"),
    (libc::SYS_nanosleep, "nanosleep"),
    (libc::SYS_ppoll, "ppoll"),
    #[cfg(target_arch = "x86_64")]
    (libc::SYS_poll, "poll"),
    (libc::SYS_sendto, "sendto"),
    (libc::SYS_recvfrom, "recvfrom"),
    (libc::SYS_sendmsg, "sendmsg"),
    (libc::SYS_recvmsg, "recvmsg"),
];

impl SyscallWatch {
    /// The watch when [`SYSCALLS_ENV`] is set (its supervisor thread started, at normal
    /// priority); `None` otherwise. Call it on the real-time thread before its loop.
    pub fn from_env() -> std::io::Result<Option<SyscallWatch>> {
        let Some(path) = std::env::var_os(SYSCALLS_ENV) else {
            return Ok(None);
        };
        let after = std::env::var(SYSCALLS_AFTER_ENV)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(2000);
        let path = std::path::PathBuf::from(path);
        std::fs::write(&path, "")?;
        let fd = Arc::new(std::sync::atomic::AtomicI32::new(-1));
        let tid = Arc::new(std::sync::atomic::AtomicI64::new(0));
        let (supervisor_fd, supervisor_tid) = (Arc::clone(&fd), Arc::clone(&tid));
        let log = path.clone();
        std::thread::Builder::new()
            .name("rtdrive-syscall-watch".into())
            .spawn(move || supervise(&supervisor_fd, &supervisor_tid, &log))?;
        Ok(Some(SyscallWatch {
            path,
            after,
            cycles: 0,
            fd,
            tid,
            armed: false,
        }))
    }

    /// Marks the end of the loop (call it on the watched thread): the supervisor writes `end`,
    /// and what the thread calls from then on (its ports' teardown, its report) comes after.
    /// The mark is a call no cycle makes (`getppid`), so it arrives in order with the others.
    pub fn end(&self) {
        if self.armed {
            // SAFETY: getppid has no preconditions.
            unsafe { libc::getppid() };
        }
    }

    /// Counts a cycle; installs the filter on the calling thread at the configured one.
    pub fn check(&mut self) {
        if self.armed {
            return;
        }
        self.cycles += 1;
        if self.cycles < self.after {
            return;
        }
        self.armed = true;
        // SAFETY: gettid has no preconditions.
        let tid = unsafe { libc::syscall(libc::SYS_gettid) };
        // Once the filter is on, this thread writes nothing (its write would be watched, and
        // wait for the supervisor that is not told of the listener yet): the supervisor says
        // `armed`.
        match install_filter() {
            Ok(fd) => {
                self.tid.store(tid, Ordering::Relaxed);
                self.fd.store(fd, Ordering::Release);
            }
            Err(e) => append(&self.path, &format!("unsupported {e}\n")),
        }
    }
}

fn append(path: &std::path::Path, line: &str) {
    use std::io::Write;
    if let Ok(mut f) = std::fs::OpenOptions::new().append(true).open(path) {
        let _ = f.write_all(line.as_bytes());
    }
}

#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
fn install_filter() -> std::io::Result<i32> {
    #[cfg(target_arch = "x86_64")]
    const ARCH: u32 = 0xc000_003e; // AUDIT_ARCH_X86_64
    #[cfg(target_arch = "aarch64")]
    const ARCH: u32 = 0xc000_00b7; // AUDIT_ARCH_AARCH64
    const RET_ALLOW: u32 = 0x7fff_0000;
    const RET_USER_NOTIF: u32 = 0x7fc0_0000;
    const LD_W_ABS: u16 = 0x20; // BPF_LD | BPF_W | BPF_ABS
    const JEQ_K: u16 = 0x15; // BPF_JMP | BPF_JEQ | BPF_K
    const RET_K: u16 = 0x06; // BPF_RET | BPF_K
    let op = |code, jt, jf, k| libc::sock_filter { code, jt, jf, k };
    let mut prog = vec![
        // seccomp_data.arch at offset 4: another ABI is let through (not ours to judge).
        op(LD_W_ABS, 0, 0, 4),
        op(JEQ_K, 1, 0, ARCH),
        op(RET_K, 0, 0, RET_ALLOW),
        // seccomp_data.nr at offset 0.
        op(LD_W_ABS, 0, 0, 0),
    ];
    for (nr, _) in CYCLE_SYSCALLS {
        prog.push(op(JEQ_K, 0, 1, *nr as u32));
        prog.push(op(RET_K, 0, 0, RET_ALLOW));
    }
    prog.push(op(RET_K, 0, 0, RET_USER_NOTIF));
    let fprog = libc::sock_fprog {
        len: prog.len() as u16,
        filter: prog.as_mut_ptr(),
    };
    const SECCOMP_SET_MODE_FILTER: libc::c_long = 1;
    const SECCOMP_FILTER_FLAG_NEW_LISTENER: libc::c_long = 1 << 3;
    // SAFETY: prctl and seccomp with valid arguments; `fprog` outlives the call (the kernel
    // copies the program). No-new-privs is required without CAP_SYS_ADMIN; it only stops
    // set-uid gains on exec, which a daemon's RT thread never does.
    unsafe {
        if libc::prctl(libc::PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        let fd = libc::syscall(
            libc::SYS_seccomp,
            SECCOMP_SET_MODE_FILTER,
            SECCOMP_FILTER_FLAG_NEW_LISTENER,
            &fprog as *const libc::sock_fprog,
        );
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(fd as i32)
    }
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
fn install_filter() -> std::io::Result<i32> {
    Err(std::io::Error::other(
        "no seccomp watch on this architecture",
    ))
}

/// `struct seccomp_data`.
#[repr(C)]
#[derive(Default)]
struct SeccompData {
    nr: i32,
    arch: u32,
    instruction_pointer: u64,
    args: [u64; 6],
}

/// `struct seccomp_notif`.
#[repr(C)]
#[derive(Default)]
struct SeccompNotif {
    id: u64,
    pid: u32,
    flags: u32,
    data: SeccompData,
}

/// `struct seccomp_notif_resp`.
#[repr(C)]
#[derive(Default)]
struct SeccompNotifResp {
    id: u64,
    val: i64,
    error: i32,
    flags: u32,
}

/// `_IOWR('!', 0, struct seccomp_notif)` and `_IOWR('!', 1, struct seccomp_notif_resp)`.
const NOTIF_RECV: libc::c_ulong = 0xc050_2100;
const NOTIF_SEND: libc::c_ulong = 0xc018_2101;
const USER_NOTIF_FLAG_CONTINUE: u32 = 1;
const _: () = assert!(core::mem::size_of::<SeccompNotif>() == 0x50);
const _: () = assert!(core::mem::size_of::<SeccompNotifResp>() == 0x18);

/// The supervisor: waits for the listener, then lets every call it is told of run on and
/// writes it down. Runs at normal priority on any CPU.
fn supervise(
    fd: &std::sync::atomic::AtomicI32,
    tid: &std::sync::atomic::AtomicI64,
    path: &std::path::Path,
) {
    // SAFETY: plain scheduler calls on this thread (pid 0) with valid arguments.
    unsafe {
        let param = libc::sched_param { sched_priority: 0 };
        libc::sched_setscheduler(0, libc::SCHED_OTHER, &param);
        let mut all: libc::cpu_set_t = core::mem::zeroed();
        for cpu in 0..libc::CPU_SETSIZE as usize {
            libc::CPU_SET(cpu, &mut all);
        }
        libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &all);
    }
    let fd = loop {
        let fd = fd.load(Ordering::Acquire);
        if fd >= 0 {
            break fd;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    };
    append(path, &format!("armed {}\n", tid.load(Ordering::Relaxed)));
    loop {
        let mut notif = SeccompNotif::default();
        // SAFETY: `notif` is a zeroed `struct seccomp_notif`, as the ioctl requires.
        if unsafe { libc::ioctl(fd, NOTIF_RECV, &mut notif as *mut SeccompNotif) } != 0 {
            let e = std::io::Error::last_os_error();
            if e.raw_os_error() == Some(libc::EINTR) || e.raw_os_error() == Some(libc::ENOENT) {
                continue;
            }
            // The watched thread has ended (the filter has no task left).
            return;
        }
        let nr = libc::c_long::from(notif.data.nr);
        // The path a call names, read while the thread still waits in it (the same process:
        // its memory is ours, read with process_vm_readv so that a bad pointer is an error).
        let named = path_argument(nr, &notif.data.args);
        let mut resp = SeccompNotifResp {
            id: notif.id,
            flags: USER_NOTIF_FLAG_CONTINUE,
            ..Default::default()
        };
        // SAFETY: a valid `struct seccomp_notif_resp` for the notification just received.
        unsafe { libc::ioctl(fd, NOTIF_SEND, &mut resp as *mut SeccompNotifResp) };
        let at = monotonic_ns();
        if nr == libc::SYS_getppid {
            append(path, &format!("end @{at}\n"));
        } else {
            append(
                path,
                &format!(
                    "{nr} {} {} @{at}\n",
                    syscall_name(nr),
                    named.as_deref().unwrap_or("-")
                ),
            );
        }
    }
}

/// `CLOCK_MONOTONIC` in ns (the daemons' and the tests' clock).
fn monotonic_ns() -> u64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid timespec for the call to fill.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut t) };
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

/// The file a call of the watched thread names (`openat`, `newfstatat`, `unlink`, `unlinkat`,
/// `connect`'s Unix socket path), if it is one of those.
fn path_argument(nr: libc::c_long, args: &[u64; 6]) -> Option<String> {
    let (pointer, skip) = match nr {
        #[cfg(target_arch = "x86_64")]
        libc::SYS_unlink => (args[0], 0),
        libc::SYS_openat | libc::SYS_newfstatat | libc::SYS_unlinkat => (args[1], 0),
        // `struct sockaddr_un`: sun_family (2 bytes), then the path.
        libc::SYS_connect => (args[1], 2),
        _ => return None,
    };
    let mut buffer = [0u8; 256];
    let local = libc::iovec {
        iov_base: buffer.as_mut_ptr().cast(),
        iov_len: buffer.len(),
    };
    let remote = libc::iovec {
        iov_base: (pointer as usize + skip) as *mut libc::c_void,
        iov_len: buffer.len(),
    };
    // SAFETY: reads into `buffer`, which outlives the call; a remote range that is not mapped
    // is an error of the call, not a fault of this thread.
    let read = unsafe { libc::process_vm_readv(libc::getpid(), &local, 1, &remote, 1, 0) };
    if read <= 0 {
        return None;
    }
    let bytes = &buffer[..read as usize];
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(bytes.len());
    Some(String::from_utf8_lossy(&bytes[..end]).replace(' ', "_"))
}

/// The name of a few calls a test may meet (the number otherwise).
pub fn syscall_name(nr: libc::c_long) -> &'static str {
    const NAMES: &[(libc::c_long, &str)] = &[
        (libc::SYS_openat, "openat"),
        (libc::SYS_close, "close"),
        (libc::SYS_mmap, "mmap"),
        (libc::SYS_munmap, "munmap"),
        (libc::SYS_mprotect, "mprotect"),
        (libc::SYS_newfstatat, "newfstatat"),
        (libc::SYS_fstat, "fstat"),
        (libc::SYS_unlinkat, "unlinkat"),
        (libc::SYS_read, "read"),
        (libc::SYS_write, "write"),
        (libc::SYS_futex, "futex"),
        (libc::SYS_ftruncate, "ftruncate"),
        (libc::SYS_getdents64, "getdents64"),
        (libc::SYS_flock, "flock"),
        (libc::SYS_madvise, "madvise"),
        (libc::SYS_socket, "socket"),
        (libc::SYS_bind, "bind"),
        (libc::SYS_connect, "connect"),
        (libc::SYS_sched_yield, "sched_yield"),
        (libc::SYS_getpid, "getpid"),
        (libc::SYS_gettid, "gettid"),
        (libc::SYS_rt_sigprocmask, "rt_sigprocmask"),
        (libc::SYS_fcntl, "fcntl"),
        #[cfg(target_arch = "x86_64")]
        (libc::SYS_unlink, "unlink"),
        (libc::SYS_fchmod, "fchmod"),
        (libc::SYS_lseek, "lseek"),
        (libc::SYS_getrusage, "getrusage"),
        (libc::SYS_getcpu, "getcpu"),
    ];
    NAMES
        .iter()
        .find(|(n, _)| *n == nr)
        .map_or("?", |(_, name)| name)
}
