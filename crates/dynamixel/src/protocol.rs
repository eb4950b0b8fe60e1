//! DYNAMIXEL Protocol 2.0: packet encoding into fixed buffers and an incremental decoder.
//!
//! # Overview
//!
//! Every packet on the bus has the same frame:
//!
//! ```text
//! FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM … | CRC_L CRC_H
//! ```
//!
//! `LEN` counts the bytes after it (instruction, stuffed parameters, CRC). The CRC is CRC-16 with
//! polynomial 0x8005, initial value 0, no reflection (the algorithm of ROBOTIS' `updateCRC`),
//! computed over every byte from the header to the last parameter *as sent* (after stuffing).
//! Inside the parameters the header pattern `FF FF FD` is made unambiguous by *byte stuffing*:
//! an `FD` is inserted after it (`FF FF FD` → `FF FF FD FD`) and removed by the receiver.
//!
//! * [`PacketWriter`] builds one packet into a caller-provided `&mut [u8]`, stuffing on the fly;
//!   [`encode`] and the instruction helpers ([`ping`], [`read`], [`write`], [`sync_read`],
//!   [`fast_sync_read`], [`sync_write`], [`status`]) are thin wrappers around it.
//! * [`Decoder`] takes bytes one at a time from a stream, finds headers (resynchronising on
//!   garbage), checks length and CRC, removes stuffing and hands out a borrowed [`Packet`].
//! * [`fast_sync_blocks`] splits the combined status of a Fast Sync Read (0x8A) into per-servo
//!   blocks.
//!
//! # Why written here
//!
//! The bridge runs on the real-time loop thread: every call must be allocation-free and bounded
//! in time, and a missing reply must cost exactly the timeout the caller chose. The codec is
//! therefore a pure function of bytes and fixed buffers; all waiting lives in
//! [`crate::serial`]. (`dynamixel2` 0.9 allocates per transfer, blocks ~34 ms for a missing
//! reply and has no Fast Sync Read.)
//!
//! # Fast Sync Read status
//!
//! One packet from ID `0xFE` answers a Fast Sync Read of `n` bytes from `N` servos; its
//! parameters are `N` blocks `ERR ID DATA[n] CRC_L CRC_H`, except that the last block's CRC is the
//! packet's own CRC (so `LEN = 1 + N·(n + 4)`). Each servo appends its block and a CRC running
//! over the packet so far. This decoder checks the packet CRC, which covers every block (and the
//! intermediate CRCs); the intermediate CRCs are reported by [`FastBlock::crc`] but not required
//! to match, since the outer CRC already proves integrity.

use thiserror::Error;

/// The packet header.
pub const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];
/// The broadcast ID (Sync Read/Write, Fast Sync Read status).
pub const BROADCAST_ID: u8 = 0xFE;
/// Largest packet (stuffed, with header and CRC) this codec handles. A two-servo bridge sends
/// and receives packets of a few dozen bytes; the emulator's longest reply is a full table read.
pub const MAX_PACKET: usize = 300;
/// Largest parameter block after destuffing.
pub const MAX_PARAMS: usize = MAX_PACKET - 10;

/// Instruction codes.
pub mod inst {
    /// Ping.
    pub const PING: u8 = 0x01;
    /// Read.
    pub const READ: u8 = 0x02;
    /// Write.
    pub const WRITE: u8 = 0x03;
    /// Reboot: clears a latched hardware error; RAM back to its defaults.
    pub const REBOOT: u8 = 0x08;
    /// Status (reply).
    pub const STATUS: u8 = 0x55;
    /// Sync Read.
    pub const SYNC_READ: u8 = 0x82;
    /// Sync Write.
    pub const SYNC_WRITE: u8 = 0x83;
    /// Fast Sync Read.
    pub const FAST_SYNC_READ: u8 = 0x8A;
}

/// Status packet error field: the `Alert` bit (a hardware error is latched) and the 7-bit code.
pub mod status_error {
    /// A hardware error is latched; see Hardware Error Status (70).
    pub const ALERT: u8 = 0x80;
    /// Result fail.
    pub const RESULT_FAIL: u8 = 0x01;
    /// Instruction error.
    pub const INSTRUCTION: u8 = 0x02;
    /// CRC error.
    pub const CRC: u8 = 0x03;
    /// Data range error.
    pub const DATA_RANGE: u8 = 0x04;
    /// Data length error.
    pub const DATA_LENGTH: u8 = 0x05;
    /// Data limit error.
    pub const DATA_LIMIT: u8 = 0x06;
    /// Access error.
    pub const ACCESS: u8 = 0x07;
}

const fn crc_table() -> [u16; 256] {
    let mut t = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = (i as u16) << 8;
        let mut b = 0;
        while b < 8 {
            c = if c & 0x8000 != 0 {
                (c << 1) ^ 0x8005
            } else {
                c << 1
            };
            b += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
}

static CRC_TABLE: [u16; 256] = crc_table();

/// Continues a Protocol 2.0 CRC over `data` (start with `crc = 0`).
pub fn crc16(crc: u16, data: &[u8]) -> u16 {
    data.iter().fold(crc, |crc, &b| {
        (crc << 8) ^ CRC_TABLE[(((crc >> 8) as u8) ^ b) as usize]
    })
}

/// Why a packet could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum EncodeError {
    /// The packet (after stuffing) does not fit the buffer.
    #[error("packet needs more than the {capacity} bytes of its buffer")]
    BufferTooSmall {
        /// The buffer's length.
        capacity: usize,
    },
}

/// Builds one packet in a caller's buffer, stuffing parameters as they are pushed.
#[derive(Debug)]
pub struct PacketWriter<'a> {
    buf: &'a mut [u8],
    pos: usize,
    /// The last two *raw* parameter bytes, for stuffing.
    last: [u8; 2],
    overflow: bool,
}

impl<'a> PacketWriter<'a> {
    /// Starts a packet to/from `id` with instruction `instruction`.
    pub fn new(buf: &'a mut [u8], id: u8, instruction: u8) -> Self {
        let mut w = PacketWriter {
            buf,
            pos: 0,
            last: [0, 0],
            overflow: false,
        };
        for b in HEADER {
            w.raw(b);
        }
        w.raw(id);
        w.raw(0);
        w.raw(0);
        w.raw(instruction);
        w
    }

    fn raw(&mut self, b: u8) {
        match self.buf.get_mut(self.pos) {
            Some(slot) => {
                *slot = b;
                self.pos += 1;
            }
            None => self.overflow = true,
        }
    }

    /// Appends one parameter byte (stuffed when it completes `FF FF FD`).
    pub fn u8(&mut self, b: u8) -> &mut Self {
        self.raw(b);
        if b == 0xFD && self.last == [0xFF, 0xFF] {
            self.raw(0xFD);
        }
        self.last = [self.last[1], b];
        self
    }

    /// Appends a little-endian `u16`.
    pub fn u16(&mut self, v: u16) -> &mut Self {
        self.bytes(&v.to_le_bytes())
    }

    /// Appends a little-endian `u32`.
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.bytes(&v.to_le_bytes())
    }

    /// Appends bytes.
    pub fn bytes(&mut self, bytes: &[u8]) -> &mut Self {
        for &b in bytes {
            self.u8(b);
        }
        self
    }

    /// The CRC of everything written so far (a Fast Sync Read block's intermediate CRC).
    pub fn running_crc(&self) -> u16 {
        crc16(0, &self.buf[..self.pos.min(self.buf.len())])
    }

    /// Fills in the length, appends the CRC and returns the packet's length.
    pub fn finish(mut self) -> Result<usize, EncodeError> {
        let len = self.pos + 2 - 7;
        if self.overflow || self.pos + 2 > self.buf.len() || len > u16::MAX as usize {
            return Err(EncodeError::BufferTooSmall {
                capacity: self.buf.len(),
            });
        }
        self.buf[5..7].copy_from_slice(&(len as u16).to_le_bytes());
        let crc = crc16(0, &self.buf[..self.pos]);
        self.raw(crc as u8);
        self.raw((crc >> 8) as u8);
        Ok(self.pos)
    }
}

/// Encodes one packet with raw (unstuffed) `params` into `buf`; returns its length.
pub fn encode(
    buf: &mut [u8],
    id: u8,
    instruction: u8,
    params: &[u8],
) -> Result<usize, EncodeError> {
    let mut w = PacketWriter::new(buf, id, instruction);
    w.bytes(params);
    w.finish()
}

/// Ping `id`.
pub fn ping(buf: &mut [u8], id: u8) -> Result<usize, EncodeError> {
    encode(buf, id, inst::PING, &[])
}

/// Reboot `id` (it answers with a status, then restarts).
pub fn reboot(buf: &mut [u8], id: u8) -> Result<usize, EncodeError> {
    encode(buf, id, inst::REBOOT, &[])
}

/// Read `len` bytes at `addr` of `id`.
pub fn read(buf: &mut [u8], id: u8, addr: u16, len: u16) -> Result<usize, EncodeError> {
    let mut w = PacketWriter::new(buf, id, inst::READ);
    w.u16(addr).u16(len);
    w.finish()
}

/// Write `data` at `addr` of `id`.
pub fn write(buf: &mut [u8], id: u8, addr: u16, data: &[u8]) -> Result<usize, EncodeError> {
    let mut w = PacketWriter::new(buf, id, inst::WRITE);
    w.u16(addr).bytes(data);
    w.finish()
}

/// Sync Read of `len` bytes at `addr` from each of `ids` (each answers with its own status).
pub fn sync_read(buf: &mut [u8], addr: u16, len: u16, ids: &[u8]) -> Result<usize, EncodeError> {
    let mut w = PacketWriter::new(buf, BROADCAST_ID, inst::SYNC_READ);
    w.u16(addr).u16(len).bytes(ids);
    w.finish()
}

/// Fast Sync Read of `len` bytes at `addr` from each of `ids` (one combined status).
pub fn fast_sync_read(
    buf: &mut [u8],
    addr: u16,
    len: u16,
    ids: &[u8],
) -> Result<usize, EncodeError> {
    let mut w = PacketWriter::new(buf, BROADCAST_ID, inst::FAST_SYNC_READ);
    w.u16(addr).u16(len).bytes(ids);
    w.finish()
}

/// Sync Write of `N`-byte `data[i]` at `addr` to `ids[i]` (no reply).
pub fn sync_write<const N: usize>(
    buf: &mut [u8],
    addr: u16,
    ids: &[u8],
    data: &[[u8; N]],
) -> Result<usize, EncodeError> {
    let mut w = PacketWriter::new(buf, BROADCAST_ID, inst::SYNC_WRITE);
    w.u16(addr).u16(N as u16);
    for (id, d) in ids.iter().zip(data) {
        w.u8(*id).bytes(d);
    }
    w.finish()
}

/// A status packet from `id` with error field `error` and `data`.
pub fn status(buf: &mut [u8], id: u8, error: u8, data: &[u8]) -> Result<usize, EncodeError> {
    let mut w = PacketWriter::new(buf, id, inst::STATUS);
    w.u8(error).bytes(data);
    w.finish()
}

/// A decoded packet, borrowed from the [`Decoder`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Packet<'a> {
    /// Sender (status) or addressee (instruction).
    pub id: u8,
    /// Instruction code ([`inst::STATUS`] for replies).
    pub instruction: u8,
    /// Parameters after destuffing (for a status: the error byte first).
    pub params: &'a [u8],
}

impl<'a> Packet<'a> {
    /// A status packet's error field (`None` for instructions or an empty status).
    pub fn error(&self) -> Option<u8> {
        (self.instruction == inst::STATUS)
            .then(|| self.params.first().copied())
            .flatten()
    }

    /// A status packet's data (after the error byte).
    pub fn data(&self) -> &'a [u8] {
        if self.instruction == inst::STATUS && !self.params.is_empty() {
            &self.params[1..]
        } else {
            self.params
        }
    }
}

/// Why bytes did not make a packet. The decoder has resynchronised when it reports one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum DecodeError {
    /// The CRC did not match.
    #[error("CRC mismatch: packet says {got:#06x}, bytes give {want:#06x}")]
    Crc {
        /// CRC in the packet.
        got: u16,
        /// CRC of the bytes.
        want: u16,
    },
    /// The length field is shorter than a packet can be or longer than [`MAX_PACKET`].
    #[error("bad length field {len}")]
    Length {
        /// The length field.
        len: u16,
    },
    /// Stuffing was inconsistent with the length (an unstuffed `FF FF FD` at the end).
    #[error("malformed parameter stuffing")]
    Stuffing,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    /// Matched this many header bytes.
    Header(u8),
    /// Reading ID, LEN_L, LEN_H.
    Prefix,
    /// Reading `LEN` bytes of body.
    Body,
}

/// Incremental Protocol 2.0 decoder over a byte stream, with fixed buffers.
#[derive(Debug, Clone)]
pub struct Decoder {
    raw: [u8; MAX_PACKET],
    raw_len: usize,
    /// Total length of the packet being read (header to CRC), once known.
    want: usize,
    state: State,
    params: [u8; MAX_PARAMS],
    params_len: usize,
    id: u8,
    instruction: u8,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    /// A decoder looking for a header.
    pub const fn new() -> Self {
        Decoder {
            raw: [0; MAX_PACKET],
            raw_len: 0,
            want: 0,
            state: State::Header(0),
            params: [0; MAX_PARAMS],
            params_len: 0,
            id: 0,
            instruction: 0,
        }
    }

    /// Forgets any partial packet.
    pub fn reset(&mut self) {
        self.state = State::Header(0);
        self.raw_len = 0;
    }

    /// Whether the decoder is in the middle of a packet.
    pub fn in_packet(&self) -> bool {
        self.state != State::Header(0)
    }

    /// Takes one byte. `Some(Ok(()))`: a packet is complete, read it with [`packet`](Self::packet)
    /// before the next `push`; `Some(Err(_))`: a framed packet was bad and dropped.
    pub fn push(&mut self, b: u8) -> Option<Result<(), DecodeError>> {
        match self.state {
            State::Header(m) => {
                let m = if b == HEADER[m as usize] {
                    m + 1
                } else if b == 0xFF {
                    // FF FF FF: still two FFs matched; FF FF FD FF: one.
                    if m == 3 {
                        1
                    } else {
                        m.max(1)
                    }
                } else {
                    0
                };
                if m == 4 {
                    self.raw[..4].copy_from_slice(&HEADER);
                    self.raw_len = 4;
                    self.state = State::Prefix;
                } else {
                    self.state = State::Header(m);
                }
                None
            }
            State::Prefix => {
                self.raw[self.raw_len] = b;
                self.raw_len += 1;
                if self.raw_len == 7 {
                    let len = u16::from_le_bytes([self.raw[5], self.raw[6]]);
                    // INST + CRC at least; the whole packet must fit.
                    if len < 3 || 7 + len as usize > MAX_PACKET {
                        self.reset();
                        return Some(Err(DecodeError::Length { len }));
                    }
                    self.want = 7 + len as usize;
                    self.state = State::Body;
                }
                None
            }
            State::Body => {
                self.raw[self.raw_len] = b;
                self.raw_len += 1;
                if self.raw_len < self.want {
                    return None;
                }
                self.reset();
                Some(self.finish())
            }
        }
    }

    fn finish(&mut self) -> Result<(), DecodeError> {
        let n = self.want;
        let got = u16::from_le_bytes([self.raw[n - 2], self.raw[n - 1]]);
        let want = crc16(0, &self.raw[..n - 2]);
        if got != want {
            return Err(DecodeError::Crc { got, want });
        }
        self.id = self.raw[4];
        self.instruction = self.raw[7];
        // Destuff the parameters raw[8 .. n-2].
        let stuffed = &self.raw[8..n - 2];
        let mut out = 0;
        let mut i = 0;
        while i < stuffed.len() {
            let b = stuffed[i];
            self.params[out] = b;
            out += 1;
            if b == 0xFD && i >= 2 && stuffed[i - 2] == 0xFF && stuffed[i - 1] == 0xFF {
                match stuffed.get(i + 1) {
                    Some(0xFD) => i += 1,
                    _ => return Err(DecodeError::Stuffing),
                }
            }
            i += 1;
        }
        self.params_len = out;
        Ok(())
    }

    /// The packet completed by the last `push` that returned `Some(Ok(()))`.
    pub fn packet(&self) -> Packet<'_> {
        Packet {
            id: self.id,
            instruction: self.instruction,
            params: &self.params[..self.params_len],
        }
    }
}

/// One servo's block of a Fast Sync Read status.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FastBlock<'a> {
    /// The servo's error field.
    pub error: u8,
    /// The servo's ID.
    pub id: u8,
    /// Its `n` data bytes.
    pub data: &'a [u8],
    /// Its intermediate CRC (`None` for the last block, whose CRC is the packet's).
    pub crc: Option<u16>,
}

/// Why a Fast Sync Read status did not split into blocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum FastSyncError {
    /// Not a status from the broadcast ID.
    #[error("not a Fast Sync Read status (id {id:#x}, instruction {instruction:#x})")]
    NotFastStatus {
        /// ID of the packet.
        id: u8,
        /// Its instruction.
        instruction: u8,
    },
    /// The parameter length is not `N·(n + 4) − 2`.
    #[error("{got} parameter bytes do not hold {servos} blocks of {data_len} data bytes")]
    Length {
        /// Parameter bytes.
        got: usize,
        /// Servos expected.
        servos: usize,
        /// Data bytes per servo.
        data_len: usize,
    },
}

/// Splits a Fast Sync Read status into `out.len()` blocks of `data_len` bytes each.
pub fn fast_sync_blocks<'a>(
    packet: &Packet<'a>,
    data_len: usize,
    out: &mut [Option<FastBlock<'a>>],
) -> Result<(), FastSyncError> {
    if packet.id != BROADCAST_ID || packet.instruction != inst::STATUS {
        return Err(FastSyncError::NotFastStatus {
            id: packet.id,
            instruction: packet.instruction,
        });
    }
    let servos = out.len();
    let block = data_len + 4;
    if servos == 0 || packet.params.len() + 2 != servos * block {
        return Err(FastSyncError::Length {
            got: packet.params.len(),
            servos,
            data_len,
        });
    }
    for (k, slot) in out.iter_mut().enumerate() {
        let b = &packet.params[k * block..];
        let last = k + 1 == servos;
        *slot = Some(FastBlock {
            error: b[0],
            id: b[1],
            data: &b[2..2 + data_len],
            crc: (!last).then(|| u16::from_le_bytes([b[2 + data_len], b[3 + data_len]])),
        });
    }
    Ok(())
}

/// Encodes the combined Fast Sync Read status of `blocks` (`(error, id, data)`, equal lengths).
pub fn fast_sync_status(buf: &mut [u8], blocks: &[(u8, u8, &[u8])]) -> Result<usize, EncodeError> {
    let mut w = PacketWriter::new(buf, BROADCAST_ID, inst::STATUS);
    for (k, (error, id, data)) in blocks.iter().enumerate() {
        w.u8(*error).u8(*id).bytes(data);
        if k + 1 < blocks.len() {
            let crc = w.running_crc();
            w.u16(crc);
        }
    }
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode_all(bytes: &[u8], mut f: impl FnMut(Result<Packet<'_>, DecodeError>)) {
        let mut d = Decoder::new();
        for &b in bytes {
            match d.push(b) {
                Some(Ok(())) => f(Ok(d.packet())),
                Some(Err(e)) => f(Err(e)),
                None => {}
            }
        }
    }

    #[test]
    fn crc_of_the_e_manual_ping_instruction_and_status() {
        // e-Manual, Protocol 2.0, "Ping" example: instruction to ID 1 and its status
        // (model 0x0406 = 1030, firmware 0x26).
        let ping_inst = [0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E];
        assert_eq!(crc16(0, &ping_inst[..8]), 0x4E19);
        let mut buf = [0u8; 32];
        let n = ping(&mut buf, 1).unwrap();
        assert_eq!(&buf[..n], &ping_inst);

        let status_bytes = [
            0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x55, 0x00, 0x06, 0x04, 0x26, 0x65, 0x5D,
        ];
        let n = status(&mut buf, 1, 0, &[0x06, 0x04, 0x26]).unwrap();
        assert_eq!(&buf[..n], &status_bytes);
        let mut seen = 0;
        decode_all(&status_bytes, |p| {
            let p = p.unwrap();
            assert_eq!((p.id, p.instruction, p.error()), (1, inst::STATUS, Some(0)));
            assert_eq!(p.data(), &[0x06, 0x04, 0x26]);
            seen += 1;
        });
        assert_eq!(seen, 1);
    }

    #[test]
    fn the_e_manuals_reboot_instruction() {
        // e-Manual, Protocol 2.0, "Reboot" example: ID 1.
        let mut buf = [0u8; 16];
        let n = reboot(&mut buf, 1).unwrap();
        assert_eq!(
            &buf[..n],
            &[0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x08, 0x2F, 0x4E]
        );
    }

    #[test]
    fn e_manual_read_write_and_sync_examples() {
        let mut buf = [0u8; 64];
        // Read: ID 1, Present Position (132), 4 bytes.
        let n = read(&mut buf, 1, 132, 4).unwrap();
        assert_eq!(
            &buf[..n],
            &[0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x02, 0x84, 0x00, 0x04, 0x00, 0x1D, 0x15]
        );
        // Write: ID 1, Goal Position (116) = 512.
        let n = write(&mut buf, 1, 116, &512u32.to_le_bytes()).unwrap();
        assert_eq!(
            &buf[..n],
            &[
                0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x09, 0x00, 0x03, 0x74, 0x00, 0x00, 0x02, 0x00, 0x00,
                0xCA, 0x89
            ]
        );
        // Sync Read: Present Position (132), 4 bytes, IDs 1 and 2.
        let n = sync_read(&mut buf, 132, 4, &[1, 2]).unwrap();
        assert_eq!(
            &buf[..n],
            &[
                0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0x09, 0x00, 0x82, 0x84, 0x00, 0x04, 0x00, 0x01, 0x02,
                0xCE, 0xFA
            ]
        );
        // Sync Write: Goal Position (116), ID 1 = 150, ID 2 = 170.
        let n = sync_write(
            &mut buf,
            116,
            &[1, 2],
            &[150u32.to_le_bytes(), 170u32.to_le_bytes()],
        )
        .unwrap();
        assert_eq!(
            &buf[..n],
            &[
                0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0x11, 0x00, 0x83, 0x74, 0x00, 0x04, 0x00, 0x01, 0x96,
                0x00, 0x00, 0x00, 0x02, 0xAA, 0x00, 0x00, 0x00, 0x82, 0x87
            ]
        );
    }

    #[test]
    fn stuffing_round_trip() {
        let params = [
            0xFF, 0xFF, 0xFD, 0x01, 0xFF, 0xFF, 0xFD, 0xFD, 0xFF, 0xFF, 0xFD,
        ];
        let mut buf = [0u8; 64];
        let n = encode(&mut buf, 3, inst::WRITE, &params).unwrap();
        // Three FDs inserted.
        assert_eq!(n, 10 + params.len() + 3);
        assert_eq!(&buf[8..13], &[0xFF, 0xFF, 0xFD, 0xFD, 0x01]);
        let mut got = None;
        decode_all(&buf[..n], |p| got = Some(p.map(|p| p.params.to_vec())));
        assert_eq!(got, Some(Ok(params.to_vec())));
    }

    #[test]
    fn resyncs_after_garbage_and_bad_crc() {
        let mut stream = vec![0x00, 0xFF, 0xFF, 0xFF, 0xFD, 0xFF, 0x12];
        let mut buf = [0u8; 32];
        let n = ping(&mut buf, 7).unwrap();
        let mut bad = buf[..n].to_vec();
        bad[n - 1] ^= 0x55;
        stream.extend_from_slice(&bad);
        stream.extend_from_slice(&[0xFF, 0xFF]);
        stream.extend_from_slice(&buf[..n]);
        let mut ok = 0;
        let mut crc = 0;
        decode_all(&stream, |p| match p {
            Ok(p) => {
                assert_eq!((p.id, p.instruction), (7, inst::PING));
                ok += 1
            }
            Err(DecodeError::Crc { .. }) => crc += 1,
            Err(e) => panic!("{e}"),
        });
        assert_eq!((ok, crc), (1, 1));
    }

    #[test]
    fn fast_sync_status_round_trip() {
        let mut buf = [0u8; 64];
        let a = [1u8, 2, 3, 4];
        let b = [0xFFu8, 0xFF, 0xFD, 0x00];
        let n = fast_sync_status(&mut buf, &[(0, 1, &a), (0x80, 2, &b)]).unwrap();
        let mut d = Decoder::new();
        let mut done = false;
        for &x in &buf[..n] {
            if let Some(r) = d.push(x) {
                r.unwrap();
                done = true;
            }
        }
        assert!(done);
        let p = d.packet();
        let mut blocks = [None; 2];
        fast_sync_blocks(&p, 4, &mut blocks).unwrap();
        let b0 = blocks[0].unwrap();
        let b1 = blocks[1].unwrap();
        assert_eq!((b0.error, b0.id, b0.data), (0, 1, &a[..]));
        assert_eq!((b1.error, b1.id, b1.data), (0x80, 2, &b[..]));
        assert!(b0.crc.is_some() && b1.crc.is_none());
        assert!(fast_sync_blocks(&p, 3, &mut blocks).is_err());
    }

    #[test]
    fn encode_refuses_a_small_buffer() {
        let mut buf = [0u8; 9];
        assert!(matches!(
            ping(&mut buf, 1),
            Err(EncodeError::BufferTooSmall { capacity: 9 })
        ));
        let mut big = [0u8; 16];
        assert!(write(&mut big, 1, 0, &[0xAA; 8]).is_err());
    }

    /// xorshift64*: a seeded, dependency-free source of random streams.
    fn xorshift(state: &mut u64) -> u64 {
        *state ^= *state >> 12;
        *state ^= *state << 25;
        *state ^= *state >> 27;
        state.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    #[test]
    fn random_streams_never_panic_and_valid_packets_survive() {
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut buf = [0u8; MAX_PACKET];
        let mut d = Decoder::new();
        let mut found = 0usize;
        let mut sent = 0usize;
        for round in 0..3000 {
            // Random garbage, biased towards the header bytes.
            let n = (xorshift(&mut s) % 40) as usize;
            for _ in 0..n {
                let r = xorshift(&mut s);
                let b = match r % 4 {
                    0 => 0xFF,
                    1 => 0xFD,
                    _ => (r >> 8) as u8,
                };
                if let Some(Ok(())) = d.push(b) {
                    let _ = d.packet().error();
                }
            }
            // Sometimes a length field that is short, huge or truncated.
            if round % 7 == 0 {
                for b in [
                    0xFF,
                    0xFF,
                    0xFD,
                    0x00,
                    0x01,
                    (xorshift(&mut s) % 4) as u8,
                    0xFF,
                ] {
                    let _ = d.push(b);
                }
            }
            // A valid packet with random (often stuffable) params. The decoder may be inside a
            // garbage "packet" whose length swallows it; resetting models the bridge's flush
            // before each transaction.
            let plen = (xorshift(&mut s) % 120) as usize;
            let mut params = [0u8; 120];
            for p in params.iter_mut().take(plen) {
                let r = xorshift(&mut s);
                *p = [0xFF, 0xFD, 0x00, r as u8][(r >> 32) as usize % 4];
            }
            let n = encode(&mut buf, 5, inst::WRITE, &params[..plen]).unwrap();
            d.reset();
            sent += 1;
            for &b in &buf[..n] {
                if let Some(Ok(())) = d.push(b) {
                    let p = d.packet();
                    if p.id == 5 && p.params == &params[..plen] {
                        found += 1;
                    }
                }
            }
        }
        assert_eq!(found, sent);
    }
}
