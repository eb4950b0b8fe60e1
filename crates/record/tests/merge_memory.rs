//! The merge streams its inputs: the heap it peaks at does not grow with the length of the run.
//! Its own test binary, so the counting allocator sees this test's allocations only.

mod common;

use common::*;
use rtdrive_record::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The system allocator, with the bytes in use and their peak counted.
struct Counting;

static IN_USE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is forwarded to `System` unchanged; the counters are only statistics.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let now = IN_USE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        IN_USE.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// A controller's and a plant's file of `cycles` cycles at 10 kHz.
fn inputs(dir: &Path, cycles: u64) -> [std::path::PathBuf; 2] {
    let (c_path, p_path) = (dir.join("controller.mcap"), dir.join("plant.mcap"));
    let options = RecorderOptions::default();
    let mut c = Recorder::create(&c_path, options.clone(), RunInfo::new("controller")).unwrap();
    let mut p = Recorder::create(&p_path, options, RunInfo::new("plant")).unwrap();
    for k in 0..cycles {
        let t = 1_000_000_000 + 100_000 * k;
        p.write(&plant_tick(k, t)).unwrap();
        for r in cycle(k, t + 20_000) {
            c.write(&r).unwrap();
        }
    }
    c.finish().unwrap();
    p.finish().unwrap();
    [c_path, p_path]
}

/// Peak heap bytes of merging `cycles` cycles (the inputs written beforehand).
fn merge_peak(name: &str, cycles: u64) -> (usize, MergeSummary) {
    let dir = temp_dir(name);
    let files = inputs(&dir, cycles);
    let before = IN_USE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let summary = merge(&files, dir.join("merged.mcap"), &RecorderOptions::default()).unwrap();
    (PEAK.load(Ordering::Relaxed) - before, summary)
}

#[test]
fn merging_ten_times_the_run_takes_no_more_memory() {
    // 20 000 cycles (2 s at 10 kHz) fit in the merge window; 200 000 (20 s) are ten windows.
    let (short, s) = merge_peak("short", 20_000);
    let (long, l) = merge_peak("long", 200_000);
    println!("merge peak heap: {short} B for 20 000 cycles, {long} B for 200 000");
    assert_eq!(s.counts["/rtdrive/plant/tick"], 20_000);
    assert_eq!(l.counts["/rtdrive/plant/tick"], 200_000);
    assert_eq!(l.counts["/rtdrive/controller/state"], 200_000);
    assert_eq!(l.out_of_order, 0);
    // Holding the long run's 800 000 messages would take ≥ 100 MB.
    assert!(
        long < short + short / 2,
        "peak heap {short} B → {long} B for ten times the run"
    );
}
