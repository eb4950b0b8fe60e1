//! The transports the benchmark compares: Unix datagram sockets, UDP on loopback, iceoryx2.
//!
//! # Overview
//!
//! A [`Link<Tx, Rx>`] is one process's end of a two-way channel: it sends `Tx` payloads and
//! receives `Rx` payloads (the plant sends [`StateSample`]s and receives
//! [`WheelTorqueCommand`]s, the controller the reverse). Every transport offers the same four
//! operations:
//!
//! | operation | sockets | iceoryx2 |
//! | --- | --- | --- |
//! | [`send`](Link::send) (never blocks) | `send(MSG_DONTWAIT)` of the payload's bytes | `publish_and_notify`, as the product does (`publish` alone towards a spinning peer) |
//! | [`try_recv`](Link::try_recv) | `recv(MSG_DONTWAIT)` | `Subscriber::try_receive` |
//! | [`wait_readable_until`](Link::wait_readable_until) | `ppoll(POLLIN)` to an absolute deadline | `Listener::wait_until` (ppoll on the listener's descriptor) |
//! | [`recv_blocking`](Link::recv_blocking) | blocking `recv` with `SO_RCVTIMEO` | `try_receive`, else `Listener::wait_timeout` |
//!
//! # Why
//!
//! The claim "iceoryx2 makes the loop faster" is only worth something if everything but the
//! transport is equal. The loop code of [`crate::peer`] is therefore written once against
//! [`Link`]; the payload bytes are the `#[repr(C)]` layouts ([`crate::wire`]), and the sockets
//! are connected once at start-up, as a real implementation would do. These transports live in
//! the benchmark, not in the product: they exist to be measured against.
//!
//! Sockets are bound to `127.0.0.1` only (UDP) or to paths in a private directory (UDS).
//! iceoryx2 links use the product's own wrappers (`rtdrive_ipc`), on an instance of their own.

use std::io;
use std::marker::PhantomData;
use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::os::fd::{AsRawFd, RawFd};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::Duration;

use rtdrive_ipc::{open_node, IpcConfig, IpcNode, Listener, Payload, Publisher, Subscriber};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::clock::monotonic_now_ns;
use crate::wire::{Wire, WireError, MAX_SIZE};

/// Which transport a link uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum TransportKind {
    /// Unix domain datagram sockets.
    Uds,
    /// UDP on 127.0.0.1.
    Udp,
    /// iceoryx2 shared memory (the product's transport).
    Iceoryx2,
}

impl TransportKind {
    /// Stable lower-case name (file names, JSON, the command line).
    pub fn name(self) -> &'static str {
        match self {
            TransportKind::Uds => "uds",
            TransportKind::Udp => "udp",
            TransportKind::Iceoryx2 => "iceoryx2",
        }
    }

    /// Parses [`name`](Self::name).
    pub fn parse(s: &str) -> Option<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "uds" | "unix" => Some(TransportKind::Uds),
            "udp" => Some(TransportKind::Udp),
            "iceoryx2" | "iox2" | "iceoryx" => Some(TransportKind::Iceoryx2),
            _ => None,
        }
    }
}

impl std::fmt::Display for TransportKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Where one end of a link lives and where its peer is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// Bind `own`, connect to `peer` (socket paths).
    Uds {
        /// This process's socket path.
        own: PathBuf,
        /// The peer's socket path.
        peer: PathBuf,
    },
    /// Bind `127.0.0.1:own`, connect to `127.0.0.1:peer`.
    Udp {
        /// This process's port.
        own: u16,
        /// The peer's port.
        peer: u16,
    },
    /// iceoryx2 services of `instance`, files under `root_path`.
    Iceoryx2 {
        /// Instance name (part of every service name).
        instance: String,
        /// iceoryx2 root path (absolute, at most 48 bytes).
        root_path: String,
        /// Node name of this process.
        node: String,
    },
}

impl Endpoint {
    /// The transport of this endpoint.
    pub fn kind(&self) -> TransportKind {
        match self {
            Endpoint::Uds { .. } => TransportKind::Uds,
            Endpoint::Udp { .. } => TransportKind::Udp,
            Endpoint::Iceoryx2 { .. } => TransportKind::Iceoryx2,
        }
    }
}

/// Errors of a [`Link`].
#[derive(Debug, Error)]
pub enum LinkError {
    /// A socket call failed.
    #[error("{op}: {source}")]
    Io {
        /// What was attempted.
        op: std::borrow::Cow<'static, str>,
        /// The OS error.
        source: io::Error,
    },
    /// The peer's socket did not appear in time.
    #[error("peer socket {0} did not appear in time")]
    PeerMissing(PathBuf),
    /// An iceoryx2 operation failed.
    #[error("iceoryx2: {0}")]
    Ipc(#[from] IpcLinkError),
    /// A datagram of the wrong size arrived.
    #[error(transparent)]
    Wire(#[from] WireError),
}

/// `map_err` adapter naming the operation. A static name stays borrowed, so building the
/// adapter — which happens on every call of the loop's hot path — never allocates.
fn io_err(op: impl Into<std::borrow::Cow<'static, str>>) -> impl FnOnce(io::Error) -> LinkError {
    let op = op.into();
    move |source| LinkError::Io { op, source }
}

/// The iceoryx2 operations of a [`Link`], by what failed (no text is built on the loop's
/// path: the error is formatted where it is reported).
#[derive(Debug, Error)]
pub enum IpcLinkError {
    /// The node could not be opened.
    #[error(transparent)]
    Node(#[from] rtdrive_ipc::NodeError),
    /// A port could not be opened.
    #[error(transparent)]
    Open(#[from] rtdrive_ipc::OpenError),
    /// A publish failed.
    #[error(transparent)]
    Publish(#[from] rtdrive_ipc::PublishError),
    /// A publish or its notification failed.
    #[error(transparent)]
    PublishOrNotify(#[from] rtdrive_ipc::PublishOrNotifyError),
    /// A receive failed.
    #[error(transparent)]
    Receive(#[from] rtdrive_ipc::ReceiveError),
    /// A wait on the listener failed.
    #[error(transparent)]
    Wait(#[from] rtdrive_ipc::WaitError),
    /// A wait on a link opened without a listener (`blocking_rx = false`).
    #[error("wait on a link opened without a listener")]
    NoListener,
}

fn ipc_err(e: impl Into<IpcLinkError>) -> LinkError {
    LinkError::Ipc(e.into())
}

enum Socket {
    Uds(UnixDatagram),
    Udp(UdpSocket),
}

impl Socket {
    fn fd(&self) -> RawFd {
        match self {
            Socket::Uds(s) => s.as_raw_fd(),
            Socket::Udp(s) => s.as_raw_fd(),
        }
    }

    /// `send(2)` with `MSG_DONTWAIT`: never blocks, even on a blocking socket.
    fn send_nonblocking(&self, bytes: &[u8]) -> io::Result<()> {
        // SAFETY: fd is a valid socket owned by self; the buffer is valid for its length.
        let rc = unsafe {
            libc::send(
                self.fd(),
                bytes.as_ptr().cast(),
                bytes.len(),
                libc::MSG_DONTWAIT | libc::MSG_NOSIGNAL,
            )
        };
        if rc < 0 {
            Err(io::Error::last_os_error())
        } else {
            Ok(())
        }
    }

    /// `recv(2)`; `MSG_DONTWAIT` when `nonblocking`. `Ok(None)` on EAGAIN (or a timeout).
    fn recv(&self, buf: &mut [u8], nonblocking: bool) -> io::Result<Option<usize>> {
        let flags = if nonblocking { libc::MSG_DONTWAIT } else { 0 };
        loop {
            // SAFETY: fd is a valid socket; buf is writable for its length.
            let rc = unsafe { libc::recv(self.fd(), buf.as_mut_ptr().cast(), buf.len(), flags) };
            if rc >= 0 {
                return Ok(Some(rc as usize));
            }
            let e = io::Error::last_os_error();
            match e.raw_os_error() {
                Some(libc::EAGAIN) => return Ok(None),
                Some(libc::EINTR) => continue,
                // UDP: an ICMP port-unreachable from an earlier send (peer not up yet).
                Some(libc::ECONNREFUSED) => return Ok(None),
                _ => return Err(e),
            }
        }
    }

    fn set_read_timeout(&self, timeout: Duration) -> io::Result<()> {
        match self {
            Socket::Uds(s) => s.set_read_timeout(Some(timeout)),
            Socket::Udp(s) => s.set_read_timeout(Some(timeout)),
        }
    }
}

/// `ppoll(fd, POLLIN, timeout_ns)`: true if readable, false on timeout.
fn ppoll_readable(fd: RawFd, timeout_ns: u64) -> io::Result<bool> {
    let ts = libc::timespec {
        tv_sec: (timeout_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (timeout_ns % 1_000_000_000) as libc::c_long,
    };
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    loop {
        // SAFETY: one valid pollfd, a valid timespec, no signal mask.
        let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        if rc >= 0 {
            return Ok(rc > 0);
        }
        let e = io::Error::last_os_error();
        if e.raw_os_error() != Some(libc::EINTR) {
            return Err(e);
        }
    }
}

struct IoxLink<Tx: Payload, Rx: Payload> {
    tx: Publisher<Tx>,
    notify: bool,
    rx: Subscriber<Rx>,
    listener: Option<Listener>,
    // Dropped last: ports before their node.
    _node: IpcNode,
}

enum Inner<Tx: Payload, Rx: Payload> {
    Socket {
        socket: Socket,
        path: Option<PathBuf>,
    },
    Iox(Box<IoxLink<Tx, Rx>>),
}

/// One end of a two-way channel. See the [module docs](self).
///
/// Like iceoryx2 ports, a link is used by the thread that created it.
pub struct Link<Tx: Payload + Wire, Rx: Payload + Wire> {
    inner: Inner<Tx, Rx>,
    buf: [u8; MAX_SIZE],
    kind: TransportKind,
    /// Payloads [`Link::send_or_drop`] dropped because the peer's queue was full.
    dropped_full: u64,
    _payloads: PhantomData<(Tx, Rx)>,
}

/// How long [`Link::open`] waits for the peer's socket path to appear.
pub const PEER_WAIT: Duration = Duration::from_secs(5);

impl<Tx: Payload + Wire, Rx: Payload + Wire> Link<Tx, Rx> {
    /// Opens this end. `blocking_rx`: this end's receiver will block (creates its iceoryx2
    /// listener). `notify`: iceoryx2 sends also wake the peer's listener (`publish_and_notify`,
    /// what the product does); a spinning peer has no listener, and its data cost is measured
    /// without the notification. For UDS, waits up to [`PEER_WAIT`] for the peer to bind.
    pub fn open(endpoint: &Endpoint, blocking_rx: bool, notify: bool) -> Result<Self, LinkError> {
        let inner = match endpoint {
            Endpoint::Uds { own, peer } => {
                let _ = std::fs::remove_file(own);
                let s = UnixDatagram::bind(own)
                    .map_err(io_err(format!("bind unix socket {}", own.display())))?;
                connect_when_bound(&s, peer, PEER_WAIT)?;
                Inner::Socket {
                    socket: Socket::Uds(s),
                    path: Some(own.clone()),
                }
            }
            Endpoint::Udp { own, peer } => {
                let s = UdpSocket::bind(SocketAddrV4::new(Ipv4Addr::LOCALHOST, *own))
                    .map_err(io_err(format!("bind udp 127.0.0.1:{own}")))?;
                s.connect(SocketAddrV4::new(Ipv4Addr::LOCALHOST, *peer))
                    .map_err(io_err(format!("connect udp 127.0.0.1:{peer}")))?;
                Inner::Socket {
                    socket: Socket::Udp(s),
                    path: None,
                }
            }
            Endpoint::Iceoryx2 {
                instance,
                root_path,
                node,
            } => {
                // The product's real-time services: the two ends of a link are their own pair
                // (one fixed pairing both know) on an instance of their own.
                let config = IpcConfig {
                    instance: instance.clone(),
                    root_path: root_path.clone(),
                    prefix: "rtdbench_".into(),
                    ..IpcConfig::default()
                }
                .rt(rtdrive_ipc::Pairing(1));
                let n = open_node(&config, node).map_err(ipc_err)?;
                let tx = Publisher::<Tx>::create(&n, &config).map_err(ipc_err)?;
                let rx = Subscriber::<Rx>::builder(&n, &config)
                    .history(false)
                    .create()
                    .map_err(ipc_err)?;
                let listener = if blocking_rx {
                    Some(Listener::create(&n, &config, Rx::SERVICE).map_err(ipc_err)?)
                } else {
                    None
                };
                Inner::Iox(Box::new(IoxLink {
                    tx,
                    notify,
                    rx,
                    listener,
                    _node: n,
                }))
            }
        };
        Ok(Link {
            inner,
            buf: [0; MAX_SIZE],
            kind: endpoint.kind(),
            dropped_full: 0,
            _payloads: PhantomData,
        })
    }

    /// The transport.
    pub fn kind(&self) -> TransportKind {
        self.kind
    }

    /// For [`recv_blocking`](Self::recv_blocking) on sockets: the `SO_RCVTIMEO` to use. Call
    /// once at start-up (a system call).
    pub fn set_blocking_timeout(&mut self, timeout: Duration) -> Result<(), LinkError> {
        if let Inner::Socket { socket, .. } = &self.inner {
            socket
                .set_read_timeout(timeout)
                .map_err(io_err("setsockopt(SO_RCVTIMEO)"))?;
        }
        Ok(())
    }

    /// Sends one payload without ever blocking (a full queue is an error, not a wait).
    pub fn send(&mut self, value: &Tx) -> Result<(), LinkError> {
        match &mut self.inner {
            Inner::Socket { socket, .. } => {
                value.encode(&mut self.buf);
                socket
                    .send_nonblocking(&self.buf[..Tx::SIZE])
                    .map_err(io_err("send"))
            }
            Inner::Iox(l) if l.notify => l.tx.publish_and_notify(value).map_err(ipc_err),
            Inner::Iox(l) => l.tx.publish(value).map_err(ipc_err),
        }
    }

    /// Sends like [`send`](Self::send), but a full peer queue (`EAGAIN`: a UDS peer that has
    /// not read for a while) drops the payload and counts it ([`dropped_full`](Self::dropped_full))
    /// instead of failing: what iceoryx2's safe overflow does for the product, where a
    /// subscriber's full buffer loses its oldest sample, never the publisher's run. Returns
    /// whether it was sent. (UDP drops at the receiver without telling the sender.)
    pub fn send_or_drop(&mut self, value: &Tx) -> Result<bool, LinkError> {
        match self.send(value) {
            Err(LinkError::Io { source, .. }) if source.kind() == io::ErrorKind::WouldBlock => {
                self.dropped_full += 1;
                Ok(false)
            }
            r => r.map(|()| true),
        }
    }

    /// Payloads dropped by [`send_or_drop`](Self::send_or_drop) on a full peer queue.
    pub fn dropped_full(&self) -> u64 {
        self.dropped_full
    }

    /// The oldest pending payload, if any; never blocks.
    pub fn try_recv(&mut self) -> Result<Option<Rx>, LinkError> {
        match &mut self.inner {
            Inner::Socket { socket, .. } => {
                match socket.recv(&mut self.buf, true).map_err(io_err("recv"))? {
                    Some(n) => Ok(Some(Rx::decode(&self.buf[..n])?)),
                    None => Ok(None),
                }
            }
            Inner::Iox(l) => l.rx.try_receive().map_err(ipc_err),
        }
    }

    /// Blocks until something may be readable or `CLOCK_MONOTONIC` reaches `deadline_ns`;
    /// true if woken by data. Both wait in `ppoll` (a high-resolution timer): sockets on their
    /// descriptor, iceoryx2 through `Listener::wait_until`, as the product's plant does
    /// (iceoryx2's own timed wait rounds to the 4 ms jiffy at HZ=250).
    pub fn wait_readable_until(&mut self, deadline_ns: u64) -> Result<bool, LinkError> {
        match &mut self.inner {
            Inner::Socket { socket, .. } => {
                let left = deadline_ns.saturating_sub(monotonic_now_ns());
                ppoll_readable(socket.fd(), left).map_err(io_err("ppoll"))
            }
            Inner::Iox(l) => match &l.listener {
                Some(listener) => listener
                    .wait_until(deadline_ns)
                    .map(|w| w.is_notified())
                    .map_err(ipc_err),
                None => Err(LinkError::Ipc(IpcLinkError::NoListener)),
            },
        }
    }

    /// Blocks until a payload arrives or `timeout` passes (`Ok(None)`). Sockets: one blocking
    /// `recv` bounded by [`set_blocking_timeout`](Self::set_blocking_timeout).
    pub fn recv_blocking(&mut self, timeout: Duration) -> Result<Option<Rx>, LinkError> {
        match &mut self.inner {
            Inner::Socket { socket, .. } => {
                match socket.recv(&mut self.buf, false).map_err(io_err("recv"))? {
                    Some(n) => Ok(Some(Rx::decode(&self.buf[..n])?)),
                    None => Ok(None),
                }
            }
            Inner::Iox(_) => {
                let deadline = monotonic_now_ns().saturating_add(timeout.as_nanos() as u64);
                loop {
                    if let Some(v) = self.try_recv()? {
                        return Ok(Some(v));
                    }
                    let now = monotonic_now_ns();
                    if now >= deadline {
                        return Ok(None);
                    }
                    self.wait_readable_until(deadline)?;
                }
            }
        }
    }
}

impl<Tx: Payload + Wire, Rx: Payload + Wire> Drop for Link<Tx, Rx> {
    fn drop(&mut self) {
        if let Inner::Socket {
            path: Some(path), ..
        } = &self.inner
        {
            let _ = std::fs::remove_file(path);
        }
    }
}

/// Connects `socket` to `peer` once the peer has bound it (the two processes start together).
fn connect_when_bound(
    socket: &UnixDatagram,
    peer: &Path,
    timeout: Duration,
) -> Result<(), LinkError> {
    let deadline = std::time::Instant::now() + timeout;
    loop {
        match socket.connect(peer) {
            Ok(()) => return Ok(()),
            Err(e)
                if matches!(
                    e.raw_os_error(),
                    Some(libc::ENOENT) | Some(libc::ECONNREFUSED)
                ) =>
            {
                if std::time::Instant::now() >= deadline {
                    return Err(LinkError::PeerMissing(peer.to_path_buf()));
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(e) => return Err(io_err(format!("connect to {}", peer.display()))(e)),
        }
    }
}

/// Two free UDP ports on 127.0.0.1 (bound to port 0, read back, released): a short race with
/// other programs, acceptable for a benchmark.
pub fn free_udp_ports() -> io::Result<(u16, u16)> {
    let a = UdpSocket::bind(SocketAddrV4::new(Ipv4Addr::LOCALHOST, 0))?;
    let b = UdpSocket::bind(SocketAddrV4::new(Ipv4Addr::LOCALHOST, 0))?;
    Ok((a.local_addr()?.port(), b.local_addr()?.port()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rtdrive_ipc::{StateSample, WheelTorqueCommand};

    #[test]
    fn names_round_trip() {
        for k in [
            TransportKind::Uds,
            TransportKind::Udp,
            TransportKind::Iceoryx2,
        ] {
            assert_eq!(TransportKind::parse(k.name()), Some(k));
        }
        assert_eq!(TransportKind::parse("tcp"), None);
    }

    #[test]
    fn uds_links_carry_payloads_both_ways() {
        let dir = std::env::temp_dir().join(format!("rtdb-link-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (a, b) = (dir.join("a.sock"), dir.join("b.sock"));
        let (a2, b2) = (a.clone(), b.clone());
        // The controller end echoes one state as a command, in its own thread (links are
        // single-threaded, like iceoryx2 ports).
        let echo = std::thread::spawn(move || {
            let mut ctl: Link<WheelTorqueCommand, StateSample> =
                Link::open(&Endpoint::Uds { own: b2, peer: a2 }, true, true).unwrap();
            assert!(ctl
                .wait_readable_until(monotonic_now_ns() + 5_000_000_000)
                .unwrap());
            let s = ctl.try_recv().unwrap().unwrap();
            ctl.send(&WheelTorqueCommand {
                answers_seq: s.seq,
                incarnation: s.incarnation,
                ..Default::default()
            })
            .unwrap();
        });
        let mut plant: Link<StateSample, WheelTorqueCommand> =
            Link::open(&Endpoint::Uds { own: a, peer: b }, true, true).unwrap();
        assert!(plant.try_recv().unwrap().is_none());
        plant
            .send(&StateSample {
                seq: 5,
                ..Default::default()
            })
            .unwrap();
        plant.set_blocking_timeout(Duration::from_secs(5)).unwrap();
        let c = plant
            .recv_blocking(Duration::from_secs(5))
            .unwrap()
            .unwrap();
        assert_eq!(c.answers_seq, 5);
        echo.join().unwrap();
        drop(plant);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
