//! The preference side of a run: PEBBLE's state (the reward ensemble, REED, the label
//! dataset and the open round), when a round is due, its query, and what an answer does — the
//! reward model retrained, the replay relabelled, the critic reset after the first answer
//! (B-Pref's `train_PEBBLE.py`). The core's step order (`before_step`) calls into it.

use std::path::Path;
use std::time::Instant;

use reed_common::Label;
use reed_common::config::{PebbleSection, RewardSource, RunConfig};
use reed_common::runlog::{MetricsLine, files};
use reed_envs::{TaskName, TaskSizes};
use reed_net::wire::TeacherQuery;
use tch::{Device, Tensor};

use super::{Agent, LearnerCore, checkpoint};
use crate::diagnostics::{StabilityProbe, preference_accuracy, replay_correlation};
use crate::error::{CoreError, io, model_err};
use crate::pebble::{Feedback, PendingRound, RunningMeanStd, relabel, teacher_margin};
use crate::profile::Phase;
use crate::query::{QuerySpec, SamplerKind};
use crate::reed::ahead::AheadRound;
use crate::reed::{Reed, ReedConfig, reed_config};
use crate::replay::RewardColumn;
use crate::reward::{RewardConfig, RewardEnsemble, reward_config};

/// Replay transitions the reward model's stability is measured on.
const STABILITY_PROBE: usize = 2000;

/// The preference side of a PEBBLE run.
pub(super) struct Pebble {
    pub(super) cfg: PebbleSection,
    pub(super) ens: RewardEnsemble,
    pub(super) reed: Option<Reed>,
    pub(super) feedback: Feedback,
    /// The schedule's side: a checkpoint writes it where it lies, beside `feedback.labels`.
    pub(super) round: RoundState,
}

/// Where PEBBLE's schedule stands between rounds: the state-entropy reward's statistics, the
/// steps since the last round, the open round and its query, when each round began, the probe.
#[derive(Clone, Default, serde::Serialize, serde::Deserialize)]
pub(super) struct RoundState {
    pub(super) entropy_stats: RunningMeanStd,
    /// Steps since the last round began.
    pub(super) interact: u64,
    pub(super) pending: Option<PendingRound>,
    /// Its margin, kept so a resent query is byte-identical.
    pub(super) pending_query: Option<TeacherQuery>,
    pub(super) round_steps: Vec<u64>,
    /// Drawn when the first round is answered; measures every later update.
    #[serde(default)]
    pub(super) probe: Option<StabilityProbe>,
}

/// Whether REED's rounds after the first train their SPR task beside SAC (`reed::ahead`):
/// with two threads or more, on the CPU's own step (`engine = "auto"`), and a replay that
/// holds the whole run (a job resumed from a checkpoint finds its transitions again).
pub(crate) fn spr_runs_ahead(cfg: &RunConfig, device: Device) -> bool {
    cfg.device.threads >= 2
        && device == Device::Cpu
        && cfg.device.engine == reed_common::config::Engine::Auto
        && cfg.reed.is_some()
        && cfg.pebble.is_some()
        && cfg.reward == RewardSource::Learned
        && cfg.replay_rows() as u64 >= cfg.num_train_steps
}

impl Pebble {
    pub(super) fn new(
        cfg: &RunConfig,
        task: TaskName,
        dims: TaskSizes,
        device: Device,
        out_dir: &Path,
        resuming: bool,
    ) -> Result<Option<Pebble>, CoreError> {
        let Some(p) = cfg.pebble.clone().filter(|_| cfg.reward == RewardSource::Learned) else { return Ok(None) };
        let rcfg = RewardConfig { engine: cfg.device.engine, ..reward_config(&p, task, dims.obs_dim, dims.act_dim) };
        let reed = cfg.reed.as_ref().map(|r| {
            let ahead = spr_runs_ahead(cfg, device);
            Reed::new(ReedConfig { engine: cfg.device.engine, ahead, ..reed_config(r, task) }, &rcfg, device)
        });
        let log = out_dir.join(files::LABELS);
        let mut feedback = Feedback::open(&log, resuming).map_err(io(format!("opening {}", log.display())))?;
        // Another run's (or a person's) labels to start from; a resumed run has them in its
        // checkpoint's dataset already.
        if let Some(path) = p.initial_preferences.as_ref().filter(|_| !resuming) {
            let (prefs, pairs) = crate::pebble::prefs::import(Path::new(path), dims.obs_dim, dims.act_dim, p.segment)
                .map_err(CoreError::InitialPreferences)?;
            tracing::info!(pairs, used = prefs.len(), "preferences from {path} start the dataset");
            feedback.labels.dataset = prefs;
        }
        Ok(Some(Pebble {
            ens: RewardEnsemble::new(rcfg, device),
            reed,
            feedback,
            round: RoundState::default(),
            cfg: p,
        }))
    }

    /// Rounds begun, answered or not.
    pub(super) fn begun(&self) -> usize {
        self.feedback.labels.rounds + usize::from(self.round.pending.is_some())
    }

    /// Labels the budget has left once the open query is answered.
    pub(super) fn labels_left(&self) -> usize {
        let asked = self.feedback.labels.asked + self.round.pending.as_ref().map_or(0, |r| r.pairs.len());
        self.cfg.max_feedback.saturating_sub(asked)
    }
}

impl LearnerCore {
    /// Whether a feedback round begins at this step: if so its pairs are chosen (after REED)
    /// and the query to send is returned. Call before [`LearnerCore::update`].
    pub fn due_round(&mut self) -> Result<Option<TeacherQuery>, CoreError> {
        let step = self.state.step;
        let Some(p) = self.pebble.as_ref() else { return Ok(None) };
        let due = p.round.pending.is_none()
            && p.labels_left() > 0
            && if p.begun() == 0 { step >= self.unsup_end } else { p.round.interact >= p.cfg.num_interact };
        // Segments come from whole episodes: with several actors the first ones may still be
        // open when the schedule says "now", and the round waits for one.
        let segment = p.cfg.segment;
        if !due || !self.state.replay.last_episodes(100).any(|e| e.len > segment) {
            return Ok(None);
        }
        self.begin_round().map(Some)
    }

    /// REED (if on), then the round's pairs; the first round samples uniformly.
    pub(super) fn begin_round(&mut self) -> Result<TeacherQuery, CoreError> {
        let step = self.state.step;
        let p = self.pebble.as_mut().expect("only PEBBLE runs have rounds");
        let sampler = if p.begun() == 0 { SamplerKind::Uniform } else { p.cfg.sampler };
        let q = QuerySpec {
            sampler,
            pairs: p.cfg.reward_batch.min(p.labels_left()),
            segment_len: p.cfg.segment,
            episodes: 100,
            large_batch: 10,
        };
        // REED: the SPR task over every transition, then its encoders seed the reward net.
        // (Or the task begun beside SAC at the last answer, joined: `reed::ahead`.)
        let mut beside: Option<AheadRound> = None;
        let reed_stats = p.reed.as_mut().map(|r| {
            let t0 = Instant::now();
            beside = r.join_ahead(&self.state.replay);
            let stats = match beside {
                Some(joined) => (joined.stats, joined.trained_ms),
                None => {
                    r.copy_from(&p.ens);
                    (r.train(&self.state.replay, &mut self.state.rng), t0.elapsed().as_secs_f64() * 1e3)
                }
            };
            r.copy_into(&mut p.ens);
            self.profile.add(Phase::Spr, t0.elapsed());
            stats
        });
        // (A loss is NaN where nothing was trained: no step, no value to check.)
        if let Some((st, _)) = reed_stats.filter(|(st, _)| st.steps > 0) {
            self.finite("REED's self-supervised training", &[("its last loss", Some(st.last_loss))])?;
        }
        let p = self.pebble.as_mut().expect("only PEBBLE runs have rounds");
        let t0 = Instant::now();
        let round = p.feedback.begin(&q, &p.ens, &self.state.replay, step, &mut self.state.rng)?;
        self.profile.add(Phase::Query, t0.elapsed());
        let margin = teacher_margin(&self.state.recent_returns, p.cfg.segment, self.dims.episode_len);
        let query = round.query(self.task.as_str(), margin, self.dims.nq, p.feedback.labels.asked, p.cfg.max_feedback);
        p.round.interact = 0;
        p.round.round_steps.push(step);
        self.metrics.write(&MetricsLine::Query {
            step,
            query: round.id,
            pairs: round.pairs.len(),
            margin,
            reed_steps: reed_stats.map(|(s, _)| s.steps),
            reed_loss_first: reed_stats.map(|(s, _)| s.first_loss),
            reed_loss_last: reed_stats.map(|(s, _)| s.last_loss),
            reed_loss_valid: reed_stats.map(|(s, _)| s.valid_loss),
            reed_ms: reed_stats.map(|(_, ms)| ms),
            reed_projection_spread: reed_stats.map(|(s, _)| s.projection_spread),
            reed_waited_ms: beside.map(|r| r.waited_ms),
            reed_snapshot_step: beside.map(|r| r.snapshot_step),
            reed_topup_steps: beside.map(|r| r.topup_steps),
        })?;
        p.round.pending = Some(round);
        p.round.pending_query = Some(query.clone());
        Ok(query)
    }

    /// The teacher's labels for query `id`. Returns false (and changes nothing) for an answer
    /// to a query that is not out — a duplicate or a stale one.
    /// `teacher`: who answered (a scripted kind, or `human:<labellers>`), kept with every
    /// label in `labels.log` and in the round's metrics.
    pub fn answer(&mut self, id: u64, labels: &[Label], teacher: &str) -> Result<bool, CoreError> {
        self.apply_answer(id, labels, teacher, true)
    }

    pub(super) fn apply_answer(
        &mut self,
        id: u64,
        labels: &[Label],
        teacher: &str,
        write_log: bool,
    ) -> Result<bool, CoreError> {
        let Some(p) = self.pebble.as_mut() else { return Ok(false) };
        if p.round.pending.as_ref().is_none_or(|r| r.id != id) {
            return Ok(false);
        }
        // A wrong-sized answer leaves the query open.
        p.round.pending.as_ref().expect("checked").check_count(labels)?;
        let round = p.round.pending.take().expect("checked");
        let (round_id, round_step) = (round.id, round.step);
        p.round.pending_query = None;
        let first = p.feedback.labels.rounds == 0;
        // Before the model sees these labels: how well it already orders them (not in the
        // first round: the model is its random initialisation then).
        let heldout = if first { None } else { preference_accuracy(|o, a| p.ens.predict(o, a), &round.pairs, labels) };
        let t0 = Instant::now();
        let stats = if write_log {
            p.feedback.finish(round, labels, teacher, &mut p.ens, &mut self.state.rng)?
        } else {
            p.feedback.apply(round, labels, teacher, &mut p.ens, &mut self.state.rng)?
        };
        self.profile.add(Phase::RewardTraining, t0.elapsed());
        // (No epoch, no loss: the NaN of a round whose labels were all skipped.)
        let loss = (stats.train.epochs > 0).then_some(stats.train.loss);
        self.finite("the reward model's training", &[("its loss", loss)])?;
        let p = self.pebble.as_mut().expect("checked");
        let t0 = Instant::now();
        relabel(&mut self.state.replay, &p.ens);
        let probe = p.round.probe.get_or_insert_with(|| StabilityProbe::draw(&self.state.replay, STABILITY_PROBE));
        let change = probe.observe(|o, a| p.ens.predict(o, a));
        let reset_update = p.cfg.reset_update;
        let correlation = replay_correlation(&self.state.replay);
        self.profile.add(Phase::Relabel, t0.elapsed());
        self.metrics.write(&MetricsLine::FeedbackRound {
            step: self.state.step,
            query_step: round_step,
            round: round_id,
            teacher: Some(teacher.to_string()),
            asked: stats.asked,
            labelled: stats.labelled,
            labels_total: p.feedback.labels.asked,
            dataset: p.feedback.labels.dataset.len(),
            reward_epochs: stats.train.epochs,
            reward_train_accuracy: stats.train.accuracy,
            reward_loss: stats.train.loss,
            heldout_accuracy: heldout.map(|h| h.0),
            heldout_pairs: heldout.map_or(0, |h| h.1),
            reward_true_corr: correlation,
            reward_update_mean_sq: change.map(|c| c.mean_sq),
            reward_update_relative: change.map(|c| c.relative),
        })?;
        if first && let Agent::Sac(_) = self.agent {
            // First feedback: a fresh critic learns the new reward from scratch.
            if let Agent::Sac(sac) = &mut self.agent {
                sac.reset_critic();
            }
            self.state.reset_at = Some(self.state.step);
            let once = Instant::now();
            let mut batches = Vec::with_capacity(reset_update as usize);
            for _ in 0..reset_update {
                batches.push(self.batch(RewardColumn::Predicted));
            }
            let t0 = Instant::now();
            if let Agent::Sac(sac) = &mut self.agent {
                let mut batches = batches.into_iter();
                let (last, _) = sac.update_after_reset(reset_update, || batches.next().expect("one batch per update"));
                if reset_update > 0 {
                    self.sac_stats(&last, "the SAC updates after the critic's reset")?;
                }
            }
            self.profile.add(Phase::Sac, t0.elapsed());
            self.profile.add_once(once.elapsed());
        }
        // The next round's SPR task begins now, beside SAC, if that round comes before the end.
        let p = self.pebble.as_mut().expect("checked");
        let next_round = round_step + p.cfg.num_interact;
        let more = p.labels_left() > 0 && next_round < self.cfg.num_train_steps;
        if let Some(r) = p.reed.as_mut().filter(|r| r.cfg.ahead && more) {
            let t0 = Instant::now();
            r.launch_ahead(&p.ens, &self.state.replay, self.state.step, u64::from(self.cfg.seed));
            self.profile.add_once(t0.elapsed());
        }
        Ok(true)
    }

    /// Writes the learned reward model to `out_dir/reward_model.pt` (for `reward = "model"`
    /// runs that reuse it); `None` if this run learns no reward.
    pub fn save_reward_model(&self, out_dir: &Path) -> Result<Option<std::path::PathBuf>, CoreError> {
        let Some(p) = &self.pebble else { return Ok(None) };
        let path = out_dir.join(REWARD_MODEL_FILE);
        // The checkpoint's format and names (`ens.*`), so one loader reads both.
        let tensors = crate::saveable::vars("ens", &p.ens.vs);
        let named: Vec<(&str, &Tensor)> = tensors.iter().map(|(n, t)| (n.as_str(), t)).collect();
        checkpoint::write_tensors(&named, &path)?;
        // The same weights for PyTorch and other readers (`examples/reward_model.py`).
        let st = out_dir.join(REWARD_MODEL_SAFETENSORS);
        std::fs::write(&st, p.ens.to_safetensors()).map_err(io(format!("writing {}", st.display())))?;
        Ok(Some(path))
    }
}

/// The file a finished learned-reward run leaves its reward model in.
pub const REWARD_MODEL_FILE: &str = files::REWARD_MODEL;

/// The reward model as safetensors with PyTorch's names ([`RewardEnsemble::to_safetensors`]).
pub const REWARD_MODEL_SAFETENSORS: &str = "reward_model.safetensors";

/// A finished run's reward model, as `reward = "model"` trains on it: the net's shape from
/// the run's `config.toml`, its weights from `reward_model.pt`.
pub fn load_reward_model(
    run_dir: &Path,
    task: TaskName,
    dims: TaskSizes,
    device: Device,
) -> Result<RewardEnsemble, CoreError> {
    let cfg_path = run_dir.join(files::CONFIG);
    let src = RunConfig::from_file(&cfg_path).map_err(|e| model_err(&cfg_path, e))?;
    let Some(p) = src.pebble.as_ref().filter(|_| src.reward == RewardSource::Learned) else {
        return Err(model_err(&cfg_path, "that run learned no reward model (no [pebble] with reward = \"learned\")"));
    };
    if src.task != task {
        return Err(model_err(&cfg_path, format!("its reward model is for {}, this run is {task}", src.task)));
    }
    let mut ens = RewardEnsemble::new(reward_config(p, task, dims.obs_dim, dims.act_dim), device);
    let weights = run_dir.join(REWARD_MODEL_FILE);
    let all = Tensor::load_multi(&weights).map_err(|e| model_err(&weights, e))?;
    crate::saveable::load_vars("ens", &mut ens.vs, &all).map_err(|e| model_err(&weights, e))?;
    ens.vs.freeze();
    Ok(ens)
}
