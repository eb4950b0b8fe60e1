//! A serial port with bounded-time I/O: raw termios, any baud rate, reads with a deadline.
//!
//! # Overview
//!
//! [`SerialPort::open`] opens a tty non-blocking, puts it in raw 8N1 mode and sets the baud rate
//! with `termios2`/`BOTHER`, so the DYNAMIXEL rates above the POSIX table (2, 3, 4, 4.5 Mbps) and
//! anything in between work. [`SerialPort::read_until`] waits with `ppoll(2)` until bytes arrive
//! or an absolute `CLOCK_MONOTONIC` deadline passes; [`SerialPort::write_all`] likewise. No call
//! allocates, so the port can be used on the real-time loop thread.
//!
//! # Why deadlines and not timeouts
//!
//! A bus transaction has one budget (say 1 ms from the request). Re-arming a relative timeout
//! after each partial read would stretch that budget by every wake-up's latency; computing the
//! time left to one absolute deadline keeps a missing reply's cost at exactly the budget.
//!
//! # The port is the plant's alone
//!
//! [`SerialPort::open`] takes an exclusive `flock(2)` on the device before it changes anything on
//! it, then sets `TIOCEXCL`. The lock refuses a second rtdrive plant (root's too: `flock` knows no
//! privilege) before it has written a byte or touched the line settings the first one runs on —
//! a second plant that got as far as its start-up would switch the servos' torque off under the
//! first. `TIOCEXCL` makes the kernel refuse every later `open` of the tty with `EBUSY` to
//! processes without `CAP_SYS_ADMIN` (a terminal program, a script of another member of the
//! adapter's group), which take no lock. Dropping the port clears `TIOCEXCL` again (the flag
//! belongs to the tty, which outlives this descriptor when another one is open, as a pty's is).
//! Root can still open the tty, and a process that opened it before the plant keeps its
//! descriptor: for those the bridge checks the servos' tables itself
//! ([`crate::backend`], "Tables changed behind the bridge").
//!
//! # USB adapters
//!
//! FTDI-based adapters (the U2D2 among them) hold received bytes for up to their *latency timer*
//! (default 16 ms) before sending a USB packet, which dwarfs a 1 Mbps transaction. On Linux the
//! timer is `/sys/bus/usb-serial/devices/<tty>/latency_timer`; [`latency_timer_warning`] reads it
//! and says so when it is above 1 ms.

use std::ffi::CString;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::path::Path;

use thiserror::Error;

/// Why a port could not be opened or configured.
#[derive(Debug, Error)]
pub enum OpenError {
    /// `open(2)` failed.
    #[error("cannot open {path}: {source}")]
    Open {
        /// The path.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// A termios call failed.
    #[error("cannot configure {path} ({step}): {source}")]
    Configure {
        /// The path (or "fd").
        path: String,
        /// Which step.
        step: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// Another process holds the port: its `flock` (another rtdrive plant), or its
    /// `TIOCEXCL` (`open` failed with `EBUSY`).
    #[error(
        "cannot open {path}: the port is in use by another process ({holder}); one plant per \
         bus: stop the other one, or give this instance a port of its own"
    )]
    Busy {
        /// The path.
        path: String,
        /// Who holds it, as far as can be seen (`pid 1234, rtdrive-plant`; or how it refused).
        holder: String,
    },
    /// The baud rate is outside the supported range.
    #[error("baud rate {baud} outside 9600 ..= 4 500 000")]
    Baud {
        /// The rate asked for.
        baud: u32,
    },
}

/// An I/O failure on an open port. `Copy`, for the real-time path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum IoError {
    /// The other end went away (pty master closed, adapter unplugged).
    #[error("the port hung up")]
    Hangup,
    /// The deadline passed before every byte was written.
    #[error("write did not complete before its deadline")]
    WriteTimeout,
    /// Any other OS error.
    #[error("OS error {errno}")]
    Os {
        /// `errno`.
        errno: i32,
    },
}

fn errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

/// `CLOCK_MONOTONIC` now, ns.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until `CLOCK_MONOTONIC` reaches `deadline_ns` (returns at once if it has).
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: valid timespec; no remainder needed with TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            return;
        }
    }
}

/// Time `bytes` take on a UART at `baud` with 10 bits per byte (start, 8 data, stop), ns.
pub fn wire_time_ns(bytes: usize, baud: u32) -> u64 {
    (bytes as u64 * 10 * 1_000_000_000).div_ceil(baud.max(1) as u64)
}

/// `CBAUD` of the generic Linux termios layout (x86, arm, riscv).
const CBAUD: libc::tcflag_t = 0o010017;

/// Puts `fd` in raw 8N1 mode at `baud` (or leaves the speed alone with `None`).
fn configure_raw(fd: RawFd, baud: Option<u32>, path: &str) -> Result<(), OpenError> {
    let err = |step: &'static str| OpenError::Configure {
        path: path.to_string(),
        step,
        source: std::io::Error::last_os_error(),
    };
    // SAFETY: termios2 is plain data; the ioctls fill/read it.
    let mut t: libc::termios2 = unsafe { std::mem::zeroed() };
    if unsafe { libc::ioctl(fd, libc::TCGETS2, &mut t) } != 0 {
        return Err(err("TCGETS2"));
    }
    t.c_iflag &= !(libc::IGNBRK
        | libc::BRKINT
        | libc::PARMRK
        | libc::ISTRIP
        | libc::INLCR
        | libc::IGNCR
        | libc::ICRNL
        | libc::IXON
        | libc::IXOFF
        | libc::IXANY);
    t.c_oflag &= !libc::OPOST;
    t.c_lflag &= !(libc::ECHO | libc::ECHONL | libc::ICANON | libc::ISIG | libc::IEXTEN);
    t.c_cflag &= !(libc::CSIZE | libc::PARENB | libc::CSTOPB | libc::CRTSCTS);
    t.c_cflag |= libc::CS8 | libc::CLOCAL | libc::CREAD;
    if let Some(baud) = baud {
        t.c_cflag &= !(CBAUD | (CBAUD << libc::IBSHIFT));
        t.c_cflag |= libc::BOTHER | (libc::BOTHER << libc::IBSHIFT);
        t.c_ispeed = baud;
        t.c_ospeed = baud;
    }
    t.c_cc[libc::VMIN] = 0;
    t.c_cc[libc::VTIME] = 0;
    if unsafe { libc::ioctl(fd, libc::TCSETS2, &t) } != 0 {
        return Err(err("TCSETS2"));
    }
    Ok(())
}

/// An open serial port (or pty end) in raw, non-blocking mode.
#[derive(Debug)]
pub struct SerialPort {
    fd: OwnedFd,
    baud: u32,
    /// This descriptor set `TIOCEXCL` (cleared again on drop).
    exclusive: bool,
}

/// `dev:ino` of `/proc/locks` for the file open on `fd` (`MAJOR:MINOR:INODE` of the filesystem
/// holding the node, major and minor in hex, as the kernel prints them).
fn lock_key(fd: RawFd) -> Option<String> {
    // SAFETY: fstat fills a plain struct.
    let mut st: libc::stat = unsafe { std::mem::zeroed() };
    if unsafe { libc::fstat(fd, &mut st) } != 0 {
        return None;
    }
    let (major, minor) = (libc::major(st.st_dev), libc::minor(st.st_dev));
    Some(format!("{major:02x}:{minor:02x}:{}", st.st_ino))
}

/// Who holds the `flock` on the file open on `fd`: `pid N, COMM` from `/proc/locks`, or why that
/// cannot be seen (a unit with `ProcSubset=pid` has no `/proc/locks`).
fn lock_holder(fd: RawFd) -> String {
    let unseen =
        "it holds an exclusive lock on it (flock), as a running rtdrive plant does".to_string();
    let (Some(key), Ok(locks)) = (lock_key(fd), std::fs::read_to_string("/proc/locks")) else {
        return unseen;
    };
    // `1: FLOCK  ADVISORY  WRITE 1234 00:05:87 0 EOF`
    for line in locks.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() >= 6 && f[1] == "FLOCK" && f[5] == key {
            let comm = std::fs::read_to_string(format!("/proc/{}/comm", f[4]))
                .map(|c| c.trim().to_string())
                .unwrap_or_else(|_| "?".into());
            return format!(
                "pid {}, {comm}, holds an exclusive lock on it (flock)",
                f[4]
            );
        }
    }
    unseen
}

impl SerialPort {
    /// Opens `path` at `baud` (9600 ..= 4 500 000), for this process alone: an exclusive
    /// `flock` first (refused: [`OpenError::Busy`], the port untouched), then `TIOCEXCL`, then
    /// the line settings (see the [module docs](self)).
    pub fn open(path: &str, baud: u32) -> Result<Self, OpenError> {
        if !(9_600..=4_500_000).contains(&baud) {
            return Err(OpenError::Baud { baud });
        }
        let c = CString::new(path).map_err(|e| OpenError::Open {
            path: path.to_string(),
            source: std::io::Error::new(std::io::ErrorKind::InvalidInput, e),
        })?;
        // SAFETY: valid C string.
        let fd = unsafe {
            libc::open(
                c.as_ptr(),
                libc::O_RDWR | libc::O_NOCTTY | libc::O_NONBLOCK | libc::O_CLOEXEC,
            )
        };
        if fd < 0 {
            let source = std::io::Error::last_os_error();
            if source.raw_os_error() == Some(libc::EBUSY) {
                return Err(OpenError::Busy {
                    path: path.to_string(),
                    holder: "it opened the port exclusively (TIOCEXCL): open(2) says \
                             \"Device or resource busy\""
                        .into(),
                });
            }
            return Err(OpenError::Open {
                path: path.to_string(),
                source,
            });
        }
        // SAFETY: fd was just opened and is owned here.
        let fd = unsafe { OwnedFd::from_raw_fd(fd) };
        // Before anything is changed on the port: a second plant must leave the first one's
        // line settings and bytes alone.
        // SAFETY: flock on an owned fd.
        if unsafe { libc::flock(fd.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let source = std::io::Error::last_os_error();
            if source.raw_os_error() == Some(libc::EWOULDBLOCK) {
                return Err(OpenError::Busy {
                    path: path.to_string(),
                    holder: lock_holder(fd.as_raw_fd()),
                });
            }
            return Err(OpenError::Configure {
                path: path.to_string(),
                step: "flock",
                source,
            });
        }
        // SAFETY: plain ioctl on an owned fd.
        if unsafe { libc::ioctl(fd.as_raw_fd(), libc::TIOCEXCL) } != 0 {
            return Err(OpenError::Configure {
                path: path.to_string(),
                step: "TIOCEXCL",
                source: std::io::Error::last_os_error(),
            });
        }
        let port = SerialPort {
            fd,
            baud,
            exclusive: true,
        };
        configure_raw(port.fd.as_raw_fd(), Some(baud), path)?;
        port.discard_input();
        Ok(port)
    }

    /// Whether the tty is in exclusive mode (`TIOCGEXCL`): no further `open` but root's.
    pub fn is_exclusive(&self) -> bool {
        let mut v: libc::c_int = 0;
        // SAFETY: TIOCGEXCL writes one int.
        unsafe { libc::ioctl(self.fd.as_raw_fd(), libc::TIOCGEXCL, &mut v) == 0 && v != 0 }
    }

    /// Wraps an already open descriptor (a pty master): non-blocking, raw when it is a tty.
    pub fn from_fd(fd: OwnedFd, baud: u32) -> Result<Self, OpenError> {
        let raw = fd.as_raw_fd();
        // SAFETY: fcntl on an owned fd.
        unsafe {
            let fl = libc::fcntl(raw, libc::F_GETFL);
            libc::fcntl(raw, libc::F_SETFL, fl | libc::O_NONBLOCK);
        }
        // A pty master takes termios calls for its slave; ignore failure on non-ttys.
        let _ = configure_raw(raw, None, "fd");
        Ok(SerialPort {
            fd,
            baud,
            exclusive: false,
        })
    }

    /// The configured baud rate.
    pub fn baud(&self) -> u32 {
        self.baud
    }

    /// Writes every byte of `bytes`, waiting for room until `deadline_ns`.
    pub fn write_all(&self, mut bytes: &[u8], deadline_ns: u64) -> Result<(), IoError> {
        while !bytes.is_empty() {
            // SAFETY: valid buffer.
            let n = unsafe { libc::write(self.fd.as_raw_fd(), bytes.as_ptr().cast(), bytes.len()) };
            if n > 0 {
                bytes = &bytes[n as usize..];
                continue;
            }
            let e = errno();
            match e {
                libc::EINTR => continue,
                libc::EAGAIN => {
                    if !self.wait(libc::POLLOUT, deadline_ns)? {
                        return Err(IoError::WriteTimeout);
                    }
                }
                libc::EIO => return Err(IoError::Hangup),
                _ => return Err(IoError::Os { errno: e }),
            }
        }
        Ok(())
    }

    /// Waits for `events` until the deadline: `Ok(true)` ready, `Ok(false)` deadline passed.
    fn wait(&self, events: libc::c_short, deadline_ns: u64) -> Result<bool, IoError> {
        loop {
            let now = monotonic_ns();
            if now >= deadline_ns {
                return Ok(false);
            }
            let left = deadline_ns - now;
            let ts = libc::timespec {
                tv_sec: (left / 1_000_000_000) as libc::time_t,
                tv_nsec: (left % 1_000_000_000) as libc::c_long,
            };
            let mut pfd = libc::pollfd {
                fd: self.fd.as_raw_fd(),
                events,
                revents: 0,
            };
            // SAFETY: one valid pollfd, valid timespec, no signal mask.
            let r = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
            if r < 0 {
                let e = errno();
                if e == libc::EINTR {
                    continue;
                }
                return Err(IoError::Os { errno: e });
            }
            if r == 0 {
                continue; // re-check the clock: return only once the deadline has passed
            }
            if pfd.revents & events != 0 {
                return Ok(true);
            }
            if pfd.revents & (libc::POLLHUP | libc::POLLERR | libc::POLLNVAL) != 0 {
                return Err(IoError::Hangup);
            }
        }
    }

    /// Reads what is available into `buf`, waiting until at least one byte arrives or
    /// `deadline_ns` passes (then `Ok(0)`).
    pub fn read_until(&self, buf: &mut [u8], deadline_ns: u64) -> Result<usize, IoError> {
        loop {
            match self.try_read(buf)? {
                0 => {
                    if !self.wait(libc::POLLIN, deadline_ns)? {
                        return Ok(0);
                    }
                }
                n => return Ok(n),
            }
        }
    }

    /// Reads what is available now, without waiting (`Ok(0)`: nothing).
    pub fn try_read(&self, buf: &mut [u8]) -> Result<usize, IoError> {
        loop {
            // SAFETY: valid buffer.
            let n = unsafe { libc::read(self.fd.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len()) };
            if n > 0 {
                return Ok(n as usize);
            }
            if n == 0 {
                // EOF on a tty: the other side is gone (or nothing, for VMIN = 0): treat as none.
                return Ok(0);
            }
            match errno() {
                libc::EINTR => continue,
                libc::EAGAIN => return Ok(0),
                libc::EIO => return Err(IoError::Hangup),
                e => return Err(IoError::Os { errno: e }),
            }
        }
    }

    /// Drops every byte already received (stale replies of an earlier, timed-out transaction).
    pub fn discard_input(&self) {
        // SAFETY: plain ioctl on an owned fd.
        unsafe { libc::tcflush(self.fd.as_raw_fd(), libc::TCIFLUSH) };
        let mut junk = [0u8; 64];
        while let Ok(n) = self.try_read(&mut junk) {
            if n == 0 {
                break;
            }
        }
    }
}

impl Drop for SerialPort {
    /// Clears `TIOCEXCL`: the tty may stay open elsewhere (a pty's other descriptors), and the
    /// next plant, without `CAP_SYS_ADMIN`, must be able to open it. The `flock` goes with the
    /// descriptor.
    fn drop(&mut self) {
        if self.exclusive {
            // SAFETY: plain ioctl on an owned fd.
            unsafe { libc::ioctl(self.fd.as_raw_fd(), libc::TIOCNXCL) };
        }
    }
}

impl AsRawFd for SerialPort {
    fn as_raw_fd(&self) -> RawFd {
        self.fd.as_raw_fd()
    }
}

/// A warning when `path`'s USB-serial latency timer is above 1 ms (`None`: fine or not a
/// USB-serial adapter). Follows symlinks such as `/dev/serial/by-id/…`.
pub fn latency_timer_warning(path: &str) -> Option<String> {
    let real = std::fs::canonicalize(path).ok()?;
    let tty = real.file_name()?.to_str()?.to_string();
    latency_timer_warning_in(Path::new("/sys/bus/usb-serial/devices"), &tty)
}

/// [`latency_timer_warning`] with the sysfs directory given (tests).
pub fn latency_timer_warning_in(sysfs: &Path, tty: &str) -> Option<String> {
    let file = sysfs.join(tty).join("latency_timer");
    let text = std::fs::read_to_string(&file).ok()?;
    let ms: u32 = text.trim().parse().ok()?;
    (ms > 1).then(|| {
        format!(
            "{tty}: USB latency timer is {ms} ms (adds up to {ms} ms to every reply); \
             set it to 1 with `echo 1 > {}`",
            file.display()
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wire_time_at_10_bits_per_byte() {
        assert_eq!(wire_time_ns(10, 1_000_000), 100_000);
        assert_eq!(wire_time_ns(1, 4_500_000), 2_223);
        assert_eq!(wire_time_ns(0, 57_600), 0);
    }

    #[test]
    fn latency_timer_warns_above_one_ms() {
        let dir = std::env::temp_dir().join(format!("dxl-latency-{}", std::process::id()));
        for (tty, v) in [("ttyUSB7", "16\n"), ("ttyUSB8", "1\n")] {
            std::fs::create_dir_all(dir.join(tty)).unwrap();
            std::fs::write(dir.join(tty).join("latency_timer"), v).unwrap();
        }
        let w = latency_timer_warning_in(&dir, "ttyUSB7").unwrap();
        assert!(w.contains("16 ms"), "{w}");
        assert_eq!(latency_timer_warning_in(&dir, "ttyUSB8"), None);
        assert_eq!(latency_timer_warning_in(&dir, "ttyUSB9"), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bad_baud_and_missing_port_are_errors() {
        assert!(matches!(
            SerialPort::open("/dev/null", 100),
            Err(OpenError::Baud { baud: 100 })
        ));
        assert!(matches!(
            SerialPort::open("/nonexistent/tty", 1_000_000),
            Err(OpenError::Open { .. })
        ));
    }
}
