//! `rtdrive teleop`: drive a running instance from the keyboard.
//!
//! # Overview
//!
//! The arrow keys step the commanded twist (up/down: forward speed, left/right: yaw rate), space
//! sets it to zero, `q` quits. The twist is sent as velocity commands at `--rate`, exactly as
//! `rtdrive drive` sends them, so the controller shapes each change within the scenario's
//! `[motion]` limits and a teleop that dies (a closed terminal, a killed process) stops sending:
//! the command times out after `cmd_timeout_ms` and the robot decelerates to rest. One line,
//! redrawn in place, shows the commanded and the measured v and ω and the operating state.
//!
//! # Why a raw terminal of its own
//!
//! A key must act when it is pressed, not when Enter follows, so the terminal is switched to
//! non-canonical input without echo for the session and put back on every way out (`q`,
//! Ctrl-C, SIGTERM, an error). Signals stay on (`ISIG`): Ctrl-C ends the teleop like `q`.
//! Only the termios calls of libc are used: a terminal library would bring a dependency for
//! four keys.

use anyhow::{anyhow, Result};
use clap::Args;
use rtdrive_ipc::OperatingState;
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::instance::{attach_for_velocity, next_step, state_name, velocity_setpoint, Attach};
use crate::live::Monitor;
use crate::BadConfig;

/// Drive a running instance from the keyboard: arrow keys step the twist, space stops, q quits.
///
/// Up/Down change the forward speed by `--v-step`, Left/Right the yaw rate by `--omega-step`
/// (left turns counter-clockwise); space commands a zero twist (the robot decelerates to rest
/// along the shaper and stays `active`); q (or Ctrl-C) sends a zero twist and quits. The twist
/// is sent `--rate` times a second as velocity commands, shaped by the scenario's `[motion]`
/// limits (SPEC §11); if the teleop stops sending, each command times out after the scenario's
/// `cmd_timeout_ms` and the robot comes to rest. Needs a terminal; an instance running a
/// regulation law refuses velocity commands (exit 2).
#[derive(Debug, Args)]
#[command(after_long_help = crate::EXIT_CODES_HELP)]
pub struct TeleopArgs {
    #[command(flatten)]
    pub attach: Attach,
    /// Forward speed step of Up/Down, in the scenario's length unit per second, (0, 1].
    #[arg(long, value_name = "V", default_value_t = 0.05)]
    pub v_step: f64,
    /// Yaw rate step of Left/Right, rad/s, (0, 2].
    #[arg(long, value_name = "OMEGA", default_value_t = 0.1)]
    pub omega_step: f64,
    /// Commands a second, 1..=100.
    #[arg(long, value_name = "HZ", default_value_t = 20.0)]
    pub rate: f64,
}

/// A key the teleop acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    Up,
    Down,
    Left,
    Right,
    Stop,
    Quit,
}

/// Turns the bytes a terminal sends into keys: the arrows as `ESC [ A`…`D` (normal cursor mode)
/// or `ESC O A`…`D` (application mode), space, `q`/`Q`, and `w a s d` beside the arrows.
/// Anything else is skipped; an escape sequence split across two reads is completed by the
/// next one.
#[derive(Debug, Default)]
pub struct KeyParser {
    /// Bytes of an escape sequence seen so far (0: none, 1: ESC, 2: ESC and `[` or `O`).
    escape: u8,
}

impl KeyParser {
    /// The keys in `bytes`, in order, through `out`.
    pub fn feed(&mut self, bytes: &[u8], mut out: impl FnMut(Key)) {
        for &b in bytes {
            match (self.escape, b) {
                (0, 0x1b) => self.escape = 1,
                (1, b'[' | b'O') => self.escape = 2,
                (2, b'A'..=b'D') => {
                    self.escape = 0;
                    out(match b {
                        b'A' => Key::Up,
                        b'B' => Key::Down,
                        b'C' => Key::Right,
                        _ => Key::Left,
                    });
                }
                // The rest of a sequence we do not know (a function key): dropped up to its
                // final byte.
                (2, 0x40..=0x7e) => self.escape = 0,
                (2, _) => {}
                (1, _) => {
                    self.escape = 0;
                    self.plain(b, &mut out);
                }
                _ => self.plain(b, &mut out),
            }
        }
    }

    fn plain(&mut self, b: u8, out: &mut impl FnMut(Key)) {
        match b {
            0x1b => self.escape = 1,
            b' ' => out(Key::Stop),
            b'q' | b'Q' => out(Key::Quit),
            b'w' | b'W' => out(Key::Up),
            b's' | b'S' => out(Key::Down),
            b'a' | b'A' => out(Key::Left),
            b'd' | b'D' => out(Key::Right),
            _ => {}
        }
    }
}

/// The commanded twist and how a key changes it, within `[-v_max, v_max]` and
/// `[-omega_max, omega_max]`. Steps land on multiples of the step (no drift of repeated sums).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Twist {
    /// Forward speed steps and yaw rate steps.
    steps: (i64, i64),
    v_step: f64,
    omega_step: f64,
    v_max: f64,
    omega_max: f64,
}

impl Twist {
    pub fn new(v_step: f64, omega_step: f64, v_max: f64, omega_max: f64) -> Self {
        Twist {
            steps: (0, 0),
            v_step,
            omega_step,
            v_max,
            omega_max,
        }
    }

    /// Applies a key (`Quit` is the zero twist, as `Stop`).
    pub fn key(&mut self, k: Key) {
        let (v_lim, w_lim) = (
            (self.v_max / self.v_step + 1e-9).floor() as i64,
            (self.omega_max / self.omega_step + 1e-9).floor() as i64,
        );
        let (v, w) = &mut self.steps;
        match k {
            Key::Up => *v = (*v + 1).min(v_lim),
            Key::Down => *v = (*v - 1).max(-v_lim),
            Key::Left => *w = (*w + 1).min(w_lim),
            Key::Right => *w = (*w - 1).max(-w_lim),
            Key::Stop | Key::Quit => (*v, *w) = (0, 0),
        }
    }

    /// `(v, omega)`.
    pub fn value(&self) -> (f64, f64) {
        (
            self.steps.0 as f64 * self.v_step,
            self.steps.1 as f64 * self.omega_step,
        )
    }
}

/// The terminal of stdin in non-canonical mode without echo until dropped.
struct RawTerminal {
    saved: libc::termios,
}

impl RawTerminal {
    fn enter() -> std::io::Result<RawTerminal> {
        // SAFETY: termios is plain data; tcgetattr fills it for a terminal fd and fails otherwise.
        let mut saved: libc::termios = unsafe { std::mem::zeroed() };
        if unsafe { libc::tcgetattr(libc::STDIN_FILENO, &mut saved) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        let mut raw = saved;
        raw.c_lflag &= !(libc::ICANON | libc::ECHO);
        raw.c_cc[libc::VMIN] = 0;
        raw.c_cc[libc::VTIME] = 0;
        // SAFETY: a termios from tcgetattr with two flags cleared, for the same fd.
        if unsafe { libc::tcsetattr(libc::STDIN_FILENO, libc::TCSANOW, &raw) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(RawTerminal { saved })
    }
}

impl Drop for RawTerminal {
    fn drop(&mut self) {
        // SAFETY: restores the settings read at `enter`.
        unsafe { libc::tcsetattr(libc::STDIN_FILENO, libc::TCSANOW, &self.saved) };
    }
}

/// Reads what stdin has within `timeout` (non-blocking after the wait).
fn read_keys(timeout: Duration, buf: &mut [u8]) -> usize {
    let mut fds = libc::pollfd {
        fd: libc::STDIN_FILENO,
        events: libc::POLLIN,
        revents: 0,
    };
    let ms = timeout.as_millis().min(1000) as libc::c_int;
    // SAFETY: one pollfd, valid for the call.
    let ready = unsafe { libc::poll(&mut fds, 1, ms) };
    if ready <= 0 || fds.revents & libc::POLLIN == 0 {
        return 0;
    }
    // SAFETY: reads at most `buf.len()` bytes into `buf`.
    let n = unsafe { libc::read(libc::STDIN_FILENO, buf.as_mut_ptr().cast(), buf.len()) };
    n.max(0) as usize
}

fn check_args(a: &TeleopArgs) -> Result<()> {
    if !(a.v_step.is_finite() && a.v_step > 0.0 && a.v_step <= 1.0) {
        return Err(BadConfig(format!("teleop: --v-step {}: allowed (0, 1]", a.v_step)).into());
    }
    if !(a.omega_step.is_finite() && a.omega_step > 0.0 && a.omega_step <= 2.0) {
        return Err(BadConfig(format!(
            "teleop: --omega-step {}: allowed (0, 2]",
            a.omega_step
        ))
        .into());
    }
    if !(a.rate.is_finite() && (1.0..=100.0).contains(&a.rate)) {
        return Err(BadConfig(format!("teleop: --rate {}: allowed 1..=100", a.rate)).into());
    }
    Ok(())
}

/// The status line: commanded and measured twist, operating state.
fn line(m: &Monitor, twist: (f64, f64)) -> String {
    let measured = m.state.map_or("measured: none yet".to_string(), |s| {
        format!("measured v = {:+.3}, omega = {:+.3}", s.v, s.omega)
    });
    let state = m
        .controller
        .map_or("no status", |c| state_name(&c))
        .to_string();
    format!(
        "commanded v = {:+.3}, omega = {:+.3} | {measured} | {state}",
        twist.0, twist.1
    )
}

pub fn run(a: &TeleopArgs) -> Result<crate::Outcome> {
    check_args(a)?;
    // SAFETY: isatty only inspects the fd.
    if unsafe { libc::isatty(libc::STDIN_FILENO) } != 1 {
        return Err(BadConfig(
            "teleop: stdin is not a terminal (for scripts: `rtdrive drive V OMEGA`)".into(),
        )
        .into());
    }
    let (instance, mut m, c) = attach_for_velocity(&a.attach, "teleop")?;
    let interrupted = Arc::new(AtomicBool::new(false));
    for s in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(s, Arc::clone(&interrupted))?;
    }
    let w = rtdrive_control::scenario::DEFAULT_WORKSPACE;
    let mut twist = Twist::new(a.v_step, a.omega_step, w.speed_max, w.yaw_rate_max);
    println!(
        "teleop of instance {instance}: Up/Down speed {:+}, Left/Right yaw rate {:+}, space \
         stops, q quits",
        a.v_step, a.omega_step
    );
    if c.operating() != Ok(OperatingState::Active) {
        println!("instance {instance} is {}", next_step(&c));
    }
    let raw = RawTerminal::enter().map_err(|e| anyhow!("cannot set up the terminal: {e}"))?;
    let every = Duration::from_secs_f64(1.0 / a.rate);
    let mut parser = KeyParser::default();
    let mut buf = [0u8; 64];
    let mut next_send = Instant::now();
    let mut next_draw = Instant::now();
    let mut quit = false;
    let mut out = std::io::stdout();
    let result = loop {
        if interrupted.load(Ordering::Relaxed) {
            quit = true;
        }
        if quit {
            break Ok(());
        }
        let now = Instant::now();
        if now >= next_send {
            let (v, omega) = twist.value();
            if let Err(e) = m.publish_setpoint(&velocity_setpoint(v, omega)) {
                break Err(anyhow!("cannot send the velocity command: {e}"));
            }
            next_send += every;
            if next_send < now {
                next_send = now + every;
            }
        }
        if now >= next_draw {
            m.poll();
            let _ = write!(out, "\r\x1b[K{}", line(&m, twist.value()));
            let _ = out.flush();
            next_draw = now + Duration::from_millis(100);
        }
        let wait = next_send
            .min(next_draw)
            .saturating_duration_since(Instant::now());
        let n = read_keys(wait, &mut buf);
        parser.feed(&buf[..n], |k| {
            twist.key(k);
            quit |= k == Key::Quit;
        });
        if n > 0 {
            // A key shows at once.
            next_draw = Instant::now();
        }
    };
    drop(raw);
    // The end: a zero twist (a few, in case one is superseded), so the robot decelerates now
    // rather than at the command's timeout.
    for _ in 0..3 {
        let _ = m.publish_setpoint(&velocity_setpoint(0.0, 0.0));
        std::thread::sleep(Duration::from_millis(20));
    }
    m.poll();
    println!("\r\x1b[K{}", line(&m, (0.0, 0.0)));
    println!("teleop ended: a zero twist sent, the robot decelerates to rest and stays active");
    result.map(|()| crate::Outcome::Success)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(bytes: &[&[u8]]) -> Vec<Key> {
        let mut p = KeyParser::default();
        let mut got = Vec::new();
        for b in bytes {
            p.feed(b, |k| got.push(k));
        }
        got
    }

    #[test]
    fn arrows_in_either_cursor_mode_space_and_q_are_keys_and_the_rest_is_skipped() {
        use Key::*;
        assert_eq!(
            keys(&[b"\x1b[A\x1b[B\x1b[C\x1b[D \x1bOA\x1bOD", b"xq"]),
            [Up, Down, Right, Left, Stop, Up, Left, Quit]
        );
        // A sequence split across two reads, a function key (ESC [ 1 5 ~) dropped whole.
        assert_eq!(keys(&[b"\x1b", b"[", b"A", b"\x1b[15~w"]), [Up, Up]);
        // A lone ESC followed by a plain key: the key counts.
        assert_eq!(keys(&[b"\x1bq"]), [Quit]);
    }

    #[test]
    fn a_twist_steps_by_whole_steps_within_its_bounds_and_space_zeroes_it() {
        let mut t = Twist::new(0.05, 0.1, 0.12, 0.25);
        for _ in 0..7 {
            t.key(Key::Up);
        }
        t.key(Key::Left);
        assert_eq!(t.value(), (0.1, 0.1));
        for _ in 0..9 {
            t.key(Key::Right);
        }
        assert_eq!(t.value(), (0.1, -0.2));
        t.key(Key::Stop);
        assert_eq!(t.value(), (0.0, 0.0));
        t.key(Key::Down);
        assert_eq!(t.value(), (-0.05, 0.0));
    }
}
