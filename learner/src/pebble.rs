//! PEBBLE's pieces (Lee et al. 2021, B-Pref's `train_PEBBLE.py`): unsupervised pre-training on a
//! k-NN state-entropy reward, and feedback rounds — query the teacher, log the labels, train
//! the reward ensemble, relabel the replay buffer.

use rand::Rng;
use reed_common::Label;
use reed_common::runlog::LabelLine;
use reed_common::wire::{QuerySegment, TeacherQuery};
use tch::{Device, Kind, Tensor};

use crate::query::{QueryError, QuerySpec, select_pairs};
use crate::replay::{ReplayBuffer, Segment};
use crate::reward::{Preference, RewardEnsemble, RewardTrainStats};

/// Distance from each row of `obs` (`[B, d]`) to its k-th nearest neighbour among `all`
/// (`[N, d]`), the row itself included as the 0-th (B-Pref's `compute_state_entropy`:
/// `kthvalue(k + 1)`): `[B, 1]`.
pub fn state_entropy(obs: &Tensor, all: &Tensor, k: usize) -> Tensor {
    tch::no_grad(|| {
        let n = all.size()[0];
        let chunk = 10_000;
        let dists: Vec<Tensor> = (0..n)
            .step_by(chunk as usize)
            .map(|s| Tensor::cdist(obs, &all.narrow(0, s, chunk.min(n - s)), 2.0, None::<i64>))
            .collect();
        let d = Tensor::cat(&dists, 1);
        let k1 = (k as i64 + 1).min(d.size()[1]);
        // The k1 smallest, sorted: the last is the k1-th value. (Same value as `kthvalue`,
        // which is ~4× slower on CPU and was the unsupervised phase's bottleneck.)
        d.topk(k1, 1, false, true).0.select(1, k1 - 1).unsqueeze(1)
    })
}

/// Running mean and variance of a scalar stream, batch by batch (B-Pref's
/// `TorchRunningMeanStd`, which starts with a count of 1e-4).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunningMeanStd {
    pub mean: f64,
    pub var: f64,
    count: f64,
}

impl Default for RunningMeanStd {
    fn default() -> Self {
        RunningMeanStd { mean: 0.0, var: 1.0, count: 1e-4 }
    }
}

impl RunningMeanStd {
    pub fn update(&mut self, x: &[f64]) {
        let n = x.len() as f64;
        if n == 0.0 {
            return;
        }
        let bm = x.iter().sum::<f64>() / n;
        let bv = x.iter().map(|v| (v - bm).powi(2)).sum::<f64>() / n;
        let delta = bm - self.mean;
        let tot = self.count + n;
        self.mean += delta * n / tot;
        let m2 = self.var * self.count + bv * n + delta * delta * self.count * n / tot;
        self.var = m2 / tot;
        self.count = tot;
    }

    pub fn std(&self) -> f64 {
        self.var.sqrt()
    }
}

/// Every stored observation as one `[N, obs]` tensor (the unsupervised phase's neighbours).
pub fn all_observations(replay: &ReplayBuffer, device: Device) -> Tensor {
    let mut v = Vec::with_capacity(replay.len() * replay.obs_dim());
    replay.for_each_stored(|o, _| v.extend_from_slice(o));
    Tensor::from_slice(&v).view([replay.len() as i64, replay.obs_dim() as i64]).to_device(device)
}

/// Rewrites the predicted-reward column of the whole buffer with the ensemble mean.
pub fn relabel(replay: &mut ReplayBuffer, ens: &RewardEnsemble) {
    const CHUNK: usize = 8192;
    let (mut obs, mut act) = (Vec::new(), Vec::new());
    replay.for_each_stored(|o, a| {
        obs.extend_from_slice(o);
        act.extend_from_slice(a);
    });
    let (od, ad) = (replay.obs_dim(), replay.act_dim());
    let mut pred = Vec::with_capacity(replay.len());
    for start in (0..replay.len()).step_by(CHUNK) {
        let end = (start + CHUNK).min(replay.len());
        pred.extend(ens.predict(&obs[start * od..end * od], &act[start * ad..end * ad]));
    }
    replay.relabel(&pred).expect("one prediction per stored transition");
}

#[derive(Debug, thiserror::Error)]
pub enum RoundError {
    #[error(transparent)]
    Query(#[from] QueryError),
    #[error("writing the label log: {0}")]
    LabelLog(std::io::Error),
    #[error("writing the round's pairs to prefs/: {0}")]
    Prefs(std::io::Error),
    #[error("query {id}: {got} labels for {want} pairs")]
    LabelCount { id: u64, got: usize, want: usize },
}

/// What a feedback round did.
#[derive(Debug, Clone, PartialEq)]
pub struct RoundStats {
    pub asked: usize,
    /// Labels that were not Skip (they join the dataset).
    pub labelled: usize,
    pub train: RewardTrainStats,
}

/// A round whose pairs are out with the teacher.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct PendingRound {
    /// The query id: the round's index, so a resent query carries the same id.
    pub id: u64,
    /// The learner step the round began at.
    pub step: u64,
    pub pairs: Vec<(Segment, Segment)>,
}

impl PendingRound {
    /// One label per pair, or the error naming the query; the number of pairs.
    pub fn check_count(&self, labels: &[Label]) -> Result<usize, RoundError> {
        let want = self.pairs.len();
        if labels.len() != want {
            return Err(RoundError::LabelCount { id: self.id, got: labels.len(), want });
        }
        Ok(want)
    }

    /// The wire query: per-step true rewards and physics positions of both segments.
    /// `asked_before` labels were asked for in earlier rounds, of `budget` in all.
    pub fn query(&self, task: &str, margin: f64, qpos_dim: usize, asked_before: usize, budget: usize) -> TeacherQuery {
        let seg = |s: &Segment| QuerySegment { rewards: s.true_rewards.clone(), qpos: s.qpos.clone() };
        TeacherQuery {
            id: self.id,
            task: task.to_string(),
            round: self.id as u32,
            margin,
            qpos_dim: qpos_dim as u32,
            asked_before: asked_before as u32,
            budget: budget as u32,
            pairs: self.pairs.iter().map(|(a, b)| (seg(a), seg(b))).collect(),
        }
    }
}

/// The preference dataset and the append-only label log it is rebuilt from.
pub struct Feedback {
    pub dataset: Vec<Preference>,
    log: std::fs::File,
    /// Where each answered round's pairs go whole (`prefs.rs`).
    prefs: std::path::PathBuf,
    /// Rounds answered.
    pub rounds: usize,
    /// Labels asked for in answered rounds.
    pub asked: usize,
}

impl Feedback {
    /// Opens the label log: emptied for a fresh run (a previous run under the same name must
    /// not lend this one its labels); for a resumed one kept, with a torn last line (a crash
    /// mid-write) cut back to the last whole one, so the next record does not join onto it.
    pub fn open(path: &std::path::Path, resuming: bool) -> std::io::Result<Feedback> {
        if resuming {
            let bytes = std::fs::read(path)
                .or_else(|e| if e.kind() == std::io::ErrorKind::NotFound { Ok(Vec::new()) } else { Err(e) })?;
            reed_common::label_log::cut_torn_tail(path, &bytes)?;
        }
        let log = std::fs::OpenOptions::new().create(true).append(true).truncate(false).open(path)?;
        let prefs = path.parent().unwrap_or(std::path::Path::new(".")).join(crate::prefs::PREFS_DIR);
        if !resuming {
            if log.metadata()?.len() > 0 {
                log.set_len(0)?;
            }
            if prefs.exists() {
                std::fs::remove_dir_all(&prefs)?;
            }
        }
        Ok(Feedback { dataset: Vec::new(), log, prefs, rounds: 0, asked: 0 })
    }

    /// Picks the round's pairs (`q.sampler`; k-center keeps away from the labelled ones).
    pub fn begin(
        &self,
        q: &QuerySpec,
        ens: &RewardEnsemble,
        replay: &ReplayBuffer,
        step: u64,
        rng: &mut impl Rng,
    ) -> Result<PendingRound, RoundError> {
        let pairs = select_pairs(q, ens, replay, &self.dataset, rng)?;
        Ok(PendingRound { id: self.rounds as u64, step, pairs })
    }

    /// The teacher's answer: every label goes to the log (fsync) before it is used, then the
    /// non-skipped ones join the dataset and the ensemble trains on all of it.
    pub fn finish(
        &mut self,
        round: PendingRound,
        labels: &[Label],
        teacher: &str,
        ens: &mut RewardEnsemble,
        rng: &mut impl Rng,
    ) -> Result<RoundStats, RoundError> {
        round.check_count(labels)?;
        let mut lines = String::new();
        for (i, ((a, b), &label)) in round.pairs.iter().zip(labels).enumerate() {
            let line = LabelLine {
                query: round.id,
                step: round.step,
                pair: i,
                episodes: [a.episode, b.episode],
                starts: [a.start, b.start],
                label,
                teacher: Some(teacher.to_string()),
            };
            lines += &line.to_json();
            lines.push('\n');
        }
        reed_common::label_log::append_durably(&mut self.log, lines.as_bytes()).map_err(RoundError::LabelLog)?;
        self.apply(round, labels, teacher, ens, rng)
    }

    /// Uses labels already on disk (the log): they join the dataset and the ensemble trains.
    pub fn apply(
        &mut self,
        round: PendingRound,
        labels: &[Label],
        teacher: &str,
        ens: &mut RewardEnsemble,
        rng: &mut impl Rng,
    ) -> Result<RoundStats, RoundError> {
        let asked = round.check_count(labels)?;
        // The round's pairs whole, for export (after a resume, unless written before).
        if !crate::prefs::round_path(&self.prefs, round.id).exists() {
            crate::prefs::write_round(&self.prefs, &round, labels, teacher).map_err(RoundError::Prefs)?;
        }
        let mut fresh = Vec::with_capacity(asked);
        for ((a, b), &label) in round.pairs.into_iter().zip(labels) {
            if label != Label::Skip {
                fresh.push(Preference { obs: [a.obs, b.obs], act: [a.actions, b.actions], label });
            }
        }
        let labelled = fresh.len();
        self.dataset.extend(fresh);
        self.rounds += 1;
        self.asked += asked;
        let train = ens.train(&self.dataset, rng);
        Ok(RoundStats { asked, labelled, train })
    }
}

/// The labels of query `id` in a label log, in pair order, if all `pairs` of them are there,
/// and the teacher the log names for them (none in logs from before provenance).
pub fn logged_labels(log: &str, id: u64, pairs: usize) -> Option<(Vec<Label>, Option<String>)> {
    let mut found: Vec<Option<Label>> = vec![None; pairs];
    let mut teacher = None;
    // Lines that do not parse are left out: their labels are asked again.
    for line in reed_common::runlog::parse_labels(log).0.into_iter().filter(|l| l.query == id) {
        if let Some(slot) = found.get_mut(line.pair) {
            *slot = Some(line.label);
            teacher = line.teacher.or(teacher);
        }
    }
    Some((found.into_iter().collect::<Option<Vec<_>>>()?, teacher))
}

/// B-Pref's teacher margin: mean of the last (up to) 10 training-episode true returns, scaled
/// to a segment.
pub fn teacher_margin(recent_returns: &[f64], segment: usize, episode_len: usize) -> f64 {
    let last: Vec<f64> = recent_returns.iter().rev().take(10).copied().collect();
    if last.is_empty() {
        return 0.0;
    }
    last.iter().sum::<f64>() / last.len() as f64 * segment as f64 / episode_len as f64
}

/// `[B, 1]` normalised state-entropy rewards for `obs`, updating the running statistics.
pub fn intrinsic_reward(obs: &Tensor, all: &Tensor, k: usize, stats: &mut RunningMeanStd) -> Tensor {
    let ent = state_entropy(obs, all, k);
    let v: Vec<f64> = Vec::try_from(ent.to_kind(Kind::Double).view([-1]).to_device(Device::Cpu)).expect("f64");
    stats.update(&v);
    ent / stats.std().max(1e-8)
}
