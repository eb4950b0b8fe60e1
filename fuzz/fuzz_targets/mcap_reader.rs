//! The MCAP reader (`rtdrive_record::read_bytes`) on arbitrary bytes: a recording is input from
//! outside, so whatever a file holds the reader returns a recording or an error — never a panic,
//! an abort, or an allocation beyond what its length limit allows (run with
//! `-malloc_limit_mb=64`, twice `RECORD_LENGTH_LIMIT`: libFuzzer reports a larger single
//! allocation as a crash).
//!
//! On a recording it read, every message it counted is either handed out typed or counted as of
//! an unknown topic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(rec) = rtdrive_record::read_bytes(data) {
        let counted: u64 = rec.counts.values().sum();
        assert_eq!(
            rec.messages.len() as u64 + rec.unknown,
            counted,
            "messages handed out and unknown ones are those counted"
        );
    }
});
