//! `metrics.jsonl`: one JSON object per line, flushed per line.

use std::io::Write;
use std::path::Path;

use crate::core::{CoreError, io};

/// JSON lines, flushed per line so a crash loses at most the line being written.
pub struct Metrics {
    file: std::fs::File,
}

impl Metrics {
    pub fn create(path: &Path) -> Result<Metrics, CoreError> {
        let file = std::fs::File::create(path).map_err(io(format!("creating {}", path.display())))?;
        Ok(Metrics { file })
    }
    /// Continues an existing `metrics.jsonl` (a resumed run).
    pub fn append(path: &Path) -> Result<Metrics, CoreError> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(io(format!("opening {}", path.display())))?;
        Ok(Metrics { file })
    }
    pub fn write(&mut self, v: serde_json::Value) -> Result<(), CoreError> {
        // One write per line, so a kill leaves whole lines (a resume cuts back to the
        // checkpoint's length in any case).
        let mut line = v.to_string();
        line.push('\n');
        self.file.write_all(line.as_bytes()).map_err(io("writing metrics.jsonl"))
    }
}

/// `4m05s` / `1h07m`, for ETAs.
pub fn fmt_duration(secs: f64) -> String {
    let s = secs.max(0.0) as u64;
    if s >= 3600 { format!("{}h{:02}m", s / 3600, (s % 3600) / 60) } else { format!("{}m{:02}s", s / 60, s % 60) }
}
