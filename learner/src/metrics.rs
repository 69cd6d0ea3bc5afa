//! `metrics.jsonl`: one [`MetricsLine`] per line (the schema is `reed_common::runlog`'s),
//! flushed per line; the same numbers as TensorBoard scalars in `tb/` beside it
//! (`tensorboard.rs`).

use std::io::Write;
use std::path::Path;

use reed_common::runlog::MetricsLine;

use crate::error::{CoreError, io};
use crate::tensorboard::EventWriter;

/// JSON lines, flushed per line so a crash loses at most the line being written.
pub struct Metrics {
    file: std::fs::File,
    tb: EventWriter,
}

/// A new event file in `tb/` beside `path`; `fresh`: the directory's old events go first.
fn event_writer(path: &Path, fresh: bool) -> Result<EventWriter, CoreError> {
    let dir = path.parent().unwrap_or(Path::new(".")).join("tb");
    if fresh && dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(io(format!("clearing {}", dir.display())))?;
    }
    EventWriter::create(&dir).map_err(io(format!("creating TensorBoard events in {}", dir.display())))
}

impl Metrics {
    pub fn create(path: &Path) -> Result<Metrics, CoreError> {
        let file = std::fs::File::create(path).map_err(io(format!("creating {}", path.display())))?;
        // A fresh run's events start afresh, as its metrics do.
        Ok(Metrics { file, tb: event_writer(path, true)? })
    }
    /// Continues an existing `metrics.jsonl` (a resumed run).
    pub fn append(path: &Path) -> Result<Metrics, CoreError> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(io(format!("opening {}", path.display())))?;
        Ok(Metrics { file, tb: event_writer(path, false)? })
    }
    pub fn write(&mut self, line: &MetricsLine) -> Result<(), CoreError> {
        // One write per line, so a kill leaves whole lines (a resume cuts back to the
        // checkpoint's length in any case).
        let v = serde_json::to_value(line).expect("a metrics line serialises");
        let mut text = v.to_string();
        text.push('\n');
        self.file.write_all(text.as_bytes()).map_err(io("writing metrics.jsonl"))?;
        self.tb.metrics_line(&v).map_err(io("writing TensorBoard events"))
    }
}
