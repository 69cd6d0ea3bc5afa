//! Appending to a label log (the learner's `labels.log`, the human teacher's `labels.jsonl`):
//! labels are acknowledged or used only after they are on disk, and a failed write must not
//! leave half a record for the next one to be glued onto.

use std::io::Write;

/// Appends `record` (whole lines) to `log` and fsyncs it. On any error the file is cut back to
/// its length before the call, so it ends in whole records whatever happened, and the error is
/// returned: the caller must not use or acknowledge the record.
pub fn append_durably(log: &mut std::fs::File, record: &[u8]) -> std::io::Result<()> {
    let before = log.metadata()?.len();
    let written = log.write_all(record).and_then(|_| log.sync_data());
    if let Err(e) = written {
        // (A best effort: if even this fails, the next open cuts a torn tail.)
        if log.set_len(before).is_ok() {
            let _ = log.sync_data();
        }
        return Err(e);
    }
    Ok(())
}
