//! The recording layer of rtdrive: one MCAP file per run and process, readable by Foxglove.
//!
//! Each daemon records what it sees — the controller every state it received, every command
//! it sent with the cycle's timing, setpoints, estimates, mode switches, events and its
//! status; the plant its ticks, events and status — into its own MCAP file, from its
//! non-real-time thread (the loop thread hands records over through `rtdrive_rt::Handoff`).
//! [`merge`] then combines the two files into one ordered by log time, and [`read_file`]
//! reads any of them back into typed [`Record`]s for replay and plotting.
//!
//! Why MCAP with protobuf: it is what Foxglove reads natively (the schemas travel inside the
//! file as `FileDescriptorSet`s, so no tool needs this crate to decode it), a protobuf
//! `double` keeps every bit of an `f64` (NaN payloads, ±Inf, −0.0 — the values a controller
//! must be debugged with, which JSON loses), and MCAP's chunked layout survives a killed
//! writer with at most the last chunk lost (see [`writer`] for the bound).
//!
//! * [`schema`] — the messages (`rtdrive.*` and the Foxglove ones), declared once for both the
//!   encoder and the embedded schema; [`descriptor`] builds the descriptors without `protoc`.
//! * [`topic`] — [`Topic`] (the channels, all under `/rtdrive/`) and [`Record`].
//! * [`writer`] — [`Recorder`]: chunked zstd, streamed in place, size-capped rotation,
//!   attachments and metadata for the run.
//! * [`reader`] — [`read_file`], tolerant of truncation, and [`merge`]; [`pull`] — the scan
//!   under both, which trusts no length and no chunk of a file before checking it.
//! * [`channels`] — the recorded input channels of each law, one table for the CSV, JSON
//!   peaks, summaries and plots; [`csv`] — the streamed CSV of a run (`rtdrive sim --csv`, the
//!   controller's `run.csv`).
//!
//! # Example
//! ```
//! use rtdrive_ipc::{StateSample, WheelTorqueCommand};
//! use rtdrive_record::{read_file, CommandSent, CycleTiming, Record, Recorder,
//!                      RecorderOptions, RunInfo, StateReceived, Topic};
//!
//! let dir = std::env::temp_dir().join(format!("rtdrive-record-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir).unwrap();
//! let path = dir.join("run.mcap");
//!
//! let info = RunInfo::new("controller").attach_toml("scenario.toml", "rate_hz = 1000\n");
//! let mut rec = Recorder::create(&path, RecorderOptions::default(), info).unwrap();
//! for k in 0..10u64 {
//!     let t = 1_000_000 * k;
//!     let sample = StateSample { seq: k, t_pub_ns: t, x: f64::NAN, ..Default::default() };
//!     let state = StateReceived::new(&sample, t + 20_000);
//!     rec.write(&Record::Pose(state.pose_in_frame())).unwrap();
//!     rec.write(&Record::State(state)).unwrap();
//!     let cmd = WheelTorqueCommand { seq: k, answers_seq: k, t_publish_ns: t + 60_000,
//!                                    ..Default::default() };
//!     let timing = CycleTiming { wake_lateness_ns: 3_000, compute_ns: 8_000, state_age_ns: 40_000, cycle_end_ns: 52_000 };
//!     rec.write(&Record::Command(CommandSent::new(&cmd, timing))).unwrap();
//! }
//! let summary = rec.finish().unwrap();
//! assert_eq!(summary.counts["/rtdrive/controller/state"], 10);
//!
//! let back = read_file(&path).unwrap();
//! assert!(back.truncated.is_none());
//! let Record::State(first) = &back.of(Topic::State).next().unwrap().record else { panic!() };
//! assert!(first.x.is_nan());
//! assert_eq!(back.attachments[0].name, "scenario.toml");
//! # std::fs::remove_dir_all(&dir).unwrap();
//! ```

pub mod channels;
pub mod csv;
pub mod descriptor;
pub mod pull;
pub mod reader;
pub mod schema;
pub mod topic;
pub mod writer;

pub use reader::{
    merge, read_bytes, read_file, stream_file, AttachmentRecord, Damage, MergeError, MergeSummary,
    ReadError, RecordedMessage, Recording, StreamSummary, Streamed, RECORD_LENGTH_LIMIT,
};
pub use schema::{
    CommandSent, ControllerStatusRecord, CycleTiming, Estimates, Event, EventKind, FrameTransform,
    ModeSwitch, OperatingTransition, PlantStatusRecord, PlantTick, Pose, PoseInFrame, PosesInFrame,
    Quaternion, SetpointRecord, StateReceived, Vector3,
};
pub use topic::{Record, Topic};
pub use writer::{
    rotated_path, Compression, CreateError, FileSummary, FinishError, Recorder, RecorderOptions,
    RecordingSummary, Retention, RotateError, RunInfo, WriteError,
};
