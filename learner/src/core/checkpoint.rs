//! Checkpoints: a run's whole learner state in `runs/NAME/checkpoint/`, written whole or not
//! at all, and a resume from it.
//!
//! Each component saves and restores its own tensors through [`Saveable`]
//! (`crate::saveable`), under names that are those of every earlier checkpoint, so older run
//! directories still resume. What is not a tensor — counters,
//! RNGs, the replay buffer, the preference dataset, the open query — is the core's
//! [`CoreState`], bincode in `state.bin`.
//!
//! (A child of the core, so it reads the core's private state without the core opening its
//! fields to the crate.)

use std::path::{Path, PathBuf};

use reed_common::Label;
use reed_common::config::RunConfig;
use reed_common::runlog::{MetricsLine, files};
use tch::Tensor;

use reed_envs::TaskSizes;

use super::feedback::RoundState;
use super::{Agent, LearnerCore, RunState};
use crate::error::{CoreError, ckpt_err, io};
use crate::pebble::Labelled;
use crate::run_dir::{self, RunLock};

use crate::saveable::{Saveable, StateError};

fn file_len(path: &Path) -> u64 {
    std::fs::metadata(path).map_or(0, |m| m.len())
}

/// Cuts `path` back to `len` bytes (if it is longer).
fn truncate(path: &Path, len: u64) -> Result<(), CoreError> {
    if file_len(path) > len {
        let f =
            std::fs::OpenOptions::new().write(true).open(path).map_err(io(format!("opening {}", path.display())))?;
        f.set_len(len).map_err(io(format!("truncating {}", path.display())))?;
    }
    Ok(())
}

/// Whether a resume takes a checkpoint that has no MANIFEST to verify it by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Unverified {
    #[default]
    Refuse,
    /// `--accept-unverified`: taken as it is, with a warning.
    Accept,
}

/// A checkpoint directory being written: removed if the writing stops before it is renamed
/// into place (its files would fill a disk that is full already).
struct Unfinished<'a>(Option<&'a Path>);

impl Drop for Unfinished<'_> {
    fn drop(&mut self) {
        if let Some(dir) = self.0 {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

/// Writes `named` tensors to `path` in libtorch's format. Made in memory, written by Rust:
/// libtorch's own file writer throws from a destructor when the disk fills, and the process
/// aborts (the turn-3 audit's T8); here a full disk is an error that names the file.
pub(crate) fn write_tensors(named: &[(&str, &Tensor)], path: &Path) -> Result<(), CoreError> {
    let bytes = SharedBytes::default();
    Tensor::save_multi_to_stream(named, bytes.clone()).map_err(|e| ckpt_err(path, e))?;
    std::fs::write(path, bytes.take()).map_err(io(format!("writing {}", path.display())))
}

/// A byte buffer libtorch's stream writer can own (it takes a `'static` writer) and the
/// checkpoint can take back.
#[derive(Clone, Default)]
struct SharedBytes(std::sync::Arc<std::sync::Mutex<Vec<u8>>>);

impl SharedBytes {
    fn take(&self) -> Vec<u8> {
        std::mem::take(&mut self.0.lock().expect("no panics writing a checkpoint"))
    }
}

impl std::io::Write for SharedBytes {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().expect("no panics writing a checkpoint").extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// A round's labels as `labels.log` holds them, and who gave them.
type LoggedRound = (Vec<Label>, Option<String>);

/// The open round `id`'s labels in `labels.log`, if all its `pairs` are there; when only some
/// are (a crash between two labels, a torn line), their lines are cut off the log's end and
/// `None` is returned: the round is asked again whole, and `labels.log` never holds a pair
/// twice. Its lines are the log's last: any other line after the first of them leaves the log
/// as it is, with a warning. The bytes are read loudly (a missing log holds nothing); lines
/// that do not parse (a corrupted byte) are skipped by `logged_labels` and asked again.
fn logged_round(path: &Path, id: u64, pairs: usize) -> Result<Option<LoggedRound>, CoreError> {
    let bytes = match std::fs::read(path) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io(format!("reading {}", path.display()))(e)),
    };
    if let Some(whole) = crate::pebble::logged_labels(&String::from_utf8_lossy(&bytes), id, pairs) {
        return Ok(Some(whole));
    }
    let of_round = |line: &[u8]| {
        reed_common::runlog::parse_labels(&String::from_utf8_lossy(line)).0.first().map(|l| l.query == id)
    };
    let mut offset = 0;
    let mut first = None;
    for line in bytes.split_inclusive(|&b| b == b'\n') {
        match (first, of_round(line)) {
            (None, Some(true)) => first = Some(offset),
            (Some(_), Some(false)) => {
                tracing::warn!(
                    "{}: the open round's labels are not the log's last lines: left as they are",
                    path.display()
                );
                return Ok(None);
            }
            _ => {}
        }
        offset += line.len();
    }
    if let Some(at) = first {
        let n = bytes[at..].split(|&b| b == b'\n').filter(|l| !l.is_empty()).count();
        tracing::warn!(
            query = id,
            "{}: {n} of the open round's {pairs} labels on disk: asked again whole",
            path.display()
        );
        truncate(path, at as u64)?;
    }
    Ok(None)
}

/// Everything of a [`LearnerCore`] that is not a tensor, as it goes into `state.bin`. The
/// replay buffer is borrowed when written (the largest thing a run holds: no second copy of
/// it for a checkpoint, which a replay sized to the memory could not afford) and owned when
/// read.
#[derive(serde::Serialize, serde::Deserialize)]
pub(super) struct CoreState<'a> {
    config: String,
    /// (bincode writes a struct's fields in order with no framing, so this nested value is
    /// the same bytes as the flat fields of the checkpoints before it: older ones resume.)
    run: std::borrow::Cow<'a, RunState>,
    pebble: Option<PebbleState<'a>>,
    /// PPO's observation statistics (the open round's rollout is not kept: a resumed run
    /// starts a fresh round).
    ppo_obs_norm: Option<crate::ppo::ObsNormalizer>,
    /// `metrics.jsonl` and `labels.log` lengths when the checkpoint was written: what came
    /// after is the future a resume makes again.
    #[serde(default)]
    log_lens: Option<(u64, u64)>,
}

/// REED's task in flight beside SAC (`reed::ahead`), which a resumed run begins again: a file
/// of its own beside `state.bin` (whose bytes stay those older checkpoints have), written
/// only while a task is in flight.
const SPR_AHEAD: &str = "spr_ahead.json";

#[derive(serde::Serialize, serde::Deserialize)]
struct PebbleState<'a> {
    /// The dataset, rounds and labels answered (in that order, as before: the same bytes).
    labels: std::borrow::Cow<'a, Labelled>,
    round: std::borrow::Cow<'a, RoundState>,
}

impl LearnerCore {
    /// Writes `out_dir/checkpoint/` — every network and optimiser state (`models.pt`), the
    /// replay buffer, the preference dataset, the open query and every counter and RNG
    /// (`state.bin`), and last a `MANIFEST` of their SHA-256s read back from disk — through a
    /// temporary directory renamed into place. Files and directories are fsynced before each
    /// rename and the previous checkpoint (`checkpoint.old/`) is deleted only once the new one
    /// is durable, so a crash or a power loss leaves one whole checkpoint, and a flipped bit
    /// is caught on resume.
    pub fn checkpoint(&self, out_dir: &Path) -> Result<(), CoreError> {
        let dir = out_dir.join(files::CHECKPOINT);
        let tmp = out_dir.join("checkpoint.tmp");
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(&tmp).map_err(io(format!("creating {}", tmp.display())))?;
        // A checkpoint that fails half-way (a full disk) takes its files with it.
        let mut unfinished = Unfinished(Some(&tmp));
        // Each component names its own tensors.
        let mut tensors = match &self.agent {
            Agent::Sac(sac) => sac.save(),
            Agent::Ppo(p) => p.ppo.save(),
        };
        let pebble = self.pebble.as_ref().map(|p| {
            tensors.extend(p.ens.save());
            if let Some(r) = &p.reed {
                tensors.extend(r.save());
            }
            PebbleState {
                labels: std::borrow::Cow::Borrowed(&p.feedback.labels),
                round: std::borrow::Cow::Borrowed(&p.round),
            }
        });
        // A diverged network is never written over the last good checkpoint.
        if let Some((name, _)) = tensors.iter().find(|(_, t)| t.isfinite().all().int64_value(&[]) == 0) {
            return Err(self.diverged("checkpointing", format!("parameter `{name}` holds a value that is not finite")));
        }
        let named: Vec<(&str, &Tensor)> = tensors.iter().map(|(n, t)| (n.as_str(), t)).collect();
        let models = tmp.join("models.pt");
        write_tensors(&named, &models)?;
        run_dir::sync(&models).map_err(io("syncing models.pt"))?;
        let state = CoreState {
            config: self.cfg.to_toml(),
            run: std::borrow::Cow::Borrowed(&self.state),
            pebble,
            ppo_obs_norm: match &self.agent {
                Agent::Sac(_) => None,
                Agent::Ppo(p) => Some(p.ppo.obs_norm.clone()),
            },
            log_lens: Some((file_len(&out_dir.join(files::METRICS)), file_len(&out_dir.join(files::LABELS)))),
        };
        let path = tmp.join("state.bin");
        let mut f =
            std::io::BufWriter::new(std::fs::File::create(&path).map_err(io(format!("creating {}", path.display())))?);
        bincode::serde::encode_into_std_write(&state, &mut f, bincode::config::standard())
            .map_err(|e| ckpt_err(&path, e))?;
        let f = f.into_inner().map_err(|e| ckpt_err(&path, e))?;
        f.sync_all().map_err(io("syncing state.bin"))?;
        let mut listed = vec!["models.pt", "state.bin"];
        if let Some(ahead) = self.pebble.as_ref().and_then(|p| p.reed.as_ref()).and_then(|r| r.ahead_state()) {
            let path = tmp.join(SPR_AHEAD);
            let json = serde_json::to_vec(&ahead).expect("plain numbers");
            std::fs::write(&path, json).map_err(io(format!("writing {}", path.display())))?;
            run_dir::sync(&path).map_err(io(format!("syncing {SPR_AHEAD}")))?;
            listed.push(SPR_AHEAD);
        }
        run_dir::write_manifest(&tmp, &listed).map_err(io("writing the checkpoint's MANIFEST"))?;
        run_dir::sync(&tmp).map_err(io("syncing checkpoint.tmp/"))?;
        let old = out_dir.join(files::CHECKPOINT_OLD);
        let _ = std::fs::remove_dir_all(&old);
        let sync_out = || run_dir::sync(out_dir).map_err(io(format!("syncing {}", out_dir.display())));
        if dir.exists() {
            std::fs::rename(&dir, &old).map_err(io("moving the previous checkpoint aside"))?;
            sync_out()?;
        }
        std::fs::rename(&tmp, &dir).map_err(io("putting the checkpoint in place"))?;
        unfinished.0 = None;
        sync_out()?;
        let _ = std::fs::remove_dir_all(&old);
        self.checkpointed.set(Some(self.state.step));
        Ok(())
    }

    /// The core as `out_dir/checkpoint/` left it (or `checkpoint.old/`, if a crash came
    /// between the two renames of [`LearnerCore::checkpoint`]). Metrics continue in
    /// `metrics.jsonl`, cut back to where the checkpoint was (what came after is made again),
    /// and labels in `labels.log`: if it holds the open query's labels (the process died
    /// between writing them and the next checkpoint), they are used from disk, not asked
    /// again.
    pub fn resume(
        cfg: &RunConfig,
        dims: TaskSizes,
        out_dir: &Path,
        unverified: Unverified,
    ) -> Result<LearnerCore, CoreError> {
        Self::resume_with(cfg, dims, out_dir, false, unverified)
    }

    /// [`LearnerCore::resume`] for a run whose teacher answers the same way again (scripted,
    /// in-process): `labels.log` is cut back to the checkpoint too, so the rounds begun
    /// after it are asked afresh and no query id appears twice.
    pub fn resume_discarding_later_labels(
        cfg: &RunConfig,
        dims: TaskSizes,
        out_dir: &Path,
        unverified: Unverified,
    ) -> Result<LearnerCore, CoreError> {
        Self::resume_with(cfg, dims, out_dir, true, unverified)
    }

    fn resume_with(
        cfg: &RunConfig,
        dims: TaskSizes,
        out_dir: &Path,
        cut_labels: bool,
        unverified: Unverified,
    ) -> Result<LearnerCore, CoreError> {
        let lock = RunLock::acquire(out_dir)?;
        let dir = Self::whole_checkpoint(out_dir, unverified)?;
        let path = dir.join("state.bin");
        let state = read_state(&path, cfg, dims)?;
        if let Some((metrics, labels)) = state.log_lens {
            truncate(&out_dir.join(files::METRICS), metrics)?;
            if cut_labels {
                truncate(&out_dir.join(files::LABELS), labels)?;
            }
        }
        let mut core = LearnerCore::build(cfg, dims, out_dir, lock, true)?;
        let models = dir.join("models.pt");
        let all = Tensor::load_multi(&models).map_err(|e| ckpt_err(&models, e))?;
        let e = |r: Result<(), StateError>| r.map_err(|e| ckpt_err(&models, e));
        match &mut core.agent {
            Agent::Sac(sac) => {
                if state.run.reset_at.is_some() {
                    // The critic was reset once; its optimiser is the one made then.
                    sac.reset_critic();
                }
                e(sac.restore(&all))?;
            }
            Agent::Ppo(p) => {
                e(p.ppo.restore(&all))?;
                p.ppo.obs_norm = state.ppo_obs_norm.ok_or_else(|| ckpt_err(&path, "no PPO observation statistics"))?;
            }
        }
        core.state = state.run.into_owned();
        core.checkpointed.set(Some(core.state.step));
        // The checkpoint's open episodes cannot go on: their steps after it went with the
        // process, and no stream continues (reed-local begins a fresh episode on a stream of
        // its own; the learner service numbers its actors' streams from 0 again, so a new
        // actor's steps would land on an old open episode). Their rows stay for SAC; their
        // partial returns (`episode_returns`, kept in the format) are not taken back.
        core.state.replay.abandon_all_open();
        core.state.episode_returns.clear();
        match (core.pebble.as_mut(), state.pebble) {
            (Some(p), Some(ps)) => restore_feedback(p, ps, &all, dims, &path, &models)?,
            (None, None) => {}
            _ => return Err(ckpt_err(&path, "PEBBLE state and config disagree")),
        }
        let ahead_path = dir.join(SPR_AHEAD);
        let ahead = match std::fs::read(&ahead_path) {
            Ok(bytes) => Some(
                serde_json::from_slice::<crate::reed::ahead::AheadState>(&bytes)
                    .map_err(|e| ckpt_err(&ahead_path, e))?,
            ),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(io(format!("reading {}", ahead_path.display()))(e)),
        };
        if let Some(ahead) = ahead {
            let reed = core.pebble.as_mut().and_then(|p| p.reed.as_mut()).filter(|r| r.cfg.ahead);
            let Some(reed) = reed else {
                return Err(ckpt_err(
                    &ahead_path,
                    "a REED task in flight beside SAC, in a run whose config trains it in line",
                ));
            };
            reed.resume_ahead(ahead, &core.state.replay).map_err(|e| ckpt_err(&ahead_path, e))?;
        }
        // Labels on disk for the open query are used as they are, when they are all there.
        let mut from_log = 0;
        if let Some((id, pairs)) =
            core.pebble.as_ref().and_then(|p| p.round.pending.as_ref()).map(|r| (r.id, r.pairs.len()))
        {
            // (Only here, with the checkpoint restored, is the log changed.)
            if let Some((labels, teacher)) = logged_round(&out_dir.join(files::LABELS), id, pairs)? {
                core.apply_answer(id, &labels, teacher.as_deref().unwrap_or("unknown"), false)?;
                from_log = pairs;
            }
        }
        let step = core.state.step;
        let labels = core.labels().map(|l| l.0);
        core.metrics.write(&MetricsLine::Resume {
            step,
            labels,
            labels_from_log: from_log,
            checkpoint: dir.file_name().map(|n| n.to_string_lossy().into_owned()),
        })?;
        tracing::info!(step, labels = ?labels, "resumed from {}", dir.display());
        Ok(core)
    }

    /// The checkpoint to resume from: `checkpoint/`, else `checkpoint.old/` (a crash between
    /// the renames, or a `checkpoint/` that fails its manifest). One without a manifest
    /// (written before checkpoints had one, or with it deleted) is refused, unless told
    /// [`Unverified::Accept`]: a deleted MANIFEST would otherwise turn every check off.
    fn whole_checkpoint(out_dir: &Path, unverified: Unverified) -> Result<PathBuf, CoreError> {
        let mut refused = Vec::new();
        for dir in [files::CHECKPOINT, files::CHECKPOINT_OLD].map(|d| out_dir.join(d)) {
            if !dir.join("state.bin").exists() {
                continue;
            }
            match run_dir::verify_manifest(&dir) {
                Ok(run_dir::Manifest::Verified) => return Ok(dir),
                Ok(run_dir::Manifest::Absent) if unverified == Unverified::Accept => {
                    tracing::warn!("{} has no MANIFEST: resumed unverified (--accept-unverified)", dir.display());
                    return Ok(dir);
                }
                Ok(run_dir::Manifest::Absent) => {
                    tracing::warn!("{}: no MANIFEST; trying the previous checkpoint", dir.display());
                    refused.push(format!(
                        "{}: no MANIFEST, so nothing in it can be verified (a checkpoint of a reed before \
                         manifests, or its MANIFEST deleted); `--accept-unverified` resumes from it anyway",
                        dir.display()
                    ));
                }
                Err(e) => {
                    tracing::warn!("{}: {e}; trying the previous checkpoint", dir.display());
                    refused.push(format!("{}: {e}", dir.display()));
                }
            }
        }
        if refused.is_empty() {
            let path = out_dir.join(files::CHECKPOINT);
            return Err(ckpt_err(&path, "no checkpoint here (is there a run to resume?)"));
        }
        Err(ckpt_err(out_dir, format!("no checkpoint passes its manifest: {}", refused.join("; "))))
    }
}

/// `state.bin` decoded as it is read, after a check that its replay buffer fits the memory;
/// refused with trailing bytes, a replay buffer that contradicts itself, or another config's.
fn read_state(path: &Path, cfg: &RunConfig, dims: TaskSizes) -> Result<CoreState<'static>, CoreError> {
    let file = std::fs::File::open(path)
        .map_err(io(format!("reading {} (is there a checkpoint to resume?)", path.display())))?;
    // The replay buffer is most of the file: checked against the memory before it is
    // decoded (from the file as it is read, not from a copy of its bytes).
    let len = file.metadata().map_err(io(format!("reading {}", path.display())))?.len();
    let capacity = cfg.replay_rows();
    let need = len.max(crate::core::replay_bytes(capacity, dims));
    if let Some(have) = crate::core::available_memory()
        && need > have
    {
        return Err(ckpt_err(
            path,
            format!(
                "resuming needs {:.1} GB; this machine has {:.1} GB available",
                need as f64 / 1e9,
                have as f64 / 1e9
            ),
        ));
    }
    let mut reader = std::io::BufReader::new(file);
    let state: CoreState<'static> = bincode::serde::decode_from_std_read(&mut reader, bincode::config::standard())
        .map_err(|e| ckpt_err(path, e))?;
    let rest = std::io::copy(&mut reader, &mut std::io::sink()).map_err(io(format!("reading {}", path.display())))?;
    if rest > 0 {
        return Err(ckpt_err(path, format!("{rest} bytes after the state (corrupted)")));
    }
    state.run.replay.validate(dims.obs_dim, dims.act_dim).map_err(|e| ckpt_err(path, e))?;
    let saved = RunConfig::from_toml(&state.config).map_err(|e| ckpt_err(path, e))?;
    if saved != *cfg {
        return Err(ckpt_err(path, "the checkpoint was written by another config; resume with the same one"));
    }
    Ok(state)
}

/// PEBBLE's side from the checkpoint: the reward ensemble's and REED's tensors, the dataset
/// and the open round (each refused if it does not fit the run's segments), the counters.
fn restore_feedback(
    p: &mut super::Pebble,
    ps: PebbleState<'static>,
    all: &[(String, Tensor)],
    dims: TaskSizes,
    path: &Path,
    models: &Path,
) -> Result<(), CoreError> {
    let e = |r: Result<(), StateError>| r.map_err(|e| ckpt_err(models, e));
    e(p.ens.restore(all))?;
    if let Some(r) = p.reed.as_mut() {
        e(r.restore(all))?;
    }
    // A dataset or an open round that does not fit the run's segments would fail
    // (or panic) at its first batch: refused here, naming the file.
    let (seg, od, ad) = (p.cfg.segment, dims.obs_dim, dims.act_dim);
    let fits = |obs: &[f32], act: &[f32]| {
        obs.len() == seg * od && act.len() == seg * ad && obs.iter().chain(act).all(|x| x.is_finite())
    };
    if let Some(i) = ps.labels.dataset.iter().position(|q| !(0..2).all(|k| fits(&q.obs[k], &q.act[k]))) {
        return Err(ckpt_err(path, format!("preference {i} does not fit {seg}-step segments (corrupted)")));
    }
    if let Some(r) = &ps.round.pending
        && r.pairs.iter().flat_map(|(a, b)| [a, b]).any(|s| !fits(&s.obs, &s.actions))
    {
        return Err(ckpt_err(path, format!("the open round does not fit {seg}-step segments (corrupted)")));
    }
    p.feedback.labels = ps.labels.into_owned();
    p.round = ps.round.into_owned();
    Ok(())
}
