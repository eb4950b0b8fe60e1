//! CSV recording of a run, one row per control period, streamed through a buffer so a run of
//! tens of millions of periods never sits in memory.
//!
//! Columns: `t,x,y,theta,v,omega`, the law's input channels ([`crate::channels`]), the estimates
//! present as `est_<name>`, for tracking `xr,yr,thetar,mode`, and `saturated` (0/1). Floats are
//! written shortest-round-trip, so a reader gets back the exact f64 the simulator computed.

use crate::channels::{self, Channel};
use rtdrive_control::scenario::{LawKind, Setup};
use rtdrive_control::sim::Row;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

/// Streams rows to a CSV file. A write error stops further writing and is returned by
/// [`CsvRecorder::finish`].
pub struct CsvRecorder {
    out: BufWriter<File>,
    inputs: &'static [Channel],
    /// Indices into [`rtdrive_control::Estimates::to_array`] of the estimates the law has.
    estimates: Vec<usize>,
    tracking: bool,
    line: String,
    rows: u64,
    /// Bytes written so far (header included).
    bytes: u64,
    /// Stop writing rows before the file would exceed this many bytes.
    max_bytes: Option<u64>,
    /// Rows not written because the file reached `max_bytes`.
    rows_over_cap: u64,
    error: Option<io::Error>,
}

impl CsvRecorder {
    /// Creates the file and writes the header, buffering 1 MiB (offline runs: fewest syscalls).
    pub fn create(path: &Path, setup: &Setup) -> io::Result<Self> {
        Self::create_with_buffer(path, setup, 1 << 20)
    }

    /// Like [`CsvRecorder::create`] with a chosen buffer size. A daemon beside a real-time
    /// thread wants small writes: on a kernel without preemption a long `write` of its non-RT
    /// thread delays the RT thread's wake-up on the same core until the syscall returns.
    pub fn create_with_buffer(path: &Path, setup: &Setup, buffer_bytes: usize) -> io::Result<Self> {
        let inputs = channels::inputs(setup.law);
        // The law decides which estimates exist; the initial ones tell which.
        let initial = setup.controller.estimates().to_array();
        let estimates: Vec<usize> = (0..initial.len())
            .filter(|&i| !initial[i].is_nan())
            .collect();
        const ESTIMATE_NAMES: [&str; 4] = ["wheel_radius", "axle_length", "mass", "inertia"];
        let tracking = setup.law == LawKind::Tracking;

        let mut header = String::from("t,x,y,theta,v,omega");
        for c in inputs {
            header.push(',');
            header.push_str(c.name);
        }
        for &i in &estimates {
            header.push_str(",est_");
            header.push_str(ESTIMATE_NAMES[i]);
        }
        if tracking {
            header.push_str(",xr,yr,thetar,mode");
        }
        header.push_str(",saturated\n");

        let mut out = BufWriter::with_capacity(buffer_bytes, File::create(path)?);
        out.write_all(header.as_bytes())?;
        let bytes = header.len() as u64;
        Ok(CsvRecorder {
            out,
            inputs,
            estimates,
            tracking,
            line: String::with_capacity(512),
            rows: 0,
            bytes,
            max_bytes: None,
            rows_over_cap: 0,
            error: None,
        })
    }

    /// Caps the file at `max_bytes`: rows that would take it beyond are counted
    /// ([`CsvRecorder::rows_over_cap`]), not written. A service runs for days; its per-period
    /// CSV must not fill the disk (the MCAP recording has its own cap and rotation).
    pub fn with_max_bytes(mut self, max_bytes: u64) -> Self {
        self.max_bytes = Some(max_bytes);
        self
    }

    /// Rows left out because the file reached its cap.
    pub fn rows_over_cap(&self) -> u64 {
        self.rows_over_cap
    }

    /// Appends one row (no-op after a write error; counted, not written, once the file is at
    /// its cap).
    pub fn record(&mut self, row: &Row) {
        if self.error.is_some() {
            return;
        }
        if self.rows_over_cap > 0 {
            self.rows_over_cap += 1;
            return;
        }
        let line = &mut self.line;
        line.clear();
        let s = &row.state;
        for x in [row.t, s.x, s.y, s.theta, row.velocity.0, row.velocity.1] {
            push_f64(line, x);
        }
        for c in self.inputs {
            push_f64(line, (c.value)(row));
        }
        let est = row.estimates.to_array();
        for &i in &self.estimates {
            push_f64(line, est[i]);
        }
        if self.tracking {
            let r = row.step.reference;
            for x in [r.map(|r| r.x), r.map(|r| r.y), r.map(|r| r.theta)] {
                push_f64(line, x.unwrap_or(f64::NAN));
            }
            line.push_str(row.step.mode.as_str());
            line.push(',');
        }
        line.push(if row.saturated { '1' } else { '0' });
        line.push('\n');
        if self
            .max_bytes
            .is_some_and(|cap| self.bytes + line.len() as u64 > cap)
        {
            self.rows_over_cap = 1;
            return;
        }
        match self.out.write_all(line.as_bytes()) {
            Ok(()) => {
                self.rows += 1;
                self.bytes += line.len() as u64;
            }
            Err(e) => self.error = Some(e),
        }
    }

    /// The first write error, after which no row is written (the disk is full, say).
    pub fn error(&self) -> Option<&io::Error> {
        self.error.as_ref()
    }

    /// Flushes the file; returns the rows written or the first write error.
    pub fn finish(mut self) -> io::Result<u64> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.out.flush()?;
        Ok(self.rows)
    }
}

/// Appends `x` (shortest round-trip) and a comma.
fn push_f64(line: &mut String, x: f64) {
    line.push_str(zmij::Buffer::new().format(x));
    line.push(',');
}

#[cfg(test)]
mod tests {
    use super::push_f64;

    #[test]
    fn floats_round_trip() {
        for x in [
            0.0,
            -0.0,
            1.0,
            0.1,
            -2.5e-7,
            1e-300,
            6.02e23,
            123456.789,
            f64::MAX,
            f64::MIN_POSITIVE,
        ] {
            let mut s = String::new();
            push_f64(&mut s, x);
            let back: f64 = s.trim_end_matches(',').parse().unwrap();
            assert_eq!(back.to_bits(), x.to_bits(), "{s}");
        }
        let mut s = String::new();
        push_f64(&mut s, f64::NAN);
        push_f64(&mut s, 1e-17);
        push_f64(&mut s, 42.0);
        assert_eq!(s, "NaN,1e-17,42.0,");
    }
}
