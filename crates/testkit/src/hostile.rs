//! MCAP files made to hurt a reader: length fields that claim more than the file holds (up to
//! 16 EiB), strings, maps and attachments that run past their record, chunks that decompress
//! to 4 EiB or whose CRC is right over records that lie — each with what a reader must make of
//! it. Built byte by byte here (no MCAP library could write them), shared by the reader's tests
//! (`crates/record/tests/hostile.rs`) and the fault suite, which gives them to `rtdrive replay`
//! and `rtdrive plot`.

/// The MCAP magic.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// What a reader must make of a crafted file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Expect {
    /// Refused as a whole: not an MCAP recording (its start is what is damaged).
    NotMcap,
    /// Read, with nothing in it, and damage (or a torn tail) reported.
    Damaged,
}

/// One crafted file.
#[derive(Debug, Clone)]
pub struct Crafted {
    /// What it is.
    pub name: &'static str,
    /// Its bytes.
    pub bytes: Vec<u8>,
    /// What a reader must make of it.
    pub expect: Expect,
}

/// One MCAP record: opcode, length, body.
pub fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
    let mut r = vec![opcode];
    r.extend_from_slice(&(body.len() as u64).to_le_bytes());
    r.extend_from_slice(body);
    r
}

/// An MCAP string: its length (u32) and bytes.
pub fn string(s: &str) -> Vec<u8> {
    let mut b = (s.len() as u32).to_le_bytes().to_vec();
    b.extend_from_slice(s.as_bytes());
    b
}

/// The magic and a valid header record.
pub fn start() -> Vec<u8> {
    let mut f = MAGIC.to_vec();
    let mut header = string("rtdrive");
    header.extend(string("hostile"));
    f.extend(record(0x01, &header));
    f
}

/// CRC-32 (IEEE), as MCAP's.
pub fn crc32(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// An uncompressed chunk record holding `records`, with their correct CRC.
pub fn chunk(records: &[u8]) -> Vec<u8> {
    let mut body = Vec::new();
    body.extend_from_slice(&0u64.to_le_bytes());
    body.extend_from_slice(&0u64.to_le_bytes());
    body.extend_from_slice(&(records.len() as u64).to_le_bytes());
    body.extend_from_slice(&crc32(records).to_le_bytes());
    body.extend(string(""));
    body.extend_from_slice(&(records.len() as u64).to_le_bytes());
    body.extend_from_slice(records);
    record(0x06, &body)
}

/// Every crafted file, `limit` being the reader's record length limit.
pub fn crafted(limit: usize) -> Vec<Crafted> {
    let mut cases = Vec::new();
    let mut add = |name, bytes, expect| {
        cases.push(Crafted {
            name,
            bytes,
            expect,
        })
    };

    // The 33-byte file: a header record whose length says 4 EiB (9 + it = 4611686018427387921).
    let mut f = MAGIC.to_vec();
    f.push(0x01);
    f.extend_from_slice(&4_611_686_018_427_387_912u64.to_le_bytes());
    f.extend_from_slice(&[0u8; 16]);
    assert_eq!(f.len(), 33);
    add("a header of 4 EiB in 33 bytes", f, Expect::NotMcap);

    // A header whose profile string claims 4 GiB inside a record of 16 bytes.
    let mut f = MAGIC.to_vec();
    let mut body = u32::MAX.to_le_bytes().to_vec();
    body.extend_from_slice(&[b'x'; 12]);
    f.extend(record(0x01, &body));
    add("a header string of 4 GiB", f, Expect::NotMcap);

    // A chunk record of u64::MAX bytes.
    let mut f = start();
    f.push(0x06);
    f.extend_from_slice(&u64::MAX.to_le_bytes());
    f.extend_from_slice(&[0u8; 64]);
    add("a chunk of 16 EiB", f, Expect::Damaged);

    // A chunk record just under the limit in a file of a hundred bytes.
    let mut f = start();
    f.push(0x06);
    f.extend_from_slice(&((limit - 1) as u64).to_le_bytes());
    f.extend_from_slice(&[0u8; 64]);
    add("a chunk of 32 MiB in 100 bytes", f, Expect::Damaged);

    // A chunk whose compression string claims 4 GiB.
    let mut f = start();
    let mut body = vec![0u8; 24];
    body.extend_from_slice(&1u32.to_le_bytes());
    body.extend_from_slice(&0xffff_fff0u32.to_le_bytes());
    body.extend_from_slice(&[0u8; 16]);
    f.extend(record(0x06, &body));
    add("a chunk compression string of 4 GiB", f, Expect::Damaged);

    // A chunk that says it decompresses to 4 EiB.
    let mut f = start();
    let mut body = vec![0u8; 16];
    body.extend_from_slice(&(1u64 << 62).to_le_bytes());
    body.extend_from_slice(&1u32.to_le_bytes());
    body.extend(string("zstd"));
    body.extend_from_slice(&8u64.to_le_bytes());
    body.extend_from_slice(&[0x28, 0xb5, 0x2f, 0xfd, 0, 0, 0, 0]);
    f.extend(record(0x06, &body));
    add("a chunk of 4 EiB uncompressed", f, Expect::Damaged);

    // A chunk whose compressed size runs past its record.
    let mut f = start();
    let mut body = vec![0u8; 16];
    body.extend_from_slice(&8u64.to_le_bytes());
    body.extend_from_slice(&1u32.to_le_bytes());
    body.extend(string(""));
    body.extend_from_slice(&u64::MAX.to_le_bytes());
    body.extend_from_slice(&[0u8; 8]);
    f.extend(record(0x06, &body));
    add("chunk data of 16 EiB", f, Expect::Damaged);

    // A chunk whose CRC is right but whose message record claims 16 EiB.
    let mut inner = vec![0x05];
    inner.extend_from_slice(&(u64::MAX - 3).to_le_bytes());
    inner.extend_from_slice(&[0u8; 30]);
    let mut f = start();
    f.extend(chunk(&inner));
    add("a message of 16 EiB in a valid chunk", f, Expect::Damaged);

    // A chunk whose CRC is right but whose channel's topic string claims 4 GiB.
    let mut body = vec![1, 0, 0, 0];
    body.extend_from_slice(&u32::MAX.to_le_bytes());
    body.extend_from_slice(b"/rtdrive");
    let mut f = start();
    f.extend(chunk(&record(0x04, &body)));
    add(
        "a channel topic of 4 GiB in a valid chunk",
        f,
        Expect::Damaged,
    );

    // A metadata record whose map claims more than its record, and one whose value does.
    let mut f = start();
    let mut body = string("rtdrive.run");
    body.extend_from_slice(&0x7fff_ffffu32.to_le_bytes());
    body.extend(string("role"));
    f.extend(record(0x0c, &body));
    let mut body = string("rtdrive.run");
    let mut map = string("role");
    map.extend_from_slice(&0xffff_fff0u32.to_le_bytes());
    body.extend_from_slice(&(map.len() as u32).to_le_bytes());
    body.extend(map);
    f.extend(record(0x0c, &body));
    add("metadata maps of 2 and 4 GiB", f, Expect::Damaged);

    // An attachment with no room for its CRC (a parser that slices before checking would
    // panic) and one whose data claims 16 EiB.
    let mut f = start();
    let mut body = vec![0u8; 16];
    body.extend(string("scenario.toml"));
    body.extend(string("application/toml"));
    body.extend_from_slice(&0u64.to_le_bytes());
    f.extend(record(0x09, &body));
    let mut body = vec![0u8; 16];
    body.extend(string("scenario.toml"));
    body.extend(string("application/toml"));
    body.extend_from_slice(&u64::MAX.to_le_bytes());
    body.extend_from_slice(&[0u8; 8]);
    f.extend(record(0x09, &body));
    add("attachments without room", f, Expect::Damaged);

    // A schema whose data claims 4 GiB.
    let mut f = start();
    let mut body = vec![1, 0];
    body.extend(string("rtdrive.StateReceived"));
    body.extend(string("protobuf"));
    body.extend_from_slice(&u32::MAX.to_le_bytes());
    body.extend_from_slice(&[0u8; 8]);
    f.extend(record(0x03, &body));
    add("schema data of 4 GiB", f, Expect::Damaged);

    // A message index whose array claims 4 GiB (a reader must not trust an index).
    let mut f = start();
    let mut body = vec![1, 0];
    body.extend_from_slice(&u32::MAX.to_le_bytes());
    body.extend_from_slice(&[0u8; 16]);
    f.extend(record(0x07, &body));
    add("a message index of 4 GiB", f, Expect::Damaged);

    cases
}
