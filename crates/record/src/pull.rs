//! The scan under every read: an MCAP file record by record from its start, refusing what it
//! cannot trust.
//!
//! A recording is input from outside: a file from another machine, a disk that flipped a bit, a
//! writer killed mid-chunk, or a file made to hurt. So nothing in it is believed before it is
//! checked, and nothing it says about itself makes the reader allocate or wait:
//!
//! * **Lengths are bounded.** mcap's linear reader runs with
//!   `LinearReaderOptions::record_length_limit` = [`RECORD_LENGTH_LIMIT`] (a record, and a
//!   chunk compressed or not, longer than that is refused), and is handed at most
//!   [`READ_SIZE`] bytes per read and never more than the file has left, so what it buffers
//!   grows with what the file really holds, never with a length field. The strings and maps inside a record are checked against the
//!   record's own length before mcap's parser sees them ([`check_lengths`]): that parser reserves
//!   what a string's length field says before it reads the string.
//! * **Chunks are read whole and checked here.** The outer reader hands each chunk record over
//!   undecoded (`emit_chunks`); a reader of its own decompresses it, checks its CRC and parses
//!   every record in it before any of them is used. A chunk that fails is skipped and counted
//!   ([`Damage::skipped_chunks`]), and the chunks after it are read: mcap's reader, which does not
//!   advance past a bad chunk, never sees it.
//! * **Framing that is lost is found again.** A record whose length field is damaged leaves the
//!   reader at a place that is no record; the scan then looks, byte by byte, for the next chunk
//!   whose header is consistent and whose (non-zero) CRC matches, and goes on from there,
//!   counting the bytes in between ([`Damage::skipped_bytes`]).
//! * **A torn tail is not damage.** A writer killed by SIGKILL leaves a file that ends inside a
//!   record, with no intact chunk after it and without the end magic a finished file has: that
//!   is the documented truncation ([`End::Truncated`]). Anything else the data section's CRC
//!   (its `DataEnd` record, checked) or the checks above catch is damage.
//!
//! What lies after the data section (the summary: indexes and statistics) is not read: every
//! message is in the data section, and the reader never trusts an index.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::io::{Read, Seek, SeekFrom};

use mcap::records::op;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::McapError;

use crate::reader::AttachmentRecord;

/// The longest record the reader accepts, and the largest chunk, compressed or not, in bytes:
/// 32 MiB. rtdrive's own chunks hold 256 KiB of records (and one message more), its largest
/// other records are the scenario and service files; the MCAP libraries' writers default to
/// chunks of 1–8 MiB. A chunk in memory takes at most about three times this (its bytes, a copy
/// for its own reader, and the decompressed records).
pub const RECORD_LENGTH_LIMIT: usize = 32 << 20;

/// At most this many bytes are handed to the linear reader per read.
pub const READ_SIZE: usize = 256 << 10;

/// How many problems [`Damage::problems`] keeps (the counts go on).
const MAX_PROBLEMS: usize = 8;

/// The MCAP magic, at the start and the end of a finished file.
const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Opcode and length, the start of every record.
const RECORD_HEAD: u64 = 9;

/// What a read found damaged: parts of a file that was changed after it was written (a flipped
/// bit, an overwritten block) or made to be read wrong. Empty for a complete file and for one cut
/// short by a killed writer ([`End::Truncated`] is not damage).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Damage {
    /// Chunks skipped whole: their CRC failed, or they did not decompress or parse.
    pub skipped_chunks: u64,
    /// Records outside chunks (attachments, metadata, channels, …) that did not parse.
    pub skipped_records: u64,
    /// Bytes skipped to find the next intact chunk after a record whose framing was damaged (to
    /// the end of the file when none came).
    pub skipped_bytes: u64,
    /// Messages on a channel whose declaration was not read (it was in a skipped chunk).
    pub undeclared_messages: u64,
    /// The data section's CRC (in its `DataEnd` record) does not match the file.
    pub data_crc_mismatch: bool,
    /// The data section ended without its `DataEnd` record, yet the file is not torn.
    pub no_data_end: bool,
    /// The first problems, each with its file offset.
    pub problems: Vec<String>,
}

impl Damage {
    /// Whether anything was damaged.
    pub fn is_damaged(&self) -> bool {
        self.skipped_chunks > 0
            || self.skipped_records > 0
            || self.skipped_bytes > 0
            || self.undeclared_messages > 0
            || self.data_crc_mismatch
            || self.no_data_end
    }

    fn problem(&mut self, text: String) {
        if self.problems.len() < MAX_PROBLEMS {
            self.problems.push(text);
        }
    }

    /// Merges what another read of another file found (a merge's inputs).
    pub fn add(&mut self, other: &Damage) {
        self.skipped_chunks += other.skipped_chunks;
        self.skipped_records += other.skipped_records;
        self.skipped_bytes += other.skipped_bytes;
        self.undeclared_messages += other.undeclared_messages;
        self.data_crc_mismatch |= other.data_crc_mismatch;
        self.no_data_end |= other.no_data_end;
        for p in &other.problems {
            self.problem(p.clone());
        }
    }
}

impl std::fmt::Display for Damage {
    /// One line: the counts, then the first problem.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut parts = Vec::new();
        let mut count = |n: u64, what: &str| {
            if n > 0 {
                parts.push(format!("{n} {what}"));
            }
        };
        count(self.skipped_chunks, "chunk(s) skipped");
        count(self.skipped_records, "record(s) skipped");
        count(self.skipped_bytes, "byte(s) skipped");
        count(
            self.undeclared_messages,
            "message(s) on undeclared channels",
        );
        if self.data_crc_mismatch {
            parts.push("data section CRC mismatch".into());
        }
        if self.no_data_end {
            parts.push("no data end record".into());
        }
        if parts.is_empty() {
            return write!(f, "not damaged");
        }
        write!(f, "{}", parts.join(", "))?;
        if let Some(first) = self.problems.first() {
            write!(f, " (first: {first})")?;
        }
        Ok(())
    }
}

/// How a scan ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum End {
    /// At the data section's end record.
    Complete,
    /// The file ends inside the data section, as a killed writer leaves it: everything up to
    /// the last complete chunk was read.
    Truncated(String),
    /// The file is damaged up to its end (counted in [`Damage`]).
    Damaged,
}

/// A channel as found in a file.
#[derive(Debug, Clone)]
pub(crate) struct RawChannel {
    pub topic: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
    pub schema: Option<RawSchema>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct RawSchema {
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

/// What a scan meets, in file order (messages only from the data section).
pub(crate) enum Item<'a> {
    Message {
        header: mcap::records::MessageHeader,
        channel: &'a RawChannel,
        data: Cow<'a, [u8]>,
    },
    Attachment(AttachmentRecord),
    Metadata(mcap::records::Metadata),
}

/// Why a scan could not go on at all.
#[derive(Debug)]
pub(crate) enum PullError {
    /// Not an MCAP recording (or its start is damaged): the reason.
    NotMcap(String),
    Io(std::io::Error),
}

/// A record parsed and waiting to be handed out.
enum Pending {
    Message {
        header: mcap::records::MessageHeader,
        data: Vec<u8>,
    },
    Attachment(AttachmentRecord),
    Metadata(mcap::records::Metadata),
}

/// A record of a chunk, parsed.
enum InChunk {
    Schema(u16, RawSchema),
    Channel(mcap::records::Channel),
    Message(mcap::records::MessageHeader, Vec<u8>),
}

/// Everything but the linear reader (so a record borrowed from it can update the rest).
#[derive(Default)]
struct State {
    schemas: HashMap<u16, RawSchema>,
    channels: HashMap<u16, RawChannel>,
    pending: VecDeque<Pending>,
    seen_header: bool,
    /// A chunk record was met: the file's messages are in chunks.
    seen_chunk: bool,
    damage: Damage,
    end: Option<End>,
}

/// A recording read record by record from its start (see the module docs). Memory stays at one
/// chunk whatever the file's size.
pub(crate) struct Pull<R> {
    src: R,
    file_len: u64,
    /// The file ends with the MCAP magic: it was finished, so it cannot be a torn one.
    finished: bool,
    reader: LinearReader,
    /// File offset of the next record the reader yields.
    offset: u64,
    /// File offset of the next byte handed to the reader.
    fed: u64,
    /// The reader started at the file's start (not at a chunk found again).
    from_start: bool,
    state: State,
}

fn outer_options() -> LinearReaderOptions {
    LinearReaderOptions::default()
        .with_emit_chunks(true)
        .with_record_length_limit(RECORD_LENGTH_LIMIT)
}

impl<R: Read + Seek> Pull<R> {
    /// A scan of `src`, a file of `file_len` bytes, from its start.
    pub fn new(mut src: R, file_len: u64) -> Result<Self, PullError> {
        if file_len == 0 {
            return Err(PullError::NotMcap("the file is empty".into()));
        }
        let mut finished = false;
        if file_len >= 2 * MAGIC.len() as u64 {
            let mut tail = [0u8; 8];
            src.seek(SeekFrom::End(-8)).map_err(PullError::Io)?;
            src.read_exact(&mut tail).map_err(PullError::Io)?;
            finished = &tail == MAGIC;
        }
        src.seek(SeekFrom::Start(0)).map_err(PullError::Io)?;
        Ok(Pull {
            src,
            file_len,
            finished,
            reader: LinearReader::new_with_options(
                outer_options().with_validate_data_section_crc(true),
            ),
            offset: MAGIC.len() as u64,
            fed: 0,
            from_start: true,
            state: State::default(),
        })
    }

    /// How the scan ended (`None` while it goes on).
    pub fn end(&self) -> Option<&End> {
        self.state.end.as_ref()
    }

    /// `Some(reason)` once the scan has ended in a torn tail.
    pub fn truncated(&self) -> Option<String> {
        match &self.state.end {
            Some(End::Truncated(why)) => Some(why.clone()),
            _ => None,
        }
    }

    /// What the scan found damaged so far.
    pub fn damage(&self) -> &Damage {
        &self.state.damage
    }

    /// The next message, attachment or metadata record; `None` at the end of the data section,
    /// where the file is torn, or where it is damaged to its end (see [`Pull::end`]).
    pub fn next(&mut self) -> Result<Option<Item<'_>>, PullError> {
        loop {
            if let Some(p) = self.state.pending.pop_front() {
                // Only messages of declared channels are queued; a channel is never undeclared.
                if let Pending::Message { header, .. } = &p {
                    if !self.state.channels.contains_key(&header.channel_id) {
                        continue;
                    }
                }
                let item = match p {
                    Pending::Message { header, data } => Item::Message {
                        header,
                        channel: &self.state.channels[&header.channel_id],
                        data: Cow::Owned(data),
                    },
                    Pending::Attachment(a) => Item::Attachment(a),
                    Pending::Metadata(m) => Item::Metadata(m),
                };
                return Ok(Some(item));
            }
            if self.state.end.is_some() {
                return Ok(None);
            }
            self.advance()?;
        }
    }

    /// Reads one record of the file (or ends the scan), queueing what it holds.
    fn advance(&mut self) -> Result<(), PullError> {
        loop {
            match self.reader.next_event() {
                None => {
                    // After the end magic without a data end record.
                    self.state.damage.no_data_end = true;
                    let at = self.offset;
                    self.state.damage.problem(format!(
                        "the file ends at offset {at} without a data end record"
                    ));
                    self.state.end = Some(End::Damaged);
                    return Ok(());
                }
                Some(Ok(LinearReadEvent::ReadRequest(need))) => {
                    // Never more than the file still holds: a length field that runs past
                    // the end of the file costs nothing.
                    let left = self.file_len.saturating_sub(self.fed);
                    let want = need.min(READ_SIZE).min(left as usize).max(1);
                    let buf = self.reader.insert(want);
                    let n = loop {
                        match self.src.read(buf) {
                            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                            other => break other.map_err(PullError::Io)?,
                        }
                    };
                    self.reader.notify_read(n);
                    self.fed += n as u64;
                }
                Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                    let at = self.offset;
                    self.offset += RECORD_HEAD + data.len() as u64;
                    return self.state.record(opcode, data, at, self.from_start);
                }
                Some(Err(e)) => return self.lost(e),
            }
        }
    }

    /// The reader failed on the record at `self.offset`: find the next intact chunk, or end.
    fn lost(&mut self, e: McapError) -> Result<(), PullError> {
        let at = self.offset;
        let state = &mut self.state;
        if self.from_start && !state.seen_header {
            return Err(PullError::NotMcap(mcap_reason(&e)));
        }
        if let McapError::BadDataCrc { saved, calculated } = e {
            state.damage.data_crc_mismatch = true;
            state.damage.problem(format!(
                "data section CRC {saved:08x} in the data end record at offset {at}, computed {calculated:08x}"
            ));
            state.end = Some(End::Complete);
            return Ok(());
        }
        let eof = matches!(e, McapError::UnexpectedEof);
        match self.find_chunk(at + 1).map_err(PullError::Io)? {
            Some(next) => {
                let state = &mut self.state;
                state.damage.skipped_bytes += next - at;
                state.damage.problem(format!(
                    "{} at offset {at}: skipped {} bytes to the next intact chunk at offset {next}",
                    mcap_reason(&e),
                    next - at
                ));
                self.restart_at(next).map_err(PullError::Io)?;
            }
            None if eof && !self.finished => {
                self.state.end = Some(End::Truncated(format!(
                    "the file ends inside the record at offset {at}, with no complete chunk after it"
                )));
            }
            None => {
                let state = &mut self.state;
                state.damage.skipped_bytes += self.file_len.saturating_sub(at);
                state.damage.problem(format!(
                    "{} at offset {at}: no intact chunk after it",
                    mcap_reason(&e)
                ));
                state.end = Some(End::Damaged);
            }
        }
        Ok(())
    }

    /// Goes on reading at the chunk record at `offset`, with a reader of its own.
    fn restart_at(&mut self, offset: u64) -> std::io::Result<()> {
        self.src.seek(SeekFrom::Start(offset))?;
        self.reader = LinearReader::new_with_options(outer_options().with_skip_start_magic(true));
        self.offset = offset;
        self.fed = offset;
        self.from_start = false;
        Ok(())
    }

    /// The offset of the first intact chunk record at or after `from`: a chunk record whose
    /// header is consistent with its length and with the file, and whose non-zero CRC matches its
    /// records.
    fn find_chunk(&mut self, from: u64) -> std::io::Result<Option<u64>> {
        const WINDOW: u64 = 1 << 20;
        let window = WINDOW.min(self.file_len.saturating_sub(from)) as usize;
        let mut buf = vec![0u8; window + CHUNK_HEAD_MAX];
        let mut pos = from;
        while pos + CHUNK_HEAD_MIN as u64 <= self.file_len {
            self.src.seek(SeekFrom::Start(pos))?;
            let n = read_up_to(&mut self.src, &mut buf)?;
            let at_eof = n < buf.len();
            // Candidates whose header lies whole in the buffer (all of them at the end).
            let last = if at_eof { n } else { n - CHUNK_HEAD_MAX };
            for i in 0..last {
                if buf[i] != op::CHUNK {
                    continue;
                }
                let offset = pos + i as u64;
                let Some(len) = plausible_chunk(&buf[i..n], self.file_len - offset) else {
                    continue;
                };
                if self.verify_chunk(offset, len)? {
                    return Ok(Some(offset));
                }
            }
            if at_eof {
                break;
            }
            pos += last as u64;
        }
        Ok(None)
    }

    /// Whether the chunk record of `len` body bytes at `offset` reads whole.
    fn verify_chunk(&mut self, offset: u64, len: u64) -> std::io::Result<bool> {
        self.src.seek(SeekFrom::Start(offset + RECORD_HEAD))?;
        let mut body = Vec::new();
        (&mut self.src).take(len).read_to_end(&mut body)?;
        Ok(body.len() as u64 == len && read_chunk(&body).is_ok())
    }
}

/// The shortest chunk record head: opcode, length, then start and end time, uncompressed size,
/// uncompressed CRC, an empty compression string and the compressed size.
const CHUNK_HEAD_MIN: usize = 9 + 8 + 8 + 8 + 4 + 4 + 8;
/// The longest one a known compression gives (`zstd`).
const CHUNK_HEAD_MAX: usize = CHUNK_HEAD_MIN + 4;

/// The body length of the chunk record `head` starts, if its header is consistent: known
/// compression, a non-zero CRC, sizes within the limits, the record within the `room` bytes
/// left in the file.
fn plausible_chunk(head: &[u8], room: u64) -> Option<u64> {
    let u64_at = |i: usize| Some(u64::from_le_bytes(head.get(i..i + 8)?.try_into().ok()?));
    let u32_at = |i: usize| Some(u32::from_le_bytes(head.get(i..i + 4)?.try_into().ok()?));
    let len = u64_at(1)?;
    let uncompressed = u64_at(25)?;
    let crc = u32_at(33)?;
    let compression_len = u32_at(37)? as usize;
    let compression = head.get(41..41 + compression_len)?;
    if !matches!(compression, b"" | b"zstd" | b"lz4") || crc == 0 {
        return None;
    }
    let compressed = u64_at(41 + compression_len)?;
    let header_len = (CHUNK_HEAD_MIN - 9 + compression_len) as u64;
    let fits = len <= RECORD_LENGTH_LIMIT as u64
        && len.checked_add(RECORD_HEAD)? <= room
        && uncompressed <= RECORD_LENGTH_LIMIT as u64
        && header_len.checked_add(compressed)? <= len;
    fits.then_some(len)
}

/// Reads until `buf` is full or the file ends; the bytes read.
fn read_up_to(src: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match src.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// mcap's error as a reason in a sentence (its I/O error spelled out).
fn mcap_reason(e: &McapError) -> String {
    match e {
        McapError::Io(e) => e.to_string(),
        McapError::UnexpectedEof => "the file ends inside a record".into(),
        McapError::BadMagic => "bad MCAP magic".into(),
        other => one_line(&other.to_string()),
    }
}

/// `text` on one line.
fn one_line(text: &str) -> String {
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

impl State {
    /// One record outside chunks, `data` its body, at file offset `at`.
    fn record(
        &mut self,
        opcode: u8,
        data: &[u8],
        at: u64,
        from_start: bool,
    ) -> Result<(), PullError> {
        use mcap::records::Record as R;
        if from_start && !self.seen_header {
            // The first record of an MCAP file is its header.
            if opcode != op::HEADER {
                return Err(PullError::NotMcap(format!(
                    "the first record (opcode 0x{opcode:02x}) is not a header"
                )));
            }
            parse(opcode, data).map_err(|why| PullError::NotMcap(format!("its header: {why}")))?;
            self.seen_header = true;
            return Ok(());
        }
        match opcode {
            op::CHUNK => {
                self.seen_chunk = true;
                match read_chunk(data) {
                    Ok(records) => {
                        for r in records {
                            self.in_chunk(r);
                        }
                    }
                    Err(why) => {
                        self.damage.skipped_chunks += 1;
                        self.damage
                            .problem(format!("chunk at offset {at} skipped: {why}"));
                    }
                }
                return Ok(());
            }
            op::DATA_END => {
                self.end = Some(End::Complete);
                return Ok(());
            }
            op::FOOTER => {
                self.damage.no_data_end = true;
                self.damage.problem(format!(
                    "footer at offset {at} without a data end record before it"
                ));
                self.end = Some(End::Damaged);
                return Ok(());
            }
            // Writers put every message of a chunked file in chunks: one outside is another
            // record with a damaged opcode (a message index looks like a message then).
            op::MESSAGE if self.seen_chunk => {
                self.damage.skipped_records += 1;
                self.damage.problem(format!(
                    "message outside chunks at offset {at} skipped (the file is chunked)"
                ));
                return Ok(());
            }
            op::SCHEMA | op::CHANNEL | op::MESSAGE | op::ATTACHMENT | op::METADATA => {}
            // Indexes, statistics, a second header, records of later MCAP versions.
            _ => return Ok(()),
        }
        let record = match parse(opcode, data) {
            Ok(r) => r,
            Err(why) => {
                self.damage.skipped_records += 1;
                self.damage.problem(format!(
                    "record (opcode 0x{opcode:02x}) at offset {at} skipped: {why}"
                ));
                return Ok(());
            }
        };
        match record {
            R::Schema { header, data } => self.in_chunk(InChunk::Schema(
                header.id,
                RawSchema {
                    name: header.name,
                    encoding: header.encoding,
                    data: data.into_owned(),
                },
            )),
            R::Channel(c) => self.in_chunk(InChunk::Channel(c)),
            R::Message { header, data } => {
                self.in_chunk(InChunk::Message(header, data.into_owned()))
            }
            R::Attachment { header, data, .. } => {
                self.pending
                    .push_back(Pending::Attachment(AttachmentRecord {
                        name: header.name,
                        media_type: header.media_type,
                        data: data.into_owned(),
                    }))
            }
            R::Metadata(m) => self.pending.push_back(Pending::Metadata(m)),
            _ => {}
        }
        Ok(())
    }

    /// A schema, channel or message (of a chunk, or of an unchunked file).
    ///
    /// A schema or channel id is declared once: MCAP allows a record for it again only with the
    /// same contents (rotated writers and the summary section repeat them). Another declaration
    /// of an id is a damaged record, and is skipped rather than let it change what the id's
    /// messages are.
    fn in_chunk(&mut self, record: InChunk) {
        match record {
            InChunk::Schema(id, schema) => match self.schemas.get(&id) {
                Some(known) if *known != schema => self.redeclared("schema", id),
                Some(_) => {}
                None => {
                    self.schemas.insert(id, schema);
                }
            },
            InChunk::Channel(c) => {
                let channel = RawChannel {
                    topic: c.topic,
                    message_encoding: c.message_encoding,
                    metadata: c.metadata,
                    schema: self.schemas.get(&c.schema_id).cloned(),
                };
                match self.channels.get(&c.id) {
                    Some(known) if !same_declaration(known, &channel) => {
                        self.redeclared("channel", c.id)
                    }
                    Some(_) => {}
                    None => {
                        self.channels.insert(c.id, channel);
                    }
                }
            }
            InChunk::Message(header, data) => {
                if self.channels.contains_key(&header.channel_id) {
                    self.pending.push_back(Pending::Message { header, data });
                } else {
                    // Its channel was declared in a chunk that was skipped (writers declare
                    // every channel before its first message).
                    self.damage.undeclared_messages += 1;
                    if self.damage.undeclared_messages == 1 {
                        self.damage.problem(format!(
                            "messages on channel {} whose declaration was not read",
                            header.channel_id
                        ));
                    }
                }
            }
        }
    }
}

impl State {
    fn redeclared(&mut self, what: &str, id: u16) {
        self.damage.skipped_records += 1;
        self.damage.problem(format!(
            "a second, different declaration of {what} {id} skipped"
        ));
    }
}

fn same_declaration(a: &RawChannel, b: &RawChannel) -> bool {
    a.topic == b.topic
        && a.message_encoding == b.message_encoding
        && a.metadata == b.metadata
        && a.schema == b.schema
}

/// The records of the chunk record `body` (opcode and length stripped), all parsed, or why the
/// chunk cannot be used: it is decompressed and its CRC checked by a reader of its own before any
/// record is looked at, and one record that does not parse rejects the whole chunk.
fn read_chunk(body: &[u8]) -> Result<Vec<InChunk>, String> {
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LENGTH_LIMIT),
    );
    let framed = reader.insert(RECORD_HEAD as usize + body.len());
    framed[0] = op::CHUNK;
    framed[1..9].copy_from_slice(&(body.len() as u64).to_le_bytes());
    framed[9..].copy_from_slice(body);
    reader.notify_read(RECORD_HEAD as usize + body.len());
    let mut records = Vec::new();
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| mcap_reason(&e))? {
            // Everything is in; the reader asks for more only past the chunk's end.
            LinearReadEvent::ReadRequest(_) => reader.notify_read(0),
            LinearReadEvent::Record { opcode, data } => {
                use mcap::records::Record as R;
                match opcode {
                    op::SCHEMA | op::CHANNEL | op::MESSAGE => {}
                    _ => continue,
                }
                match parse(opcode, data)? {
                    R::Schema { header, data } => records.push(InChunk::Schema(
                        header.id,
                        RawSchema {
                            name: header.name,
                            encoding: header.encoding,
                            data: data.into_owned(),
                        },
                    )),
                    R::Channel(c) => records.push(InChunk::Channel(c)),
                    R::Message { header, data } => {
                        records.push(InChunk::Message(header, data.into_owned()))
                    }
                    _ => {}
                }
            }
        }
    }
    Ok(records)
}

/// `body` parsed as a record of `opcode`, its length fields checked first.
fn parse(opcode: u8, body: &[u8]) -> Result<mcap::records::Record<'_>, String> {
    check_lengths(opcode, body).map_err(str::to_string)?;
    mcap::parse_record(opcode, body).map_err(|e| mcap_reason(&e))
}

/// Checks that no string, map or byte array in the record `body` of `opcode` claims more bytes
/// than the body has left. mcap's parser reserves the bytes a string's length field announces
/// before reading them (a 4-byte length may announce 4 GiB), and slices an attachment's body
/// assuming room for its CRC; a record that passes here gives it neither chance.
fn check_lengths(opcode: u8, body: &[u8]) -> Result<(), &'static str> {
    let mut f = Fields { body, at: 0 };
    match opcode {
        op::HEADER => {
            f.string()?;
            f.string()?;
        }
        op::SCHEMA => {
            f.skip(2)?;
            f.string()?;
            f.string()?;
            let n = f.u32()?;
            f.skip(n as usize)?;
        }
        op::CHANNEL => {
            f.skip(4)?;
            f.string()?;
            f.string()?;
            f.map()?;
        }
        op::MESSAGE => f.skip(22)?,
        op::ATTACHMENT => {
            f.skip(16)?;
            f.string()?;
            f.string()?;
            let n = f.u64()?;
            f.skip(usize::try_from(n).map_err(|_| TOO_LONG)?)?;
            f.skip(4)?;
        }
        op::METADATA => {
            f.string()?;
            f.map()?;
        }
        _ => {}
    }
    Ok(())
}

const TOO_LONG: &str = "a length field runs past the end of its record";

/// A cursor over a record body that checks every length against what is left.
struct Fields<'a> {
    body: &'a [u8],
    at: usize,
}

impl Fields<'_> {
    fn skip(&mut self, n: usize) -> Result<(), &'static str> {
        let end = self.at.checked_add(n).ok_or(TOO_LONG)?;
        if end > self.body.len() {
            return Err(TOO_LONG);
        }
        self.at = end;
        Ok(())
    }

    fn u32(&mut self) -> Result<u32, &'static str> {
        let start = self.at;
        self.skip(4)?;
        Ok(u32::from_le_bytes(
            self.body[start..start + 4].try_into().expect("4 bytes"),
        ))
    }

    fn u64(&mut self) -> Result<u64, &'static str> {
        let start = self.at;
        self.skip(8)?;
        Ok(u64::from_le_bytes(
            self.body[start..start + 8].try_into().expect("8 bytes"),
        ))
    }

    fn string(&mut self) -> Result<(), &'static str> {
        let n = self.u32()?;
        self.skip(n as usize)
    }

    /// A string map as mcap reads it: its byte length, then key/value pairs until that many
    /// bytes are read.
    fn map(&mut self) -> Result<(), &'static str> {
        let byte_len = self.u32()? as usize;
        let start = self.at;
        if start.checked_add(byte_len).ok_or(TOO_LONG)? > self.body.len() {
            return Err(TOO_LONG);
        }
        while self.at - start < byte_len {
            self.string()?;
            self.string()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_string_longer_than_its_record_is_refused_before_mcap_parses_it() {
        // A header whose profile string claims 4 GiB - 1 in a 12-byte record.
        let mut body = u32::MAX.to_le_bytes().to_vec();
        body.extend_from_slice(b"rtdrive\0");
        assert_eq!(check_lengths(op::HEADER, &body), Err(TOO_LONG));
        // A metadata map whose byte length runs past the record.
        let mut body = 1u32.to_le_bytes().to_vec();
        body.push(b'x');
        body.extend_from_slice(&1000u32.to_le_bytes());
        assert_eq!(check_lengths(op::METADATA, &body), Err(TOO_LONG));
        // An attachment with no room for its CRC (mcap would slice before its start).
        let mut body = vec![0u8; 16];
        body.extend_from_slice(&0u32.to_le_bytes());
        body.extend_from_slice(&0u32.to_le_bytes());
        body.extend_from_slice(&0u64.to_le_bytes());
        assert_eq!(check_lengths(op::ATTACHMENT, &body), Err(TOO_LONG));
        body.extend_from_slice(&0u32.to_le_bytes());
        assert_eq!(check_lengths(op::ATTACHMENT, &body), Ok(()));
        assert!(mcap::parse_record(op::ATTACHMENT, &body).is_ok());
    }

    #[test]
    fn a_chunk_head_is_plausible_only_when_it_fits_its_length_and_the_file() {
        let mut head = vec![op::CHUNK];
        head.extend_from_slice(&100u64.to_le_bytes()); // record length
        head.extend_from_slice(&[0u8; 16]); // start, end
        head.extend_from_slice(&200u64.to_le_bytes()); // uncompressed size
        head.extend_from_slice(&0xdead_beefu32.to_le_bytes());
        head.extend_from_slice(&4u32.to_le_bytes());
        head.extend_from_slice(b"zstd");
        head.extend_from_slice(&50u64.to_le_bytes()); // compressed size
        assert_eq!(head.len(), CHUNK_HEAD_MAX);
        assert_eq!(plausible_chunk(&head, 109), Some(100));
        assert_eq!(
            plausible_chunk(&head, 108),
            None,
            "past the end of the file"
        );
        let mut zero_crc = head.clone();
        zero_crc[33..37].copy_from_slice(&0u32.to_le_bytes());
        assert_eq!(plausible_chunk(&zero_crc, 1000), None);
        let mut unknown = head.clone();
        unknown[41..45].copy_from_slice(b"zsta");
        assert_eq!(plausible_chunk(&unknown, 1000), None);
        let mut too_big = head;
        too_big[41 + 4..41 + 12].copy_from_slice(&90u64.to_le_bytes());
        assert_eq!(
            plausible_chunk(&too_big, 1000),
            None,
            "compressed past the record"
        );
    }
}
