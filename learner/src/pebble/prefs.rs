//! The labelled pairs of a run, whole, for use outside it: each answered round's pairs —
//! both segments' observations, actions, `qpos` and true rewards, the labels, who gave them
//! and when — in `runs/<name>/prefs/round-NNNNN.safetensors`, and `reed-learner
//! export-prefs` joining them into one file that Python reads with nothing of this project
//! (safetensors: a JSON header, raw little-endian tensors; `examples/reward_model.py`'s
//! `read_safetensors` is one reader).
//!
//! Tensors, for N pairs of T-step segments: `obs` `[N, 2, T, obs_dim]`, `actions`
//! `[N, 2, T, act_dim]`, `qpos` `[N, 2, T, qpos_dim]`, `true_rewards` `[N, 2, T]` (f32), and
//! `labels` `[N]` (u8: 0 the first segment preferred, 1 the second, 2 equal, 3 skipped). The
//! metadata's `pairs` is a JSON list, per pair, of its `query`, `pair`, `step`, `teacher`,
//! `unix_ms`, `episodes` and `starts`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use reed_common::Label;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

use super::PendingRound;

pub const PREFS_DIR: &str = "prefs";

fn label_code(l: Label) -> u8 {
    match l {
        Label::PreferFirst => 0,
        Label::PreferSecond => 1,
        Label::Equal => 2,
        Label::Skip => 3,
    }
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// The file of round `id` in `dir`.
pub fn round_path(dir: &Path, id: u64) -> PathBuf {
    dir.join(format!("round-{id:05}.safetensors"))
}

/// Writes round `round`'s pairs with their `labels` into `dir` (made if needed): a temporary
/// file, fsynced, renamed into place.
pub fn write_round(dir: &Path, round: &PendingRound, labels: &[Label], teacher: &str) -> std::io::Result<()> {
    let n = round.pairs.len();
    let Some((a0, _)) = round.pairs.first() else { return Ok(()) };
    let t = a0.true_rewards.len();
    let (od, ad, qd) = (a0.obs.len() / t.max(1), a0.actions.len() / t.max(1), a0.qpos.len() / t.max(1));
    let (mut obs, mut act, mut qpos, mut rew) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (a, b) in &round.pairs {
        for s in [a, b] {
            obs.extend_from_slice(&s.obs);
            act.extend_from_slice(&s.actions);
            qpos.extend_from_slice(&s.qpos);
            rew.extend_from_slice(&s.true_rewards);
        }
    }
    let unix_ms =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64);
    let pairs: Vec<serde_json::Value> = round
        .pairs
        .iter()
        .enumerate()
        .map(|(i, (a, b))| {
            serde_json::json!({
                "query": round.id, "pair": i, "step": round.step, "teacher": teacher, "unix_ms": unix_ms,
                "episodes": [a.episode, b.episode], "starts": [a.start, b.start],
            })
        })
        .collect();
    let codes: Vec<u8> = labels.iter().map(|&l| label_code(l)).collect();
    let bytes = [f32_bytes(&obs), f32_bytes(&act), f32_bytes(&qpos), f32_bytes(&rew)];
    let shapes = [vec![n, 2, t, od], vec![n, 2, t, ad], vec![n, 2, t, qd], vec![n, 2, t]];
    let names = ["obs", "actions", "qpos", "true_rewards"];
    let mut views: Vec<(String, TensorView)> = names
        .iter()
        .zip(shapes.iter().zip(&bytes))
        .map(|(name, (shape, b))| {
            (name.to_string(), TensorView::new(Dtype::F32, shape.clone(), b).expect("sizes agree"))
        })
        .collect();
    views.push(("labels".into(), TensorView::new(Dtype::U8, vec![n], &codes).expect("sizes agree")));
    let meta = HashMap::from([("pairs".to_string(), serde_json::Value::from(pairs).to_string())]);
    let file = safetensors::serialize(views, Some(meta)).map_err(std::io::Error::other)?;
    std::fs::create_dir_all(dir)?;
    let (tmp, path) = (dir.join(".round.tmp"), round_path(dir, round.id));
    {
        let mut f = std::fs::File::create(&tmp)?;
        std::io::Write::write_all(&mut f, &file)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, &path)?;
    crate::run_dir::sync(dir)
}

/// Why a preferences file (a round's, or an export) could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum PrefsError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: {source} (a run that learned its reward from preferences has one)", dir.display())]
    NoRounds { dir: PathBuf, source: std::io::Error },
    #[error("{}: {source}", path.display())]
    Format { path: PathBuf, source: safetensors::SafeTensorError },
    /// Read whole, but not what a preferences file holds: what is wrong with it.
    #[error("{}: {what}", path.display())]
    Content { path: PathBuf, what: String },
}

fn io_at(path: &Path) -> impl FnOnce(std::io::Error) -> PrefsError + '_ {
    move |source| PrefsError::Io { path: path.to_path_buf(), source }
}
fn format_at(path: &Path) -> impl FnOnce(safetensors::SafeTensorError) -> PrefsError + '_ {
    move |source| PrefsError::Format { path: path.to_path_buf(), source }
}
fn content(path: &Path, what: impl Into<String>) -> PrefsError {
    PrefsError::Content { path: path.to_path_buf(), what: what.into() }
}

/// Joins every round of `run_dir/prefs/` into one file at `out`; returns the pairs written.
pub fn export(run_dir: &Path, out: &Path) -> Result<usize, PrefsError> {
    let dir = run_dir.join(PREFS_DIR);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map_err(|source| PrefsError::NoRounds { dir: dir.clone(), source })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("round-")))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(content(&dir, "no labelled rounds"));
    }
    let names = ["obs", "actions", "qpos", "true_rewards", "labels"];
    let mut joined: Vec<Vec<u8>> = vec![Vec::new(); names.len()];
    let mut shapes: Vec<Vec<usize>> = Vec::new();
    let mut pairs: Vec<serde_json::Value> = Vec::new();
    for f in &files {
        let bytes = std::fs::read(f).map_err(io_at(f))?;
        let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(format_at(f))?;
        let st = SafeTensors::deserialize(&bytes).map_err(format_at(f))?;
        for (k, name) in names.iter().enumerate() {
            let t = st.tensor(name).map_err(format_at(f))?;
            match shapes.get_mut(k) {
                None => shapes.push(t.shape().to_vec()),
                Some(s) if s[1..] == t.shape()[1..] => s[0] += t.shape()[0],
                Some(s) => return Err(content(f, format!("{name} is {:?}, earlier rounds' {s:?}", t.shape()))),
            }
            joined[k].extend_from_slice(t.data());
        }
        let p = meta.metadata().as_ref().and_then(|m| m.get("pairs")).ok_or_else(|| content(f, "no pairs metadata"))?;
        match serde_json::from_str::<serde_json::Value>(p) {
            Ok(serde_json::Value::Array(a)) => pairs.extend(a),
            _ => return Err(content(f, "unreadable pairs metadata")),
        }
    }
    let views: Vec<(String, TensorView)> = names
        .iter()
        .enumerate()
        .map(|(k, name)| {
            let dtype = if *name == "labels" { Dtype::U8 } else { Dtype::F32 };
            (name.to_string(), TensorView::new(dtype, shapes[k].clone(), &joined[k]).expect("sizes agree"))
        })
        .collect();
    let n = pairs.len();
    let meta = HashMap::from([
        ("pairs".to_string(), serde_json::Value::from(pairs).to_string()),
        ("format".to_string(), "reed preferences".to_string()),
    ]);
    let file = safetensors::serialize(views, Some(meta)).map_err(format_at(out))?;
    std::fs::write(out, file).map_err(io_at(out))?;
    Ok(n)
}

/// The labelled pairs of an exported file as preferences for a run of `obs_dim`, `act_dim`
/// and `segment`-step segments (skipped pairs left out); how many pairs the file held.
pub fn import(
    path: &Path,
    obs_dim: usize,
    act_dim: usize,
    segment: usize,
) -> Result<(Vec<crate::reward::Preference>, usize), PrefsError> {
    let bytes = std::fs::read(path).map_err(io_at(path))?;
    let st = SafeTensors::deserialize(&bytes).map_err(format_at(path))?;
    let tensor = |name: &str, dtype: Dtype, width: Option<usize>| -> Result<(Vec<usize>, &[u8]), PrefsError> {
        let t = st.tensor(name).map_err(format_at(path))?;
        let shape = t.shape().to_vec();
        let want_rank = if width.is_some() { 4 } else { 1 };
        if t.dtype() != dtype || shape.len() != want_rank || width.is_some_and(|w| shape[1..] != [2, segment, w]) {
            let what = format!(
                "`{name}` is {:?} {shape:?}; this run takes [N, 2, {segment}, {}] ({segment}-step segments)",
                t.dtype(),
                width.unwrap_or(0)
            );
            return Err(content(path, what));
        }
        Ok((shape, t.data()))
    };
    let (obs_shape, obs) = tensor("obs", Dtype::F32, Some(obs_dim))?;
    let (act_shape, act) = tensor("actions", Dtype::F32, Some(act_dim))?;
    let (label_shape, labels) = tensor("labels", Dtype::U8, None)?;
    let n = obs_shape[0];
    if act_shape[0] != n || label_shape[0] != n {
        return Err(content(
            path,
            format!("{n} observation pairs, {} action pairs, {} labels", act_shape[0], label_shape[0]),
        ));
    }
    let floats =
        |b: &[u8]| -> Vec<f32> { b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect() };
    let (obs, act) = (floats(obs), floats(act));
    if let Some(x) = obs.iter().chain(&act).find(|x| !x.is_finite()) {
        return Err(content(path, format!("holds {x}: every value must be finite")));
    }
    let (os, as_) = (segment * obs_dim, segment * act_dim);
    let mut out = Vec::new();
    for i in 0..n {
        let label = match labels[i] {
            0 => Label::PreferFirst,
            1 => Label::PreferSecond,
            2 => Label::Equal,
            3 => continue,
            other => return Err(content(path, format!("pair {i} has label {other} (0 to 3)"))),
        };
        let o = |k: usize| obs[(2 * i + k) * os..][..os].to_vec();
        let a = |k: usize| act[(2 * i + k) * as_..][..as_].to_vec();
        out.push(crate::reward::Preference { obs: [o(0), o(1)], act: [a(0), a(1)], label });
    }
    Ok((out, n))
}
