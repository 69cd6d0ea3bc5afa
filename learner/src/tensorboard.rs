//! TensorBoard event files (`runs/<name>/tb/`), written by hand: the record format is small
//! (TensorFlow's `tfrecord`: a little-endian length, its masked CRC-32C, the bytes, their
//! masked CRC-32C) and each record one `Event` protocol buffer with scalar summaries. No
//! maintained Rust crate writes them without pulling in TensorFlow's protobuf toolchain.
//!
//! Every numeric field of every `metrics.jsonl` line is a scalar tagged `<kind>/<field>`
//! (`train_episode/episode_return`, `eval/eval_return`, `update/critic_loss`, …) at the
//! line's `step`. A resumed run starts a new event file; TensorBoard reads a directory's
//! files as one run.

use std::io::Write;
use std::path::Path;

/// CRC-32C (Castagnoli), as TensorFlow's records use it.
fn crc32c(bytes: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 { 0x82f6_3b78 ^ (c >> 1) } else { c >> 1 };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    !bytes.iter().fold(!0u32, |c, &b| TABLE[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8))
}

fn masked_crc(bytes: &[u8]) -> u32 {
    let c = crc32c(bytes);
    c.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited protobuf field.
fn bytes_field(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    varint(out, ((field << 3) | 2) as u64);
    varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// `Event { wall_time = 1, step = 2, file_version = 3 | summary = 5 }`, with
/// `Summary { repeated Value value = 1 }`, `Value { tag = 1, simple_value = 2 }`.
fn event(wall_time: f64, step: i64, body: EventBody<'_>) -> Vec<u8> {
    let mut e = Vec::new();
    e.push(0x09);
    e.extend_from_slice(&wall_time.to_le_bytes());
    e.push(0x10);
    varint(&mut e, step as u64);
    match body {
        EventBody::FileVersion => bytes_field(&mut e, 3, b"brain.Event:2"),
        EventBody::Scalars(values) => {
            let mut summary = Vec::new();
            for (tag, v) in values {
                let mut value = Vec::new();
                bytes_field(&mut value, 1, tag.as_bytes());
                value.push(0x15);
                value.extend_from_slice(&v.to_le_bytes());
                bytes_field(&mut summary, 1, &value);
            }
            bytes_field(&mut e, 5, &summary);
        }
    }
    e
}

enum EventBody<'a> {
    FileVersion,
    Scalars(&'a [(String, f32)]),
}

/// One event file, appended a record at a time.
pub struct EventWriter {
    file: std::fs::File,
}

impl EventWriter {
    /// A new event file in `dir` (made if needed), named as TensorBoard looks for them.
    pub fn create(dir: &Path) -> std::io::Result<EventWriter> {
        std::fs::create_dir_all(dir)?;
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        let name = format!("events.out.tfevents.{}.reed.{}", now.as_secs(), std::process::id());
        let mut w = EventWriter { file: std::fs::File::create(dir.join(name))? };
        w.record(&event(now.as_secs_f64(), 0, EventBody::FileVersion))?;
        Ok(w)
    }

    fn record(&mut self, data: &[u8]) -> std::io::Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        let mut r = Vec::with_capacity(data.len() + 16);
        r.extend_from_slice(&len);
        r.extend_from_slice(&masked_crc(&len).to_le_bytes());
        r.extend_from_slice(data);
        r.extend_from_slice(&masked_crc(data).to_le_bytes());
        // One write per record: a kill leaves whole records (TensorBoard skips a torn last one).
        self.file.write_all(&r)
    }

    /// Scalars at `step`.
    pub fn scalars(&mut self, step: i64, values: &[(String, f32)]) -> std::io::Result<()> {
        if values.is_empty() {
            return Ok(());
        }
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        self.record(&event(now.as_secs_f64(), step, EventBody::Scalars(values)))
    }

    /// A metrics line's numbers, tagged `<kind>/<field>` at its `step` (lines without a step
    /// or a kind have no place on TensorBoard's axis).
    pub fn metrics_line(&mut self, v: &serde_json::Value) -> std::io::Result<()> {
        let (Some(kind), Some(step)) = (v["kind"].as_str(), v["step"].as_i64()) else { return Ok(()) };
        let Some(fields) = v.as_object() else { return Ok(()) };
        let values: Vec<(String, f32)> = fields
            .iter()
            .filter(|(k, _)| *k != "step" && *k != "kind")
            .filter_map(|(k, x)| x.as_f64().filter(|f| f.is_finite()).map(|f| (format!("{kind}/{k}"), f as f32)))
            .collect();
        self.scalars(step, &values)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_is_castagnolis() {
        // RFC 3720's test vector, and TensorFlow's masking of it.
        assert_eq!(crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(crc32c(&[0u8; 32]), 0x8a91_36aa);
    }

    #[test]
    fn records_frame_their_events_with_checked_lengths() {
        let dir = std::env::temp_dir().join(format!("reed-tb-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut w = EventWriter::create(&dir).unwrap();
        w.metrics_line(&serde_json::json!({"kind": "eval", "step": 1000, "eval_return": 12.5, "note": "x"})).unwrap();
        drop(w);
        let file = std::fs::read_dir(&dir).unwrap().next().unwrap().unwrap().path();
        let bytes = std::fs::read(file).unwrap();
        let mut at = 0;
        let mut events = Vec::new();
        while at < bytes.len() {
            let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
            assert_eq!(u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap()), masked_crc(&bytes[at..at + 8]));
            let data = &bytes[at + 12..at + 12 + len];
            assert_eq!(u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap()), masked_crc(data));
            events.push(data.to_vec());
            at += 16 + len;
        }
        assert_eq!(events.len(), 2);
        assert!(events[0].windows(13).any(|w| w == b"brain.Event:2"));
        assert!(events[1].windows(16).any(|w| w == b"eval/eval_return"));
        assert!(events[1].windows(4).any(|w| w == 12.5f32.to_le_bytes()));
        std::fs::remove_dir_all(&dir).ok();
    }
}
