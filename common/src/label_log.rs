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

/// Cuts a label log whose contents are `bytes` back to its last whole line (a line without its
/// newline was being written when the process died: it was never used or acknowledged) and
/// returns the length of what is whole. Nothing is written when the log ends in a newline.
pub fn cut_torn_tail(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<usize> {
    let whole = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    if whole < bytes.len() {
        tracing::warn!(path = %path.display(), "dropping a torn last line of the label log: {:?}", String::from_utf8_lossy(&bytes[whole..]));
        let f = std::fs::OpenOptions::new().write(true).open(path)?;
        f.set_len(whole as u64)?;
        f.sync_data()?;
    }
    Ok(whole)
}
