//! The payloads as bytes, for the socket transports.
//!
//! # Overview
//!
//! [`Wire`] turns a [`StateSample`] or a [`WheelTorqueCommand`] into exactly the bytes of its
//! `#[repr(C)]` layout (88 and 64 bytes) and back. Each field is written at its
//! [`core::mem::offset_of!`] offset in native byte order; the padding at the end of
//! `StateSample` is zero.
//!
//! # Why
//!
//! The socket transports of the benchmark must carry the *same payload* as iceoryx2 does, so the
//! only difference measured is the transport. iceoryx2 hands the other process the struct's
//! memory; a datagram carries the same bytes. Copying the struct's memory wholesale would read
//! its uninitialised padding (undefined behaviour), so the layout is written field by field
//! instead: the same bytes, soundly, and without any `unsafe`.

use core::mem::{offset_of, size_of};

use rtdrive_ipc::{StateSample, WheelTorqueCommand};
use thiserror::Error;

/// A datagram that is not a payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error("datagram of {got} bytes, expected {expected}")]
pub struct WireError {
    /// Bytes received.
    pub got: usize,
    /// The payload's size.
    pub expected: usize,
}

/// A payload with a fixed byte layout (its `#[repr(C)]` memory).
pub trait Wire: Copy + Sized {
    /// `size_of::<Self>()`.
    const SIZE: usize;
    /// The publisher's sequence number.
    fn seq(&self) -> u64;
    /// Writes the layout into `buf[..Self::SIZE]` (padding zeroed).
    fn encode(&self, buf: &mut [u8]);
    /// Reads a value from exactly [`Self::SIZE`] bytes.
    fn decode(buf: &[u8]) -> Result<Self, WireError>;
}

/// Largest [`Wire::SIZE`] of the payloads here: a buffer that holds any of them.
pub const MAX_SIZE: usize = 128;

fn put(buf: &mut [u8], at: usize, bytes: &[u8]) {
    buf[at..at + bytes.len()].copy_from_slice(bytes);
}

fn get8(buf: &[u8], at: usize) -> [u8; 8] {
    let mut b = [0u8; 8];
    b.copy_from_slice(&buf[at..at + 8]);
    b
}

fn get4(buf: &[u8], at: usize) -> [u8; 4] {
    let mut b = [0u8; 4];
    b.copy_from_slice(&buf[at..at + 4]);
    b
}

fn check(buf: &[u8], expected: usize) -> Result<(), WireError> {
    if buf.len() == expected {
        Ok(())
    } else {
        Err(WireError {
            got: buf.len(),
            expected,
        })
    }
}

macro_rules! field {
    ($buf:ident, $t:ty, $v:expr, $f:ident) => {
        put($buf, offset_of!($t, $f), &$v.$f.to_ne_bytes())
    };
}

impl Wire for StateSample {
    const SIZE: usize = size_of::<StateSample>();

    fn seq(&self) -> u64 {
        self.seq
    }

    fn encode(&self, buf: &mut [u8]) {
        let buf = &mut buf[..Self::SIZE];
        buf.fill(0);
        field!(buf, StateSample, self, seq);
        field!(buf, StateSample, self, t_pub_ns);
        field!(buf, StateSample, self, sim_time_s);
        field!(buf, StateSample, self, x);
        field!(buf, StateSample, self, y);
        field!(buf, StateSample, self, theta);
        field!(buf, StateSample, self, v);
        field!(buf, StateSample, self, omega);
        field!(buf, StateSample, self, wheel_speed_r);
        field!(buf, StateSample, self, wheel_speed_l);
        field!(buf, StateSample, self, flags);
        field!(buf, StateSample, self, incarnation);
    }

    fn decode(buf: &[u8]) -> Result<Self, WireError> {
        check(buf, Self::SIZE)?;
        let f = |at| f64::from_ne_bytes(get8(buf, at));
        Ok(StateSample {
            seq: u64::from_ne_bytes(get8(buf, offset_of!(StateSample, seq))),
            t_pub_ns: u64::from_ne_bytes(get8(buf, offset_of!(StateSample, t_pub_ns))),
            sim_time_s: f(offset_of!(StateSample, sim_time_s)),
            x: f(offset_of!(StateSample, x)),
            y: f(offset_of!(StateSample, y)),
            theta: f(offset_of!(StateSample, theta)),
            v: f(offset_of!(StateSample, v)),
            omega: f(offset_of!(StateSample, omega)),
            wheel_speed_r: f(offset_of!(StateSample, wheel_speed_r)),
            wheel_speed_l: f(offset_of!(StateSample, wheel_speed_l)),
            flags: u32::from_ne_bytes(get4(buf, offset_of!(StateSample, flags))),
            incarnation: u32::from_ne_bytes(get4(buf, offset_of!(StateSample, incarnation))),
        })
    }
}

impl Wire for WheelTorqueCommand {
    const SIZE: usize = size_of::<WheelTorqueCommand>();

    fn seq(&self) -> u64 {
        self.seq
    }

    fn encode(&self, buf: &mut [u8]) {
        let buf = &mut buf[..Self::SIZE];
        buf.fill(0);
        field!(buf, WheelTorqueCommand, self, seq);
        field!(buf, WheelTorqueCommand, self, answers_seq);
        field!(buf, WheelTorqueCommand, self, t_release_ns);
        field!(buf, WheelTorqueCommand, self, t_publish_ns);
        let u = offset_of!(WheelTorqueCommand, u);
        put(buf, u, &self.u[0].to_ne_bytes());
        put(buf, u + 8, &self.u[1].to_ne_bytes());
        field!(buf, WheelTorqueCommand, self, kind);
        field!(buf, WheelTorqueCommand, self, mode);
        field!(buf, WheelTorqueCommand, self, flags);
        field!(buf, WheelTorqueCommand, self, incarnation);
        field!(buf, WheelTorqueCommand, self, origin);
    }

    fn decode(buf: &[u8]) -> Result<Self, WireError> {
        check(buf, Self::SIZE)?;
        let u64_at = |at| u64::from_ne_bytes(get8(buf, at));
        let u32_at = |at| u32::from_ne_bytes(get4(buf, at));
        let u = offset_of!(WheelTorqueCommand, u);
        Ok(WheelTorqueCommand {
            seq: u64_at(offset_of!(WheelTorqueCommand, seq)),
            answers_seq: u64_at(offset_of!(WheelTorqueCommand, answers_seq)),
            t_release_ns: u64_at(offset_of!(WheelTorqueCommand, t_release_ns)),
            t_publish_ns: u64_at(offset_of!(WheelTorqueCommand, t_publish_ns)),
            u: [
                f64::from_ne_bytes(get8(buf, u)),
                f64::from_ne_bytes(get8(buf, u + 8)),
            ],
            kind: u32_at(offset_of!(WheelTorqueCommand, kind)),
            mode: u32_at(offset_of!(WheelTorqueCommand, mode)),
            flags: u32_at(offset_of!(WheelTorqueCommand, flags)),
            incarnation: u32_at(offset_of!(WheelTorqueCommand, incarnation)),
            origin: u64_at(offset_of!(WheelTorqueCommand, origin)),
        })
    }
}

const _: () = assert!(StateSample::SIZE <= MAX_SIZE && WheelTorqueCommand::SIZE <= MAX_SIZE);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_the_repr_c_sizes() {
        assert_eq!(StateSample::SIZE, 88);
        assert_eq!(WheelTorqueCommand::SIZE, 72);
    }

    #[test]
    fn state_round_trips_with_the_incarnation_in_its_last_word() {
        let s = StateSample {
            seq: 7,
            t_pub_ns: 123_456_789,
            sim_time_s: 0.25,
            x: 1.5,
            y: -2.0,
            theta: 0.1,
            v: 0.3,
            omega: -0.2,
            wheel_speed_r: 4.0,
            wheel_speed_l: 3.0,
            flags: StateSample::VALID_POSE | StateSample::END_OF_RUN,
            incarnation: 0x0102_0304,
        };
        let mut buf = [0xffu8; MAX_SIZE];
        s.encode(&mut buf);
        assert_eq!(StateSample::decode(&buf[..88]).unwrap(), s);
        assert_eq!(&buf[84..88], &0x0102_0304u32.to_ne_bytes());
        assert_eq!(&buf[..8], &7u64.to_ne_bytes());
        assert_eq!(
            StateSample::decode(&buf[..87]),
            Err(WireError {
                got: 87,
                expected: 88
            })
        );
    }

    #[test]
    fn command_round_trips() {
        let c = WheelTorqueCommand {
            seq: 3,
            answers_seq: 2,
            t_release_ns: 10,
            t_publish_ns: 11,
            u: [0.5, -0.5],
            kind: 2,
            mode: 1,
            flags: WheelTorqueCommand::SATURATED,
            incarnation: 1,
            origin: 0x0123_4567_89ab_cdef,
        };
        let mut buf = [0u8; MAX_SIZE];
        c.encode(&mut buf);
        assert_eq!(WheelTorqueCommand::decode(&buf[..72]).unwrap(), c);
        assert_eq!(c.seq(), 3);
    }
}
