//! placeholder
pub(crate) fn keep_process_signal_dispositions() {}
