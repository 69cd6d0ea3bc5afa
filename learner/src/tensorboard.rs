//! TensorBoard event files (`runs/<name>/tb/`), written by hand: the record format is small
//! (TensorFlow's `tfrecord`: a little-endian length, its masked CRC-32C, the bytes, their
//! masked CRC-32C) and each record one `Event` protocol buffer with scalar summaries. No
//! maintained Rust crate writes them without pulling in TensorFlow's protobuf toolchain.
//!
//! Every numeric field of every `metrics.jsonl` line is a scalar tagged `<kind>/<field>`
//! (`train_episode/episode_return`, `eval/eval_return`, `update/critic_loss`, …) at the
//! line's `step`. A resumed run starts a new event file; TensorBoard reads a directory's
//! files as one run.
//!
//! Beside the scalars: the run's config as a text summary (tag `config`, for the text
//! plugin) and as hyperparameters (the HParams plugin's `_hparams_/session_start_info`, its
//! `plugin_data` an `HParamsPluginData` message), both at step 0; and `update/*`, the means
//! of SAC's per-update numbers over each window between `train_episode` lines
//! (`metrics.rs`).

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

fn double_field(out: &mut Vec<u8>, field: u32, v: f64) {
    varint(out, ((field << 3) | 1) as u64);
    out.extend_from_slice(&v.to_le_bytes());
}

fn varint_field(out: &mut Vec<u8>, field: u32, v: u64) {
    varint(out, (field << 3) as u64);
    varint(out, v);
}

/// TensorFlow's `DataType` values the summaries below use.
const DT_FLOAT: u64 = 1;
const DT_STRING: u64 = 7;

/// `Summary.Value { tag = 1, metadata = 9, tensor = 8 }` for a plugin's summary:
/// `SummaryMetadata { plugin_data = 1 { plugin_name = 1, content = 2 } }` and the tensor
/// (`TensorProto`, already encoded).
fn plugin_value(tag: &str, plugin: &str, content: &[u8], tensor: &[u8]) -> Vec<u8> {
    let mut plugin_data = Vec::new();
    bytes_field(&mut plugin_data, 1, plugin.as_bytes());
    if !content.is_empty() {
        bytes_field(&mut plugin_data, 2, content);
    }
    let mut metadata = Vec::new();
    bytes_field(&mut metadata, 1, &plugin_data);
    let mut value = Vec::new();
    bytes_field(&mut value, 1, tag.as_bytes());
    bytes_field(&mut value, 9, &metadata);
    bytes_field(&mut value, 8, tensor);
    value
}

/// A scalar string tensor: `TensorProto { dtype = 1: DT_STRING, tensor_shape = 2: {},
/// string_val = 8 }`.
fn string_tensor(text: &str) -> Vec<u8> {
    let mut t = Vec::new();
    varint_field(&mut t, 1, DT_STRING);
    bytes_field(&mut t, 2, &[]);
    bytes_field(&mut t, 8, text.as_bytes());
    t
}

/// The HParams plugin's empty tensor (its `metadata.NULL_TENSOR`): a float tensor of shape
/// `[0]` (`TensorShapeProto { dim = 2: { size = 1: 0 } }`).
fn null_tensor() -> Vec<u8> {
    let mut shape = Vec::new();
    bytes_field(&mut shape, 2, &[]);
    let mut t = Vec::new();
    varint_field(&mut t, 1, DT_FLOAT);
    bytes_field(&mut t, 2, &shape);
    t
}

/// A hyperparameter's value, as the HParams plugin holds one (`google.protobuf.Value`).
#[derive(Debug, Clone, PartialEq)]
pub enum HParam {
    Number(f64),
    Text(String),
    Bool(bool),
}

/// `HParamsPluginData { version = 1: 0, session_start_info = 3: SessionStartInfo {
/// hparams = 1: map<string, Value>, start_time_secs = 5 } }`, with `Value { number_value = 2
/// | string_value = 3 | bool_value = 4 }`. No `group_name`: each run is its own group.
fn session_start_info(hparams: &[(String, HParam)], start_time_secs: f64) -> Vec<u8> {
    let mut info = Vec::new();
    for (name, v) in hparams {
        let mut value = Vec::new();
        match v {
            HParam::Number(x) => double_field(&mut value, 2, *x),
            HParam::Text(t) => bytes_field(&mut value, 3, t.as_bytes()),
            HParam::Bool(b) => varint_field(&mut value, 4, *b as u64),
        }
        let mut entry = Vec::new();
        bytes_field(&mut entry, 1, name.as_bytes());
        bytes_field(&mut entry, 2, &value);
        bytes_field(&mut info, 1, &entry);
    }
    double_field(&mut info, 5, start_time_secs);
    let mut data = Vec::new();
    bytes_field(&mut data, 3, &info);
    data
}

/// The tag the HParams plugin reads a run's hyperparameters from.
pub const HPARAMS_TAG: &str = "_hparams_/session_start_info";

/// A TOML config's values as flat hyperparameters: `sac.lr`, `pebble.teacher`, … (numbers,
/// strings and booleans; an array as its TOML text; tables recursed into), sorted by name.
pub fn flatten_toml(text: &str) -> Result<Vec<(String, HParam)>, toml::de::Error> {
    fn walk(prefix: &str, t: &toml::Table, out: &mut Vec<(String, HParam)>) {
        for (k, v) in t {
            let name = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
            match v {
                toml::Value::Table(t) => walk(&name, t, out),
                toml::Value::Integer(i) => out.push((name, HParam::Number(*i as f64))),
                toml::Value::Float(f) => out.push((name, HParam::Number(*f))),
                toml::Value::Boolean(b) => out.push((name, HParam::Bool(*b))),
                toml::Value::String(s) => out.push((name, HParam::Text(s.clone()))),
                toml::Value::Datetime(d) => out.push((name, HParam::Text(d.to_string()))),
                toml::Value::Array(a) => out.push((name, HParam::Text(toml::Value::Array(a.clone()).to_string()))),
            }
        }
    }
    let table: toml::Table = text.parse()?;
    let mut out = Vec::new();
    walk("", &table, &mut out);
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(out)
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
        EventBody::Value(value) => {
            let mut summary = Vec::new();
            bytes_field(&mut summary, 1, value);
            bytes_field(&mut e, 5, &summary);
        }
    }
    e
}

enum EventBody<'a> {
    FileVersion,
    Scalars(&'a [(String, f32)]),
    /// One encoded `Summary.Value`.
    Value(&'a [u8]),
}

fn now() -> std::time::Duration {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default()
}

/// One event file, appended a record at a time.
pub struct EventWriter {
    file: std::fs::File,
}

impl EventWriter {
    /// A new event file in `dir` (made if needed), named as TensorBoard looks for them.
    pub fn create(dir: &Path) -> std::io::Result<EventWriter> {
        std::fs::create_dir_all(dir)?;
        let t = now();
        let name = format!("events.out.tfevents.{}.reed.{}", t.as_secs(), std::process::id());
        let mut w = EventWriter { file: std::fs::File::create(dir.join(name))? };
        w.record(&event(t.as_secs_f64(), 0, EventBody::FileVersion))?;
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
        self.record(&event(now().as_secs_f64(), step, EventBody::Scalars(values)))
    }

    /// Text at `step` for the text plugin (which renders it as markdown).
    pub fn text(&mut self, step: i64, tag: &str, markdown: &str) -> std::io::Result<()> {
        // `TextPluginData { version = 0 }` encodes to nothing.
        let value = plugin_value(tag, "text", &[], &string_tensor(markdown));
        self.record(&event(now().as_secs_f64(), step, EventBody::Value(&value)))
    }

    /// The run's hyperparameters, for the HParams plugin (at step 0).
    pub fn hparams(&mut self, hparams: &[(String, HParam)]) -> std::io::Result<()> {
        let t = now().as_secs_f64();
        let value = plugin_value(HPARAMS_TAG, "hparams", &session_start_info(hparams, t), &null_tensor());
        self.record(&event(t, 0, EventBody::Value(&value)))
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

    #[test]
    fn a_config_flattens_to_dotted_hyperparameters() {
        let text = "name = \"x\"\nseed = 3\n[sac]\nlr = 0.0003\n[pebble]\nbpref_eps_squared = true\n[transport]\nlisten = [\"a\"]\n[ppo]\n";
        let h = flatten_toml(text).unwrap();
        assert_eq!(
            h,
            vec![
                ("name".to_string(), HParam::Text("x".into())),
                ("pebble.bpref_eps_squared".to_string(), HParam::Bool(true)),
                ("sac.lr".to_string(), HParam::Number(0.0003)),
                ("seed".to_string(), HParam::Number(3.0)),
                ("transport.listen".to_string(), HParam::Text("[\"a\"]".into())),
            ]
        );
        assert!(flatten_toml("not = = toml").is_err());
    }

    #[test]
    fn the_config_goes_in_as_text_and_hyperparameters() {
        let dir = std::env::temp_dir().join(format!("reed-tb-hp-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut w = EventWriter::create(&dir).unwrap();
        w.text(0, "config", "```toml\nseed = 3\n```").unwrap();
        w.hparams(&[("sac.lr".into(), HParam::Number(0.5))]).unwrap();
        drop(w);
        let file = std::fs::read_dir(&dir).unwrap().next().unwrap().unwrap().path();
        let bytes = std::fs::read(file).unwrap();
        let has = |s: &[u8]| bytes.windows(s.len()).any(|w| w == s);
        assert!(has(b"config") && has(b"text") && has(b"seed = 3"));
        assert!(has(HPARAMS_TAG.as_bytes()) && has(b"hparams") && has(b"sac.lr"));
        // The number as a protobuf double (`Value.number_value`, field 2, fixed64).
        let mut number = vec![0x11];
        number.extend_from_slice(&0.5f64.to_le_bytes());
        assert!(has(&number));
        std::fs::remove_dir_all(&dir).ok();
    }
}
