//! Recordings as a hostile file, a failing disk or a killed writer leave them: crafted length
//! fields, every truncation point of a short recording, random bit flips, random bytes after
//! the magic, an empty file, a directory, a FIFO. The reader refuses or reads past each with a
//! result it can state — never a panic, never an allocation its length fields asked for beyond
//! [`RECORD_LENGTH_LIMIT`] (an abort), never a wait.
//!
//! The largest single allocation of each read is measured by this test binary's own global
//! allocator (per thread: the harness runs tests side by side).

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::panic::AssertUnwindSafe;

use common::*;
use rtdrive_record::*;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

/// [`System`], noting the largest allocation of the thread.
struct Largest;

// SAFETY: forwards every call to `System` unchanged.
unsafe impl GlobalAlloc for Largest {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = LARGEST.try_with(|l| l.set(l.get().max(layout.size())));
        // SAFETY: the caller's contract, passed on.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller's contract, passed on.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let _ = LARGEST.try_with(|l| l.set(l.get().max(layout.size())));
        // SAFETY: the caller's contract, passed on.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = LARGEST.try_with(|l| l.set(l.get().max(new_size)));
        // SAFETY: the caller's contract, passed on.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOC: Largest = Largest;

/// What reading `bytes` gave: the result or the panic's message, and the largest allocation.
fn read_guarded(bytes: &[u8]) -> (Result<Result<Recording, String>, String>, usize) {
    LARGEST.with(|l| l.set(0));
    let result = std::panic::catch_unwind(AssertUnwindSafe(|| {
        read_bytes(bytes).map_err(|e| e.to_string())
    }))
    .map_err(|e| {
        e.downcast_ref::<String>()
            .cloned()
            .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_default()
    });
    (result, LARGEST.with(|l| l.get()))
}

use rtdrive_testkit::hostile::{start, Expect, MAGIC};

/// A short recording as a daemon writes it (small chunks, so that it has several), and its
/// offset after the data end record.
fn short_recording(dir: &std::path::Path) -> (Vec<u8>, u64) {
    let path = dir.join("short.mcap");
    let options = RecorderOptions {
        chunk_size: 2 * 1024,
        ..Default::default()
    };
    let info = RunInfo::new("controller")
        .attach_toml("scenario.toml", "rate_hz = 1000\n")
        .attach_toml("service.toml", "[ipc]\n");
    let mut rec = Recorder::create(&path, options, info).unwrap();
    for r in one_of_each(1_000_000) {
        rec.write(&r).unwrap();
    }
    for k in 0..40 {
        for r in cycle(k, 2_000_000 + 1_000_000 * k) {
            rec.write(&r).unwrap();
        }
    }
    rec.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(
        summary.chunk_indexes.len() >= 4,
        "{} chunks",
        summary.chunk_indexes.len()
    );
    // The summary section starts right after the data end record; the footer (9 + 20 bytes,
    // before the end magic) says where.
    let footer_at = bytes.len() - 8 - 9 - 20;
    let summary_start =
        u64::from_le_bytes(bytes[footer_at + 9..footer_at + 17].try_into().unwrap());
    (bytes, summary_start)
}

/// What identifies a message read back, NaN payloads included (`RecordedMessage`'s `==` says
/// NaN ≠ NaN).
fn key(m: &RecordedMessage) -> (u32, u64, String) {
    (m.sequence, m.log_time_ns, format!("{:?}", m.record))
}

fn keys(r: &Recording) -> Vec<(u32, u64, String)> {
    r.messages.iter().map(key).collect()
}

/// A small splitmix64.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
}

#[test]
fn crafted_length_fields_are_refused_without_allocating_what_they_claim() {
    let cases = rtdrive_testkit::hostile::crafted(RECORD_LENGTH_LIMIT);
    // Whatever a length field says, a read allocates about what the file holds.
    let max_alloc = 64 << 10;
    let mut problems = Vec::new();
    for case in &cases {
        let (name, not_mcap) = (case.name, case.expect == Expect::NotMcap);
        let (result, largest) = read_guarded(&case.bytes);
        match result {
            Err(panic) => problems.push(format!("{name}: panicked: {panic}")),
            Ok(Err(e)) => {
                if !not_mcap {
                    problems.push(format!("{name}: refused as a whole ({e}), expected damage"));
                }
                if e.contains('\n') {
                    problems.push(format!("{name}: the error is not one line: {e:?}"));
                }
            }
            Ok(Ok(r)) => {
                if not_mcap {
                    problems.push(format!("{name}: read, expected refused"));
                } else if !r.damage.is_damaged() && r.truncated.is_none() {
                    problems.push(format!("{name}: read as intact"));
                }
                if !r.messages.is_empty() || !r.metadata.is_empty() || !r.attachments.is_empty() {
                    problems.push(format!("{name}: something was read from it: {r:?}"));
                }
                if r.damage.to_string().contains('\n') {
                    problems.push(format!("{name}: the damage is not one line: {}", r.damage));
                }
            }
        }
        if largest > max_alloc {
            problems.push(format!(
                "{name}: allocated {largest} bytes at once (at most {max_alloc})"
            ));
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn every_truncation_point_of_a_short_recording_reads_its_complete_chunks_and_no_damage() {
    let dir = temp_dir("hostile-cut");
    let (bytes, data_end) = short_recording(&dir);
    let (full, _) = read_guarded(&bytes);
    let full = full.unwrap().unwrap();
    assert!(full.truncated.is_none() && !full.damage.is_damaged());
    let total = full.messages.len();
    let full_keys = keys(&full);
    let mut problems = Vec::new();
    let (mut refused, mut torn, mut complete) = (0, 0, 0);
    let mut last = 0;
    for cut in 0..bytes.len() {
        let (result, largest) = read_guarded(&bytes[..cut]);
        let read = match result {
            Err(panic) => {
                problems.push(format!("cut at {cut}: panicked: {panic}"));
                continue;
            }
            Ok(Err(e)) => {
                refused += 1;
                if !e.starts_with("not an MCAP recording") {
                    problems.push(format!("cut at {cut}: {e}"));
                }
                continue;
            }
            Ok(Ok(r)) => r,
        };
        if read.damage.is_damaged() {
            problems.push(format!("cut at {cut}: damage {}", read.damage));
        }
        if (cut as u64) < data_end {
            torn += 1;
            if read.truncated.is_none() {
                problems.push(format!("cut at {cut}: not said to be truncated"));
            }
        } else {
            complete += 1;
            if read.truncated.is_some() || read.messages.len() != total {
                problems.push(format!(
                    "cut at {cut} after the data section: {:?}, {} messages",
                    read.truncated,
                    read.messages.len()
                ));
            }
        }
        // A longer prefix never reads fewer messages, and what it reads is the file's own.
        if read.messages.len() < last || keys(&read)[..] != full_keys[..read.messages.len()] {
            problems.push(format!("cut at {cut}: {} messages", read.messages.len()));
        }
        last = read.messages.len();
        if largest > 1 << 20 {
            problems.push(format!("cut at {cut}: allocated {largest} bytes at once"));
        }
    }
    println!(
        "{} truncation points of a {}-byte recording: {refused} refused (before its header), \
         {torn} torn, {complete} with the data section whole; {} problems",
        bytes.len(),
        bytes.len(),
        problems.len()
    );
    assert!(
        problems.is_empty(),
        "{}",
        problems[..problems.len().min(20)].join("\n")
    );
    // The header is short: almost every prefix is a torn recording.
    assert!(refused < 64 && torn > bytes.len() / 2, "{refused} {torn}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bit_flips_in_the_data_section_are_caught_and_flips_after_it_change_nothing() {
    const FLIPS: usize = 1000;
    let dir = temp_dir("hostile-flip");
    let (bytes, data_end) = short_recording(&dir);
    let (full, _) = read_guarded(&bytes);
    let full = full.unwrap().unwrap();
    let full_keys = keys(&full);
    let mut rng = Rng(0x5eed_0021);
    let mut problems = Vec::new();
    let (mut refused, mut damaged, mut unchanged) = (0, 0, 0);
    let (mut chunks_skipped, mut framing_lost) = (0, 0);
    for _ in 0..FLIPS {
        let at = (rng.next() % bytes.len() as u64) as usize;
        let bit = rng.next() % 8;
        let mut flipped = bytes.clone();
        flipped[at] ^= 1 << bit;
        let case = format!("bit {bit} of byte {at}");
        let (result, largest) = read_guarded(&flipped);
        if largest > 3 * RECORD_LENGTH_LIMIT {
            problems.push(format!("{case}: allocated {largest} bytes at once"));
        }
        match result {
            Err(panic) => problems.push(format!("{case}: panicked: {panic}")),
            Ok(Err(e)) => {
                refused += 1;
                if e.contains('\n') {
                    problems.push(format!("{case}: the error is not one line: {e:?}"));
                }
                if at as u64 >= data_end {
                    problems.push(format!("{case}: after the data section, refused: {e}"));
                }
            }
            Ok(Ok(r)) if (at as u64) < data_end => {
                if r.damage.is_damaged() {
                    damaged += 1;
                    chunks_skipped += u64::from(r.damage.skipped_chunks > 0);
                    framing_lost += u64::from(r.damage.skipped_bytes > 0);
                } else {
                    problems.push(format!(
                        "{case}: in the data section, read as intact ({:?})",
                        r.truncated
                    ));
                }
                // What is read is the file's own: every message it holds is one of the
                // intact file's, in order.
                let mut original = full_keys.iter();
                if !keys(&r).iter().all(|m| original.any(|o| o == m)) {
                    problems.push(format!("{case}: a message that was not written"));
                }
            }
            Ok(Ok(r)) => {
                unchanged += 1;
                if r.damage.is_damaged() || r.truncated.is_some() || keys(&r) != full_keys {
                    problems.push(format!("{case}: after the data section, read differently"));
                }
            }
        }
    }
    println!(
        "{FLIPS} bit flips of a {}-byte recording (data section {data_end} bytes): {refused} \
         refused, {damaged} read as damaged ({chunks_skipped} with a chunk skipped, \
         {framing_lost} with framing found again), {unchanged} after the data section read \
         unchanged; {} problems",
        bytes.len(),
        problems.len()
    );
    assert!(
        problems.is_empty(),
        "{}",
        problems[..problems.len().min(20)].join("\n")
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_chunk_whose_crc_fails_is_skipped_and_counted_and_the_chunks_after_it_are_read() {
    let dir = temp_dir("hostile-chunk");
    let (bytes, _) = short_recording(&dir);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let full = read_bytes(&bytes).unwrap();
    // Damage the compressed data of the second chunk, and the length field of the fourth.
    let second = &summary.chunk_indexes[1];
    let mut damaged = bytes.clone();
    let mid = (second.chunk_start_offset + second.chunk_length - 20) as usize;
    damaged[mid] ^= 0x40;
    let r = read_bytes(&damaged).unwrap();
    assert_eq!(r.damage.skipped_chunks, 1, "{}", r.damage);
    assert!(r.damage.data_crc_mismatch, "{}", r.damage);
    assert!(r.truncated.is_none());
    let last = full.messages.last().unwrap();
    assert_eq!(
        r.messages.last(),
        Some(last),
        "the chunks after it are read"
    );
    assert!(r.messages.len() < full.messages.len());
    assert!(
        r.damage.to_string().contains(&format!(
            "chunk at offset {} skipped",
            second.chunk_start_offset
        )),
        "{}",
        r.damage
    );

    let fourth = &summary.chunk_indexes[3];
    let mut reframed = bytes.clone();
    let len_at = (fourth.chunk_start_offset + 1 + 3) as usize;
    reframed[len_at] ^= 0x10;
    let r = read_bytes(&reframed).unwrap();
    assert!(r.damage.skipped_bytes > 0, "{}", r.damage);
    assert_eq!(
        r.messages.last(),
        Some(last),
        "the chunks after it are read"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn random_bytes_after_the_magic_are_refused_or_read_as_damaged_never_a_panic() {
    let mut rng = Rng(0xbad_f11e);
    let mut problems = Vec::new();
    let mut outcomes = [0usize; 2];
    for k in 0..300 {
        let len = (rng.next() % 4096) as usize;
        let mut f = if k % 2 == 0 { MAGIC.to_vec() } else { start() };
        f.extend((0..len).map(|_| rng.next() as u8));
        let (result, largest) = read_guarded(&f);
        match result {
            Err(panic) => problems.push(format!("case {k}: panicked: {panic}")),
            Ok(Err(_)) => outcomes[0] += 1,
            Ok(Ok(r)) => {
                outcomes[1] += 1;
                if !r.messages.is_empty() {
                    problems.push(format!("case {k}: messages read from noise"));
                }
            }
        }
        if largest > 1 << 20 {
            problems.push(format!("case {k}: allocated {largest} bytes at once"));
        }
    }
    println!(
        "300 files of random bytes after the magic: {} refused, {} read as damaged or torn",
        outcomes[0], outcomes[1]
    );
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn an_empty_file_a_directory_and_a_fifo_are_refused_at_once_saying_what_they_are() {
    let dir = temp_dir("hostile-kinds");
    let empty = dir.join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let err = read_file(&empty).unwrap_err().to_string();
    assert!(err.contains("the file is empty"), "{err}");

    let sub = dir.join("a-directory.mcap");
    std::fs::create_dir(&sub).unwrap();
    let err = read_file(&sub).unwrap_err().to_string();
    assert!(
        err.contains("not a regular file (it is a directory)"),
        "{err}"
    );

    let fifo = dir.join("fifo.mcap");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    // Opened without a writer: a blocking open would never return.
    let (tx, rx) = std::sync::mpsc::channel();
    let path = fifo.clone();
    std::thread::spawn(move || {
        let _ = tx.send(read_file(&path).map(|_| ()).map_err(|e| e.to_string()));
    });
    let err = rx
        .recv_timeout(std::time::Duration::from_secs(20))
        .expect("reading a FIFO returned")
        .unwrap_err();
    assert!(err.contains("not a regular file (it is a FIFO)"), "{err}");
    for e in [&empty, &fifo] {
        let err = stream_file(e, |_| std::ops::ControlFlow::Continue(())).unwrap_err();
        assert!(!err.to_string().contains('\n'));
    }
    let err = merge(&[&fifo], dir.join("out.mcap"), &RecorderOptions::default()).unwrap_err();
    assert!(err.to_string().contains("it is a FIFO"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn files_written_by_python_mcap_with_foreign_schemas_are_read_for_what_they_are_or_refused() {
    let dir = temp_dir("hostile-python");
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/foreign_recordings.py");
    let out = match std::process::Command::new("python3")
        .arg(&script)
        .arg(&dir)
        .arg(Topic::State.schema_name())
        .output()
    {
        Ok(o) if o.status.success() => o,
        Ok(o) => {
            eprintln!(
                "skipped: the Python mcap writer is not available ({}); pip install mcap",
                String::from_utf8_lossy(&o.stderr)
                    .lines()
                    .last()
                    .unwrap_or("")
            );
            return;
        }
        Err(e) => {
            eprintln!("skipped: python3 not found ({e})");
            return;
        }
    };
    let files: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(str::to_string)
        .collect();
    assert_eq!(files.len(), 7, "{files:?}");
    let mut problems = Vec::new();
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        let (result, _) = read_guarded(&bytes);
        let name = std::path::Path::new(f)
            .file_name()
            .unwrap()
            .to_string_lossy();
        match (name.as_ref(), result) {
            (_, Err(panic)) => problems.push(format!("{name}: panicked: {panic}")),
            ("our-topic-as-json.mcap", Ok(Err(e))) if e.contains("has schema") => {}
            ("our-schema-over-noise.mcap", Ok(Err(e))) if e.contains("does not decode") => {}
            ("our-schema-over-noise.mcap", Ok(Ok(r))) if !r.damage.is_damaged() => {}
            (n, Ok(Ok(r))) if n.starts_with("foreign") || n.starts_with("controller-run") => {
                if !r.messages.is_empty() || r.unknown != 200 || r.damage.is_damaged() {
                    problems.push(format!(
                        "{name}: {} messages, {} unknown, {}",
                        r.messages.len(),
                        r.unknown,
                        r.damage
                    ));
                }
            }
            (_, other) => problems.push(format!("{name}: {other:?}")),
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
    std::fs::remove_dir_all(&dir).unwrap();
}
