//! Reading recordings back, also damaged ones, and merging two recordings into one.
//!
//! The reader scans a file from the start, record by record, decompressing chunks as it meets
//! them, instead of trusting the summary at the end. That costs nothing for a complete file
//! (the whole file is read anyway) and is what makes a file cut short by a SIGKILL readable:
//! the scan stops at the first record that is incomplete — the chunk that was being written —
//! and [`Recording::truncated`] says so, with every message of the complete chunks before it.
//! A file is input from outside and is checked as such ([`crate::pull`]): lengths are bounded
//! ([`RECORD_LENGTH_LIMIT`]), every chunk's CRC is checked before its records are used, a chunk
//! that fails is skipped and counted and the read goes on after it ([`Recording::damage`]), and
//! anything but a regular file is refused.
//!
//! [`merge`] combines the controller's and the plant's own recordings (each process records
//! what it sees, on its own topics) into one file ordered by log time. Both use
//! `CLOCK_MONOTONIC`, so their log times are comparable. Messages are copied byte for byte,
//! also on topics this crate does not know.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

pub use crate::pull::{Damage, RECORD_LENGTH_LIMIT};
use crate::pull::{End, Item, Pull, PullError, RawChannel};
use crate::topic::{Record, Topic};
use crate::writer::{Compression, RecorderOptions};

/// One message read back.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedMessage {
    /// MCAP log time, `CLOCK_MONOTONIC` ns.
    pub log_time_ns: u64,
    /// MCAP publish time, `CLOCK_MONOTONIC` ns.
    pub publish_time_ns: u64,
    /// The writer's sequence number.
    pub sequence: u32,
    /// The typed message.
    pub record: Record,
}

/// An attachment read back.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AttachmentRecord {
    /// Name (e.g. `scenario.toml`).
    pub name: String,
    /// Media type (e.g. `application/toml`).
    pub media_type: String,
    /// Contents.
    pub data: Vec<u8>,
}

/// A recording read back.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Recording {
    /// The messages of known topics, in file order.
    pub messages: Vec<RecordedMessage>,
    /// Messages per topic name (known or not).
    pub counts: BTreeMap<String, u64>,
    /// Messages on topics this crate does not know (not in [`Recording::messages`]).
    pub unknown: u64,
    /// Attachments, in file order.
    pub attachments: Vec<AttachmentRecord>,
    /// Metadata records `(name, key/values)`, in file order.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// `Some(why)` when the file ends before its data section does (a killed writer): the
    /// messages are those of the complete chunks.
    pub truncated: Option<String>,
    /// What was found damaged and skipped (nothing, for a complete or a torn file).
    pub damage: Damage,
}

impl Recording {
    /// The records of one topic, in file order.
    pub fn of(&self, topic: Topic) -> impl Iterator<Item = &RecordedMessage> {
        self.messages
            .iter()
            .filter(move |m| m.record.topic() == topic)
    }

    /// The metadata record called `name`, if any (the first one).
    pub fn metadata(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, m)| m)
    }
}

/// Reading a recording failed.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be read.
    #[error("cannot read recording {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not an MCAP file (or its start is damaged): why.
    #[error("not an MCAP recording: {0}")]
    NotMcap(String),
    /// A message of a known topic does not decode with that topic's schema.
    #[error("message on {topic} at log time {log_time_ns} ns does not decode: {source}")]
    Decode {
        /// The topic.
        topic: &'static str,
        /// Its log time.
        log_time_ns: u64,
        /// The cause.
        source: prost::DecodeError,
    },
    /// A known topic was recorded with another schema than this crate's.
    #[error("topic {topic} has schema {found:?} (encoding {encoding:?}), expected {expected:?}")]
    SchemaMismatch {
        /// The topic.
        topic: &'static str,
        /// The schema name in the file.
        found: String,
        /// Its encoding.
        encoding: String,
        /// This crate's schema name.
        expected: &'static str,
    },
}

/// Merging recordings failed.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    /// An input could not be read.
    #[error("cannot read merge input {path}: {source}")]
    Input {
        /// The input.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// An input is not an MCAP file.
    #[error("merge input {path} is not an MCAP recording: {why}")]
    NotMcap {
        /// The input.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// The output could not be created or written.
    #[error("cannot write merged recording {path}: {source}")]
    Output {
        /// The output.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP writer failed on the output.
    #[error("cannot write merged recording {path}: {source}")]
    Mcap {
        /// The output.
        path: PathBuf,
        /// The cause.
        source: mcap::McapError,
    },
}

/// What [`merge`] did.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct MergeSummary {
    /// Messages per topic in the output.
    pub counts: BTreeMap<String, u64>,
    /// Inputs that were truncated (their complete chunks were merged).
    pub truncated_inputs: Vec<PathBuf>,
    /// Inputs found damaged, and what was skipped of them (the rest was merged).
    pub damaged_inputs: Vec<(PathBuf, Damage)>,
    /// Messages that came [`MERGE_WINDOW_NS`] of log time or more after a later one of their
    /// own input: written when met, so the output is not in log-time order there (the daemons
    /// never write such files: their disorder is one drain of the recorder's rings).
    pub out_of_order: u64,
}

/// How far back in log time a message may lie behind the newest one of its input and still be
/// merged in order: the merge holds this much of every input in memory, not the whole file.
pub const MERGE_WINDOW_NS: u64 = 2_000_000_000;

/// Opens `path` for reading if it is a regular file, and its length. A FIFO, a directory or a
/// device is refused with an error that says what it is, never opened for a blocking read (the
/// open itself does not block: `O_NONBLOCK`, which a regular file ignores).
pub(crate) fn open_regular(path: &Path) -> std::io::Result<(std::fs::File, u64)> {
    use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_CLOEXEC)
        .open(path)?;
    let meta = file.metadata()?;
    let kind = meta.file_type();
    let what = if kind.is_file() {
        return Ok((file, meta.len()));
    } else if kind.is_dir() {
        "a directory"
    } else if kind.is_fifo() {
        "a FIFO"
    } else if kind.is_socket() {
        "a socket"
    } else if kind.is_char_device() {
        "a character device"
    } else if kind.is_block_device() {
        "a block device"
    } else {
        "not a file"
    };
    Err(std::io::Error::new(
        std::io::ErrorKind::InvalidInput,
        format!("not a regular file (it is {what})"),
    ))
}

/// Scans the recording `src` (`len` bytes) from its start, calling `f` for every message,
/// attachment and metadata record of the data section (see [`crate::pull`]) until `f` breaks.
/// Returns how the scan ended (`None` if `f` broke) and what it found damaged.
fn scan<R: std::io::Read + std::io::Seek, E>(
    src: R,
    len: u64,
    mut f: impl FnMut(Item<'_>) -> Result<std::ops::ControlFlow<()>, E>,
    not_mcap: impl Fn(String) -> E,
    io_error: impl Fn(std::io::Error) -> E,
) -> Result<(Option<End>, Damage), E> {
    let mut pull = match Pull::new(src, len) {
        Ok(p) => p,
        Err(PullError::NotMcap(why)) => return Err(not_mcap(why)),
        Err(PullError::Io(e)) => return Err(io_error(e)),
    };
    loop {
        match pull.next() {
            Ok(Some(item)) => {
                if f(item)?.is_break() {
                    return Ok((None, pull.damage().clone()));
                }
            }
            Ok(None) => return Ok((pull.end().cloned(), pull.damage().clone())),
            Err(PullError::NotMcap(why)) => return Err(not_mcap(why)),
            Err(PullError::Io(e)) => return Err(io_error(e)),
        }
    }
}

/// What [`stream_file`] hands out, in file order.
// Each item lives on the stack for one call of the reader's callback; boxing the message (the
// large variant, most items) would cost an allocation per message for nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Streamed {
    /// A message of a known topic.
    Message(RecordedMessage),
    /// An attachment.
    Attachment(AttachmentRecord),
    /// A metadata record `(name, key/values)`.
    Metadata(String, BTreeMap<String, String>),
}

/// The totals of a [`stream_file`] read.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StreamSummary {
    /// Messages per topic name (known or not) up to where the read ended.
    pub counts: BTreeMap<String, u64>,
    /// Messages on topics this crate does not know (not handed out).
    pub unknown: u64,
    /// `Some(why)` when the file ends before its data section does (a killed writer).
    pub truncated: Option<String>,
    /// What was found damaged and skipped up to where the read ended.
    pub damage: Damage,
    /// The callback stopped the read early.
    pub stopped: bool,
}

/// Reads the recording at `path` record by record, handing each to `f` in file order without
/// holding the file or its messages in memory (one chunk at a time): what a replay or a plot of
/// a long run needs. `f` returns [`ControlFlow::Break`](std::ops::ControlFlow::Break) to stop.
/// A file cut short is read up to its last complete chunk, as [`read_file`] does; a damaged one
/// without what is damaged ([`StreamSummary::damage`]). Anything but a regular file is refused.
pub fn stream_file(
    path: impl AsRef<Path>,
    f: impl FnMut(Streamed) -> std::ops::ControlFlow<()>,
) -> Result<StreamSummary, ReadError> {
    let path = path.as_ref();
    let io = |source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let (file, len) = open_regular(path).map_err(io)?;
    stream(file, len, f, io)
}

fn stream(
    src: impl std::io::Read + std::io::Seek,
    len: u64,
    mut f: impl FnMut(Streamed) -> std::ops::ControlFlow<()>,
    io: impl Fn(std::io::Error) -> ReadError,
) -> Result<StreamSummary, ReadError> {
    use std::ops::ControlFlow;
    let mut summary = StreamSummary::default();
    let mut checked: HashMap<String, Option<Topic>> = HashMap::new();
    let (end, damage) = scan(
        src,
        len,
        |item| {
            let flow = match item {
                Item::Message {
                    header,
                    channel,
                    data,
                } => {
                    *summary.counts.entry(channel.topic.clone()).or_insert(0) += 1;
                    let topic = match checked.get(&channel.topic) {
                        Some(t) => *t,
                        None => {
                            let t = known_topic(channel)?;
                            checked.insert(channel.topic.clone(), t);
                            t
                        }
                    };
                    let Some(topic) = topic else {
                        summary.unknown += 1;
                        return Ok(ControlFlow::Continue(()));
                    };
                    let record =
                        Record::decode(topic, &data).map_err(|source| ReadError::Decode {
                            topic: topic.name(),
                            log_time_ns: header.log_time,
                            source,
                        })?;
                    f(Streamed::Message(RecordedMessage {
                        log_time_ns: header.log_time,
                        publish_time_ns: header.publish_time,
                        sequence: header.sequence,
                        record,
                    }))
                }
                Item::Attachment(a) => f(Streamed::Attachment(a)),
                Item::Metadata(m) => f(Streamed::Metadata(m.name, m.metadata)),
            };
            summary.stopped |= flow.is_break();
            Ok(flow)
        },
        ReadError::NotMcap,
        io,
    )?;
    summary.truncated = match end {
        Some(End::Truncated(why)) => Some(why),
        _ => None,
    };
    summary.damage = damage;
    Ok(summary)
}

/// Reads the recording at `path` into memory (see [`read_bytes`]; [`stream_file`] for a file
/// too large to hold).
pub fn read_file(path: impl AsRef<Path>) -> Result<Recording, ReadError> {
    let path = path.as_ref();
    let io = |source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let (file, len) = open_regular(path).map_err(io)?;
    collect(file, len, io)
}

/// Reads a recording into typed messages. A file cut short (a killed writer) is read up to its
/// last complete chunk, with [`Recording::truncated`] set.
pub fn read_bytes(bytes: &[u8]) -> Result<Recording, ReadError> {
    collect(std::io::Cursor::new(bytes), bytes.len() as u64, |source| {
        ReadError::Io {
            path: PathBuf::new(),
            source,
        }
    })
}

fn collect(
    src: impl std::io::Read + std::io::Seek,
    len: u64,
    io: impl Fn(std::io::Error) -> ReadError,
) -> Result<Recording, ReadError> {
    let mut rec = Recording::default();
    let summary = stream(
        src,
        len,
        |item| {
            match item {
                Streamed::Message(m) => rec.messages.push(m),
                Streamed::Attachment(a) => rec.attachments.push(a),
                Streamed::Metadata(name, m) => rec.metadata.push((name, m)),
            }
            std::ops::ControlFlow::Continue(())
        },
        io,
    )?;
    rec.counts = summary.counts;
    rec.unknown = summary.unknown;
    rec.truncated = summary.truncated;
    rec.damage = summary.damage;
    Ok(rec)
}

/// The topic of `channel` if it is ours, after checking its schema is ours too.
fn known_topic(channel: &RawChannel) -> Result<Option<Topic>, ReadError> {
    let Some(topic) = Topic::from_name(&channel.topic) else {
        return Ok(None);
    };
    let (found, encoding) = channel
        .schema
        .as_ref()
        .map(|s| (s.name.clone(), s.encoding.clone()))
        .unwrap_or_default();
    if found != topic.schema_name()
        || encoding != "protobuf"
        || channel.message_encoding != "protobuf"
    {
        return Err(ReadError::SchemaMismatch {
            topic: topic.name(),
            found,
            encoding,
            expected: topic.schema_name(),
        });
    }
    Ok(Some(topic))
}

/// Writes one MCAP file at `output` holding every message of `inputs`, ordered by log time
/// (ties keep the order of `inputs`, then file order), plus all their attachments and metadata.
///
/// The inputs are streamed side by side, not held in memory: a message is written once every
/// input has been read [`MERGE_WINDOW_NS`] of log time past it, so memory is that window of
/// messages however long the run. A daemon's own file is in log-time order up to one drain of
/// its recorder (the kinds of records are written a drain at a time); a message further out of
/// order is written where it is met and counted in [`MergeSummary::out_of_order`]. Truncated
/// inputs contribute their complete chunks and are listed in
/// [`MergeSummary::truncated_inputs`].
pub fn merge(
    inputs: &[impl AsRef<Path>],
    output: impl AsRef<Path>,
    options: &RecorderOptions,
) -> Result<MergeSummary, MergeError> {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    /// A message waiting in the window, ordered by (log time, input, file order).
    struct Msg {
        key: (u64, usize, u64),
        channel: usize,
        sequence: u32,
        publish_time: u64,
        data: Vec<u8>,
    }
    impl PartialEq for Msg {
        fn eq(&self, o: &Self) -> bool {
            self.key == o.key
        }
    }
    impl Eq for Msg {}
    impl PartialOrd for Msg {
        fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
            Some(self.cmp(o))
        }
    }
    impl Ord for Msg {
        fn cmp(&self, o: &Self) -> std::cmp::Ordering {
            self.key.cmp(&o.key)
        }
    }
    /// One input being read.
    struct Input<'p> {
        path: &'p Path,
        pull: Pull<std::fs::File>,
        /// The newest log time read from it (`u64::MAX` once it is exhausted).
        frontier: u64,
        read: u64,
        /// Its channels → index in the merged channel list.
        local: HashMap<u16, usize>,
    }

    let output = output.as_ref();
    let mut sources = Vec::with_capacity(inputs.len());
    for path in inputs {
        let path = path.as_ref();
        let input = |source| MergeError::Input {
            path: path.to_path_buf(),
            source,
        };
        let (file, len) = open_regular(path).map_err(input)?;
        let pull = Pull::new(file, len).map_err(|e| match e {
            PullError::NotMcap(why) => MergeError::NotMcap {
                path: path.to_path_buf(),
                why,
            },
            PullError::Io(source) => input(source),
        })?;
        sources.push(Input {
            path,
            pull,
            frontier: 0,
            read: 0,
            local: HashMap::new(),
        });
    }
    let file = std::fs::File::create(output).map_err(|source| MergeError::Output {
        path: output.to_path_buf(),
        source,
    })?;
    let mcap_err = |source| MergeError::Mcap {
        path: output.to_path_buf(),
        source,
    };
    let mut writer = mcap::WriteOptions::new()
        .profile(crate::writer::PROFILE)
        .library(crate::writer::LIBRARY)
        .compression(match options.compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        })
        .compression_level(options.compression_level)
        .compression_threads(0)
        .chunk_size(Some(options.chunk_size))
        .disable_seeking(true)
        .create(std::io::BufWriter::new(file))
        .map_err(mcap_err)?;

    let mut channels: Vec<RawChannel> = Vec::new();
    let mut ids: Vec<Option<u16>> = Vec::new();
    let mut window: BinaryHeap<Reverse<Msg>> = BinaryHeap::new();
    let mut summary = MergeSummary::default();
    let mut last_written = 0u64;
    let mut write = |m: &Msg,
                     writer: &mut mcap::Writer<std::io::BufWriter<std::fs::File>>,
                     channels: &[RawChannel],
                     ids: &mut Vec<Option<u16>>,
                     summary: &mut MergeSummary|
     -> Result<(), MergeError> {
        if m.key.0 < last_written {
            summary.out_of_order += 1;
        }
        last_written = last_written.max(m.key.0);
        let id = match ids[m.channel] {
            Some(id) => id,
            None => {
                let c = &channels[m.channel];
                let schema_id = match &c.schema {
                    Some(s) => writer
                        .add_schema(&s.name, &s.encoding, &s.data)
                        .map_err(mcap_err)?,
                    None => 0,
                };
                let id = writer
                    .add_channel(schema_id, &c.topic, &c.message_encoding, &c.metadata)
                    .map_err(mcap_err)?;
                ids[m.channel] = Some(id);
                id
            }
        };
        writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: id,
                    sequence: m.sequence,
                    log_time: m.key.0,
                    publish_time: m.publish_time,
                },
                &m.data,
            )
            .map_err(mcap_err)?;
        *summary
            .counts
            .entry(channels[m.channel].topic.clone())
            .or_insert(0) += 1;
        Ok(())
    };

    // Read on from the input that is furthest behind, so that every input's window moves.
    while let Some((i, _)) = sources
        .iter()
        .enumerate()
        .filter(|(_, s)| s.frontier != u64::MAX)
        .min_by_key(|(i, s)| (s.frontier, *i))
    {
        let src = &mut sources[i];
        let item = src.pull.next().map_err(|e| match e {
            PullError::NotMcap(why) => MergeError::NotMcap {
                path: src.path.to_path_buf(),
                why,
            },
            PullError::Io(source) => MergeError::Input {
                path: src.path.to_path_buf(),
                source,
            },
        })?;
        match item {
            None => src.frontier = u64::MAX,
            Some(Item::Attachment(a)) => writer
                .attach(&mcap::Attachment {
                    log_time: 0,
                    create_time: 0,
                    name: a.name,
                    media_type: a.media_type,
                    data: Cow::Owned(a.data),
                })
                .map_err(mcap_err)?,
            Some(Item::Metadata(m)) => writer.write_metadata(&m).map_err(mcap_err)?,
            Some(Item::Message {
                header,
                channel,
                data,
            }) => {
                let index = *src.local.entry(header.channel_id).or_insert_with(|| {
                    channels
                        .iter()
                        .position(|c| same_channel(c, channel))
                        .unwrap_or_else(|| {
                            channels.push(channel.clone());
                            ids.push(None);
                            channels.len() - 1
                        })
                });
                src.frontier = src.frontier.max(header.log_time);
                src.read += 1;
                window.push(Reverse(Msg {
                    key: (header.log_time, i, src.read),
                    channel: index,
                    sequence: header.sequence,
                    publish_time: header.publish_time,
                    data: data.into_owned(),
                }));
            }
        }
        if sources[i].frontier == u64::MAX {
            let s = &sources[i];
            if s.pull.truncated().is_some() {
                summary.truncated_inputs.push(s.path.to_path_buf());
            }
            if s.pull.damage().is_damaged() {
                summary
                    .damaged_inputs
                    .push((s.path.to_path_buf(), s.pull.damage().clone()));
            }
        }
        // Every input has been read a window past these: nothing earlier can still come.
        let horizon = sources
            .iter()
            .map(|s| s.frontier)
            .min()
            .unwrap_or(u64::MAX)
            .saturating_sub(MERGE_WINDOW_NS);
        while window.peek().is_some_and(|m| m.0.key.0 < horizon) {
            let Reverse(m) = window.pop().expect("peeked");
            write(&m, &mut writer, &channels, &mut ids, &mut summary)?;
        }
    }
    while let Some(Reverse(m)) = window.pop() {
        write(&m, &mut writer, &channels, &mut ids, &mut summary)?;
    }
    writer.finish().map_err(mcap_err)?;
    let mut inner = writer.into_inner();
    let out_err = |source| MergeError::Output {
        path: output.to_path_buf(),
        source,
    };
    std::io::Write::flush(&mut inner).map_err(out_err)?;
    // On disk, name and all, before the run says it is there.
    inner.get_ref().sync_all().map_err(out_err)?;
    let dir = match output.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(out_err)?;
    Ok(summary)
}

fn same_channel(a: &RawChannel, b: &RawChannel) -> bool {
    a.topic == b.topic
        && a.message_encoding == b.message_encoding
        && a.metadata == b.metadata
        && a.schema == b.schema
}
