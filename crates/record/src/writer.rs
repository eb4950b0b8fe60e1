//! The recorder: typed records into chunked, compressed MCAP files, safe against SIGKILL.
//!
//! A [`Recorder`] runs on a daemon's non-real-time thread (the loop thread hands its records
//! over through `rtdrive_rt::Handoff`; nothing here is wait-free or allocation-free). It
//! writes straight into the final file — no temporary file and rename — so whatever reached
//! the disk is there even if the process dies.
//!
//! # What a SIGKILL loses
//! Messages are collected into a *chunk* in memory, compressed with zstd, and the whole chunk
//! (header, compressed data, message indexes) is written with a few `write` calls when it is
//! full ([`RecorderOptions::chunk_size`] bytes of uncompressed records) or when
//! [`RecorderOptions::flush_interval_ns`] of log time has passed since the last flush (checked
//! on every write and by [`Recorder::flush_due`], for a thread that falls idle). The
//! file is written unbuffered, so a completed chunk is in the kernel's page cache as soon as
//! `write` returns; a killed process (the kernel survives) therefore loses only the chunk being
//! filled: at most `chunk_size` bytes of records *and* at most `flush_interval_ns` of log time,
//! whichever is reached first. With the defaults (256 KiB, 1 s) that is about 0.78 s at 1 kHz
//! and 78 ms at 10 kHz of the state + command + estimates mix (337 B of records per cycle,
//! MCAP framing and message index included). Channel
//! and schema records are written inside the chunk that first uses them, so every complete
//! chunk is readable on its own terms. [`crate::read_file`] recovers such a file; it just has
//! no summary section (written by [`Recorder::finish`]). Power loss is another matter: set
//! [`RecorderOptions::sync_on_flush`] to `fsync` at every time-based flush.
//!
//! Why these numbers: a second of data is what an operator can afford to lose after a crash,
//! and larger chunks buy nothing — measured (`tests/throughput.rs`), 1 MiB chunks are 0.3 %
//! smaller than 256 KiB ones, 64 KiB ones 0.6 % larger. zstd level 1 gives 1.6× (the
//! mantissas of simulated doubles are noise; it is the framing and the integers that
//! compress): ≈ 12.5 MB per minute at 1 kHz, ≈ 118 MB at 10 kHz, for 0.11 s and 1.0 s of
//! writer CPU per minute (0.2 % and 1.8 % of a core). Level 3 saves 6 % more for 10–25 % more
//! CPU. Compression
//! runs in the calling thread (`compression_threads = 0`): zstd's worker threads would compete
//! with the real-time threads on a two-core machine and hide the writer's CPU cost.
//!
//! Each new file's directory is synced right after the file is created, so that a power cut
//! after its first synced chunk cannot lose the file's name (and with it the whole file).
//!
//! # Rotation
//! With [`RecorderOptions::max_file_bytes`] the recorder finishes a file once it has reached
//! the cap and continues in the next: `run.mcap`, `run-001.mcap`, `run-002.mcap`, … Each file
//! is complete on its own: its channels, the run's attachments and metadata are written again.
//! A file exceeds the cap by at most one chunk and its summary.
//!
//! # Never overwriting
//! With [`RecorderOptions::create_new`] (the daemons' recordings into a directory) every file
//! is created with `O_EXCL`: a name that exists — another start's, another process's — is
//! passed over to the next rotation index (`run-001.mcap`, …), never opened, so no recording
//! ever replaces another.
//!
//! # Retention
//! With [`RecorderOptions::retention`] the recorder keeps the recordings of one family (the
//! daemon's files in a state directory: every start's and every rotation's) under a total size:
//! before each file is opened, the oldest files of the family are deleted until the rest plus
//! one full file fit ([`Retention`]). A service that records every run, restarted for weeks,
//! then keeps its newest recordings and never fills the disk. The deleted files are reported
//! ([`Recorder::newly_pruned`], [`RecordingSummary::pruned`]).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crate::topic::{Record, Topic};

/// The MCAP profile string of rtdrive recordings.
pub const PROFILE: &str = "rtdrive";
/// The library string written in the MCAP header.
pub const LIBRARY: &str = concat!("rtdrive-record ", env!("CARGO_PKG_VERSION"));

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// zstd (what Foxglove and the MCAP tools default to).
    Zstd,
    /// LZ4 frames: faster, larger (see the module docs).
    Lz4,
    /// No compression.
    None,
}

/// How a [`Recorder`] writes.
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderOptions {
    /// Target uncompressed chunk size, bytes. Default 256 KiB.
    pub chunk_size: u64,
    /// Longest log-time span of a chunk before it is written out, ns. Default 1 s.
    pub flush_interval_ns: u64,
    /// Chunk compression. Default zstd.
    pub compression: Compression,
    /// zstd level (1 fastest … 19; 0 is zstd's default, 3). Default 1.
    pub compression_level: u32,
    /// Rotate to a new file once this many bytes are on disk. Default: no cap.
    pub max_file_bytes: Option<u64>,
    /// `fsync` the file at each time-based flush. Default false.
    pub sync_on_flush: bool,
    /// Create every file with `O_EXCL`, passing over names that exist (see the module docs).
    /// Default false: a file named by the caller is replaced.
    pub create_new: bool,
    /// Delete the oldest recordings of a family to stay under a total size. Default: keep all.
    pub retention: Option<Retention>,
}

/// Which old recordings a recorder may delete, and how much it keeps (see the module docs).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Retention {
    /// Cap of all the family's files together, bytes; the file about to be written counts as
    /// [`RecorderOptions::max_file_bytes`] (so set both).
    pub max_total_bytes: u64,
    /// The family, in the recording's directory: `<family>.mcap` and
    /// `<family>-<digits and dashes>.mcap` (e.g. `controller-1765950000-002.mcap` of family
    /// `controller`). Nothing else in the directory is ever touched.
    pub family: String,
}

impl Retention {
    /// Whether `name` (a file name) is a recording of this family.
    pub fn is_member(&self, name: &str) -> bool {
        let Some(stem) = name.strip_suffix(".mcap") else {
            return false;
        };
        let Some(rest) = stem.strip_prefix(self.family.as_str()) else {
            return false;
        };
        rest.is_empty()
            || rest.strip_prefix('-').is_some_and(|r| {
                !r.is_empty() && r.bytes().all(|b| b.is_ascii_digit() || b == b'-')
            })
    }

    /// Deletes the oldest files of the family in `dir` (by modification time, then name) until
    /// the others plus `reserve` bytes fit under the cap; `keep` is never deleted. Returns the
    /// deleted files.
    pub fn prune(&self, dir: &Path, reserve: u64, keep: &Path) -> std::io::Result<Vec<PathBuf>> {
        let mut files = Vec::new();
        for entry in std::fs::read_dir(dir)? {
            let entry = entry?;
            let path = entry.path();
            let name = entry.file_name();
            let Some(name) = name.to_str() else { continue };
            if path == keep || !self.is_member(name) {
                continue;
            }
            let meta = entry.metadata()?;
            if meta.is_file() {
                let modified = meta.modified().unwrap_or(std::time::UNIX_EPOCH);
                files.push((modified, path, meta.len()));
            }
        }
        files.sort();
        let mut total: u64 = files.iter().map(|f| f.2).sum::<u64>() + reserve;
        let mut pruned = Vec::new();
        for (_, path, len) in files {
            if total <= self.max_total_bytes {
                break;
            }
            std::fs::remove_file(&path)?;
            total -= len;
            pruned.push(path);
        }
        Ok(pruned)
    }
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self {
            chunk_size: 256 * 1024,
            flush_interval_ns: 1_000_000_000,
            compression: Compression::Zstd,
            compression_level: 1,
            max_file_bytes: None,
            sync_on_flush: false,
            create_new: false,
            retention: None,
        }
    }
}

/// What the recording is of: written into every file as attachments and metadata.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunInfo {
    /// Who records: `controller`, `plant`, … (metadata `rtdrive.run`, key `role`).
    pub role: String,
    /// Further key/values of the `rtdrive.run` metadata (scenario name, instance, …).
    pub run: BTreeMap<String, String>,
    /// Build information (metadata `rtdrive.build`): version, git revision, profile, …
    /// `rtdrive_record_version` is always added.
    pub build: BTreeMap<String, String>,
    /// Text files attached verbatim: `(name, media type, contents)`, e.g. the scenario and
    /// service TOML files (see [`RunInfo::attach_toml`]).
    pub attachments: Vec<(String, String, String)>,
}

impl RunInfo {
    /// Run info for `role`.
    pub fn new(role: impl Into<String>) -> Self {
        Self {
            role: role.into(),
            ..Default::default()
        }
    }

    /// Adds a TOML file (media type `application/toml`) as an attachment.
    pub fn attach_toml(mut self, name: impl Into<String>, text: impl Into<String>) -> Self {
        self.attachments
            .push((name.into(), "application/toml".into(), text.into()));
        self
    }

    /// Adds a key to the `rtdrive.build` metadata.
    pub fn build_key(mut self, key: impl Into<String>, value: impl Into<String>) -> Self {
        self.build.insert(key.into(), value.into());
        self
    }
}

/// An MCAP error as an operator needs to read it: `McapError::Io` says only "I/O error from
/// writing", so the I/O error inside it (a full disk: "No space left on device") is spelled out.
struct McapCause<'a>(&'a mcap::McapError);

impl std::fmt::Display for McapCause<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.0 {
            mcap::McapError::Io(e) => write!(f, "{e}"),
            other => write!(f, "{other}"),
        }
    }
}

/// Opening a recording failed.
#[derive(Debug, thiserror::Error)]
pub enum CreateError {
    /// The file could not be created.
    #[error("cannot create recording {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP writer failed while writing the header, attachments or metadata.
    #[error("cannot start recording {path}: {}", McapCause(source))]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: mcap::McapError,
    },
    /// The options are unusable.
    #[error("invalid recorder options: {0}")]
    Options(&'static str),
}

/// Writing a record failed. The recorder should be dropped: the file holds everything up to
/// the last complete chunk.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The MCAP writer failed (usually an I/O error: disk full).
    #[error("cannot write {topic} to {path}: {}", McapCause(source))]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The record's topic.
        topic: &'static str,
        /// The cause.
        source: mcap::McapError,
    },
    /// Rotation to the next file failed.
    #[error("cannot rotate recording: {0}")]
    Rotate(Box<RotateError>),
    /// The recorder failed before and writes nothing more.
    #[error("recorder failed earlier; nothing more is written")]
    Failed,
}

/// Rotating to the next file failed.
#[derive(Debug, thiserror::Error)]
pub enum RotateError {
    /// Finishing the full file failed.
    #[error(transparent)]
    Finish(#[from] FinishError),
    /// Opening the next file failed.
    #[error(transparent)]
    Create(#[from] CreateError),
}

/// Finishing a recording (summary section, footer) failed.
#[derive(Debug, thiserror::Error)]
pub enum FinishError {
    /// The MCAP writer failed.
    #[error("cannot finish recording {path}: {}", McapCause(source))]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: mcap::McapError,
    },
    /// Flushing or syncing the file failed.
    #[error("cannot sync recording {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// One file of a finished recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileSummary {
    /// The file.
    pub path: PathBuf,
    /// Its size in bytes.
    pub bytes: u64,
    /// Messages per topic name.
    pub counts: BTreeMap<String, u64>,
}

/// What [`Recorder::finish`] reports.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RecordingSummary {
    /// Every file written, in order.
    pub files: Vec<FileSummary>,
    /// Messages per topic name over all files.
    pub counts: BTreeMap<String, u64>,
    /// Files the retention deleted (older recordings of the family, or this recording's own
    /// first files), oldest first.
    pub pruned: Vec<PathBuf>,
    /// `fdatasync` calls of [`RecorderOptions::sync_on_flush`] (one per time-based flush).
    pub flush_syncs: u64,
    /// Time spent in them, s (the recording thread waits for the disk there).
    pub flush_sync_s: f64,
}

impl RecordingSummary {
    /// Messages over all topics and files.
    pub fn total_messages(&self) -> u64 {
        self.counts.values().sum()
    }

    /// Bytes over all files.
    pub fn total_bytes(&self) -> u64 {
        self.files.iter().map(|f| f.bytes).sum()
    }
}

/// A `File` that counts the bytes written to it (shared with the recorder, which cannot
/// reach into the MCAP writer).
struct CountingFile {
    file: File,
    written: Arc<AtomicU64>,
}

impl Write for CountingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(buf)?;
        self.written.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

impl Seek for CountingFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.file.seek(pos)
    }
}

/// The file currently written.
struct OpenFile {
    path: PathBuf,
    writer: mcap::Writer<CountingFile>,
    written: Arc<AtomicU64>,
    /// The file's channel id per topic, registered on first use.
    channels: [Option<u16>; Topic::ALL.len()],
    schemas: [Option<u16>; Topic::ALL.len()],
    counts: [u64; Topic::ALL.len()],
    /// A sync handle on the same file (the writer owns the other).
    sync: File,
}

/// Writes [`Record`]s into an MCAP recording; see the module docs.
///
/// `Send`: create it anywhere and move it to the thread that drains the loop's rings. Call
/// [`Recorder::finish`] at the end to see errors; a recorder that is merely dropped still
/// writes its last chunk and the summary section (ignoring errors).
pub struct Recorder {
    base: PathBuf,
    options: RecorderOptions,
    info: RunInfo,
    file: Option<OpenFile>,
    done: Vec<FileSummary>,
    index: u32,
    sequence: u32,
    last_flush_ns: Option<u64>,
    buf: Vec<u8>,
    /// Every file deleted by the retention, oldest first.
    pruned: Vec<PathBuf>,
    /// How many of them [`Recorder::newly_pruned`] has returned.
    pruned_reported: usize,
    /// `sync_on_flush` syncs so far, and the time they took.
    flush_syncs: u64,
    flush_sync_ns: u64,
}

fn topic_index(topic: Topic) -> usize {
    topic as usize
}

/// `fsync`s the directory of `path`, so that the file's name survives a power cut.
fn sync_dir(path: &Path) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    File::open(dir)?.sync_all()
}

/// The path of file `index` of a rotated recording: `run.mcap`, `run-001.mcap`, …
pub fn rotated_path(base: &Path, index: u32) -> PathBuf {
    if index == 0 {
        return base.to_path_buf();
    }
    let stem = base
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let name = match base.extension() {
        Some(ext) => format!("{stem}-{index:03}.{}", ext.to_string_lossy()),
        None => format!("{stem}-{index:03}"),
    };
    base.with_file_name(name)
}

impl Recorder {
    /// Creates the recording at `path` (replacing a file there, or with
    /// [`RecorderOptions::create_new`] passing over to the first free name) and writes the
    /// run's attachments and metadata.
    pub fn create(
        path: impl AsRef<Path>,
        options: RecorderOptions,
        info: RunInfo,
    ) -> Result<Self, CreateError> {
        if options.chunk_size == 0 {
            return Err(CreateError::Options("chunk_size must be positive"));
        }
        let mut recorder = Self {
            base: path.as_ref().to_path_buf(),
            options,
            info,
            file: None,
            done: Vec::new(),
            index: 0,
            sequence: 0,
            last_flush_ns: None,
            buf: Vec::with_capacity(512),
            pruned: Vec::new(),
            pruned_reported: 0,
            flush_syncs: 0,
            flush_sync_ns: 0,
        };
        recorder.file = Some(recorder.open(0)?);
        Ok(recorder)
    }

    /// Creates file `index` of the recording, or with [`RecorderOptions::create_new`] the first
    /// free one from `index` on (`self.index` follows), and syncs its directory.
    fn create_file(&mut self, index: u32) -> Result<(PathBuf, File), CreateError> {
        /// Names passed over at most: a directory of another process's files, not a race.
        const MAX_TAKEN: u32 = 10_000;
        for index in index..index.saturating_add(MAX_TAKEN) {
            let path = rotated_path(&self.base, index);
            let opened = if self.options.create_new {
                std::fs::OpenOptions::new()
                    .write(true)
                    .create_new(true)
                    .open(&path)
            } else {
                File::create(&path)
            };
            match opened {
                Ok(file) => {
                    sync_dir(&path).map_err(|source| CreateError::Io {
                        path: path.clone(),
                        source,
                    })?;
                    self.index = index;
                    return Ok((path, file));
                }
                Err(e)
                    if self.options.create_new && e.kind() == std::io::ErrorKind::AlreadyExists => {
                }
                Err(source) => return Err(CreateError::Io { path, source }),
            }
        }
        Err(CreateError::Io {
            path: rotated_path(&self.base, index),
            source: std::io::Error::new(
                std::io::ErrorKind::AlreadyExists,
                format!("this name and the next {MAX_TAKEN} rotation indices are all taken"),
            ),
        })
    }

    /// Opens file `index` of the recording, or with [`RecorderOptions::create_new`] the first
    /// free one from `index` on (`self.index` follows).
    fn open(&mut self, index: u32) -> Result<OpenFile, CreateError> {
        let (path, file) = self.create_file(index)?;
        let io = |source| CreateError::Io {
            path: path.clone(),
            source,
        };
        if let Some(retention) = &self.options.retention {
            let dir = match path.parent() {
                Some(d) if !d.as_os_str().is_empty() => d,
                _ => Path::new("."),
            };
            let reserve = self.options.max_file_bytes.unwrap_or(0);
            let pruned =
                retention
                    .prune(dir, reserve, &path)
                    .map_err(|source| CreateError::Io {
                        path: dir.to_path_buf(),
                        source,
                    })?;
            self.pruned.extend(pruned);
        }
        let sync = file.try_clone().map_err(io)?;
        let written = Arc::new(AtomicU64::new(0));
        let compression = match self.options.compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        };
        let mcap_err = |source| CreateError::Mcap {
            path: path.clone(),
            source,
        };
        let mut writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(LIBRARY)
            .compression(compression)
            .compression_level(self.options.compression_level)
            .compression_threads(0)
            .chunk_size(Some(self.options.chunk_size))
            // Buffer each chunk in memory and write it whole: the file never holds a chunk
            // header whose lengths are still to be patched.
            .disable_seeking(true)
            .create(CountingFile {
                file,
                written: written.clone(),
            })
            .map_err(mcap_err)?;
        for (name, media_type, text) in &self.info.attachments {
            writer
                .attach(&mcap::Attachment {
                    log_time: 0,
                    create_time: 0,
                    name: name.clone(),
                    media_type: media_type.clone(),
                    data: text.as_bytes().into(),
                })
                .map_err(mcap_err)?;
        }
        let mut run = self.info.run.clone();
        run.insert("role".into(), self.info.role.clone());
        run.insert("file_index".into(), index.to_string());
        run.insert("chunk_size".into(), self.options.chunk_size.to_string());
        run.insert(
            "flush_interval_ns".into(),
            self.options.flush_interval_ns.to_string(),
        );
        run.insert("time_base".into(), "CLOCK_MONOTONIC ns".into());
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "rtdrive.run".into(),
                metadata: run,
            })
            .map_err(mcap_err)?;
        let mut build = self.info.build.clone();
        build.insert(
            "rtdrive_record_version".into(),
            env!("CARGO_PKG_VERSION").into(),
        );
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "rtdrive.build".into(),
                metadata: build,
            })
            .map_err(mcap_err)?;
        Ok(OpenFile {
            path,
            writer,
            written,
            channels: [None; Topic::ALL.len()],
            schemas: [None; Topic::ALL.len()],
            counts: [0; Topic::ALL.len()],
            sync,
        })
    }

    /// Writes `record` with its own log and publish times ([`Record::log_time_ns`]).
    pub fn write(&mut self, record: &Record) -> Result<(), WriteError> {
        self.write_at(record.log_time_ns(), record.publish_time_ns(), record)
    }

    /// Writes `record` with explicit MCAP log and publish times (`CLOCK_MONOTONIC` ns).
    pub fn write_at(
        &mut self,
        log_time_ns: u64,
        publish_time_ns: u64,
        record: &Record,
    ) -> Result<(), WriteError> {
        let topic = record.topic();
        let i = topic_index(topic);
        let Some(file) = self.file.as_mut() else {
            return Err(WriteError::Failed);
        };
        let mcap_err = |path: &Path, source| WriteError::Mcap {
            path: path.to_path_buf(),
            topic: topic.name(),
            source,
        };
        let channel_id = match file.channels[i] {
            Some(id) => id,
            None => {
                let schema_id = file
                    .writer
                    .add_schema(topic.schema_name(), "protobuf", &topic.schema_data())
                    .map_err(|e| mcap_err(&file.path, e))?;
                file.schemas[i] = Some(schema_id);
                let id = file
                    .writer
                    .add_channel(schema_id, topic.name(), "protobuf", &BTreeMap::new())
                    .map_err(|e| mcap_err(&file.path, e))?;
                file.channels[i] = Some(id);
                id
            }
        };
        self.buf.clear();
        record.encode_into(&mut self.buf);
        self.sequence = self.sequence.wrapping_add(1);
        let result = file.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: self.sequence,
                log_time: log_time_ns,
                publish_time: publish_time_ns,
            },
            &self.buf,
        );
        if let Err(e) = result {
            let err = mcap_err(&file.path, e);
            self.file = None;
            return Err(err);
        }
        file.counts[i] += 1;

        // Time-based flush: bounds the log time a crash can lose at low message rates.
        self.last_flush_ns.get_or_insert(log_time_ns);
        self.flush_due(log_time_ns)?;

        if let Some(cap) = self.options.max_file_bytes {
            if self
                .file
                .as_ref()
                .is_some_and(|f| f.written.load(Ordering::Relaxed) >= cap)
            {
                self.rotate().map_err(|e| WriteError::Rotate(Box::new(e)))?;
            }
        }
        Ok(())
    }

    /// Writes the open chunk out if [`RecorderOptions::flush_interval_ns`] has passed since
    /// the last flush, `now_ns` being the current log time (`CLOCK_MONOTONIC`). [`write`]
    /// calls it; a thread that may fall idle should call it periodically too, so that the
    /// records of a burst followed by silence reach the file within the interval.
    ///
    /// [`write`]: Recorder::write
    pub fn flush_due(&mut self, now_ns: u64) -> Result<(), WriteError> {
        let Some(last) = self.last_flush_ns else {
            return Ok(()); // nothing written yet
        };
        if now_ns.saturating_sub(last) < self.options.flush_interval_ns {
            return Ok(());
        }
        self.last_flush_ns = Some(now_ns);
        let Some(file) = self.file.as_mut() else {
            return Err(WriteError::Failed);
        };
        if let Err(source) = file.writer.flush() {
            let err = WriteError::Mcap {
                path: file.path.clone(),
                topic: "the open chunk",
                source,
            };
            self.file = None;
            return Err(err);
        }
        if self.options.sync_on_flush {
            // A failed fsync shows again at finish(), which syncs too; keep recording.
            let t = std::time::Instant::now();
            let _ = file.sync.sync_data();
            self.flush_syncs += 1;
            self.flush_sync_ns += t.elapsed().as_nanos() as u64;
        }
        Ok(())
    }

    /// Finishes the current file and continues in the next one (`run-NNN.mcap`).
    pub fn rotate(&mut self) -> Result<(), RotateError> {
        let Some(file) = self.file.take() else {
            return Ok(());
        };
        let summary = Self::finish_file(file)?;
        self.done.push(summary);
        self.index += 1;
        self.file = Some(self.open(self.index)?);
        Ok(())
    }

    fn finish_file(mut file: OpenFile) -> Result<FileSummary, FinishError> {
        file.writer.finish().map_err(|source| FinishError::Mcap {
            path: file.path.clone(),
            source,
        })?;
        file.sync.sync_data().map_err(|source| FinishError::Io {
            path: file.path.clone(),
            source,
        })?;
        let counts = Topic::ALL
            .iter()
            .filter(|t| file.channels[topic_index(**t)].is_some())
            .map(|t| (t.name().to_string(), file.counts[topic_index(*t)]))
            .collect();
        Ok(FileSummary {
            bytes: file.written.load(Ordering::Relaxed),
            path: file.path,
            counts,
        })
    }

    /// Writes the open chunk out now (e.g. before a risky operation).
    pub fn flush(&mut self) -> Result<(), WriteError> {
        let Some(file) = self.file.as_mut() else {
            return Err(WriteError::Failed);
        };
        file.writer.flush().map_err(|source| WriteError::Mcap {
            path: file.path.clone(),
            topic: "the open chunk",
            source,
        })
    }

    /// Messages written so far per topic (all files).
    pub fn counts(&self) -> BTreeMap<&'static str, u64> {
        let mut out = BTreeMap::new();
        for f in &self.done {
            for (topic, n) in &f.counts {
                if let Some(t) = Topic::from_name(topic) {
                    *out.entry(t.name()).or_insert(0) += n;
                }
            }
        }
        if let Some(file) = &self.file {
            for t in Topic::ALL {
                if file.channels[topic_index(*t)].is_some() {
                    *out.entry(t.name()).or_insert(0) += file.counts[topic_index(*t)];
                }
            }
        }
        out
    }

    /// The files the retention deleted since the last call (to log them as it happens).
    pub fn newly_pruned(&mut self) -> &[PathBuf] {
        let from = std::mem::replace(&mut self.pruned_reported, self.pruned.len());
        &self.pruned[from..]
    }

    /// The file currently written.
    pub fn current_path(&self) -> Option<&Path> {
        self.file.as_ref().map(|f| f.path.as_path())
    }

    /// Writes the last chunk and the summary section of the current file, syncs it, and
    /// reports what was written.
    pub fn finish(mut self) -> Result<RecordingSummary, FinishError> {
        if let Some(file) = self.file.take() {
            let summary = Self::finish_file(file)?;
            self.done.push(summary);
        }
        let mut counts = BTreeMap::new();
        for f in &self.done {
            for (topic, n) in &f.counts {
                *counts.entry(topic.clone()).or_insert(0) += n;
            }
        }
        Ok(RecordingSummary {
            files: std::mem::take(&mut self.done),
            counts,
            pruned: std::mem::take(&mut self.pruned),
            flush_syncs: self.flush_syncs,
            flush_sync_s: self.flush_sync_ns as f64 * 1e-9,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recorder_is_send() {
        fn send<T: Send>() {}
        send::<Recorder>();
    }

    #[test]
    fn a_zero_chunk_size_is_refused() {
        let options = RecorderOptions {
            chunk_size: 0,
            ..Default::default()
        };
        let path = std::env::temp_dir().join("rtdrive-record-never-created.mcap");
        let err = Recorder::create(&path, options, RunInfo::new("x"))
            .err()
            .unwrap();
        assert!(matches!(err, CreateError::Options(_)), "{err}");
        assert!(!path.exists());
    }

    #[test]
    fn a_full_disk_reads_as_one_in_every_recording_error() {
        let full = || mcap::McapError::Io(std::io::Error::from_raw_os_error(libc::ENOSPC));
        let path = PathBuf::from("/data/run.mcap");
        for text in [
            WriteError::Mcap {
                path: path.clone(),
                topic: "the open chunk",
                source: full(),
            }
            .to_string(),
            CreateError::Mcap {
                path: path.clone(),
                source: full(),
            }
            .to_string(),
            FinishError::Mcap {
                path: path.clone(),
                source: full(),
            }
            .to_string(),
        ] {
            assert!(text.contains("/data/run.mcap"), "{text}");
            assert!(text.contains("No space left on device"), "{text}");
        }
    }
}
