//! PEBBLE's pieces (Lee et al. 2021, B-Pref's `train_PEBBLE.py`): unsupervised pre-training on a
//! k-NN state-entropy reward, and feedback rounds — query the teacher, log the labels, train
//! the reward ensemble, relabel the replay buffer.

use rand::Rng;
use reed_common::Label;
use reed_common::config::Engine;
use reed_common::runlog::LabelLine;
use reed_net::wire::{QuerySegment, TeacherQuery};
use tch::{Device, Kind, Tensor};

use crate::query::{QueryError, QuerySpec, select_pairs};
use crate::replay::{ReplayBuffer, Segment};
use crate::reward::{Preference, RewardEnsemble, RewardTrainStats};

pub mod prefs;

/// Distance from each row of `obs` (`[B, d]`) to its k-th nearest neighbour among `all`
/// (`[N, d]`), the row itself included as the 0-th (B-Pref's `compute_state_entropy`:
/// `kthvalue(k + 1)`): `[B, 1]`.
///
/// The distances are libtorch's `cdist`'s, which past 25 rows goes through a GEMM,
/// √max(‖x‖² + ‖y‖² − 2x·y, 0), where B-Pref takes `torch.norm(x − y)`: the two differ in the
/// last bits (a state's distance to itself comes out up to ~1e-2 rather than 0, still the
/// smallest), and the GEMM is ~5× faster than the exact differences (`torch.cdist` with
/// `compute_mode = "donot_use_mm_for_euclid_dist"`, 256 × 5000 states).
///
/// With `Engine::Auto` on the CPU the k-th value is selected by hand (the same value as
/// libtorch's `topk`, ~3× faster at 5000 states); `Engine::Libtorch` keeps libtorch's ops.
pub fn state_entropy(obs: &Tensor, all: &Tensor, k: usize, engine: Engine) -> Tensor {
    tch::no_grad(|| {
        let n = all.size()[0];
        assert!(n > 0, "a state entropy needs stored states");
        // B-Pref's chunks (500 rows there; only memory depends on it).
        let chunk = 10_000;
        let parts: Vec<Tensor> = (0..n).step_by(chunk as usize).map(|s| all.narrow(0, s, chunk.min(n - s))).collect();
        let k1 = (k + 1).min(n as usize);
        if engine == Engine::Auto && obs.device() == Device::Cpu && obs.kind() == Kind::Float {
            if obs.size()[0] > 25 {
                // cdist's GEMM path on every part: select among its squares, then take the
                // one root. max(·, 0) and √ are monotone, so they commute with the selection,
                // and √ is correctly rounded: cdist + topk's value to the bit, without a pass
                // of each over all B × N distances.
                let x1 = cdist_left(obs);
                let squares: Vec<Tensor> = parts.iter().map(|p| cdist_squared(&x1, p)).collect();
                return kth_smallest_per_row(&squares, k1).clamp_min(0.0).sqrt().unsqueeze(1);
            }
            let dists: Vec<Tensor> =
                parts.iter().map(|p| Tensor::cdist(obs, p, 2.0, None::<i64>).contiguous()).collect();
            return kth_smallest_per_row(&dists, k1).unsqueeze(1);
        }
        let d = Tensor::cat(&parts.iter().map(|p| Tensor::cdist(obs, p, 2.0, None::<i64>)).collect::<Vec<_>>(), 1);
        // The k1 smallest, sorted: the last is the k1-th value (`kthvalue`'s value, ~4× faster).
        d.topk(k1 as i64, 1, false, true).0.select(1, k1 as i64 - 1).unsqueeze(1)
    })
}

/// `cdist(x1, x2)` before its last `clamp_min_(0).sqrt_()`, for x1 of more than 25 rows (where
/// cdist takes this path): ATen's `_euclidean_dist` (`aten/src/ATen/native/Distance.cpp`) op
/// for op — [−2·x1, ‖x1‖², 1] · [x2, 1, ‖x2‖²]ᵀ — so the same GEMM gives the same bits
/// (`the_state_entropy_is_cdist_and_topks_to_the_bit` holds it to cdist). `x1_` is
/// [`cdist_left`]'s, built once for every part of the store.
fn cdist_squared(x1_: &Tensor, x2: &Tensor) -> Tensor {
    let x2_norm = x2.pow_tensor_scalar(2).sum_dim_intlist(-1, true, None::<Kind>);
    let x2_ = Tensor::cat(&[x2.shallow_clone(), x2_norm.ones_like(), x2_norm], -1);
    x1_.matmul(&x2_.tr()).contiguous()
}

/// The left factor of [`cdist_squared`]: [−2·x1, ‖x1‖², 1].
fn cdist_left(x1: &Tensor) -> Tensor {
    let x1_norm = x1.pow_tensor_scalar(2).sum_dim_intlist(-1, true, None::<Kind>);
    Tensor::cat(&[x1 * -2.0, x1_norm.shallow_clone(), x1_norm.ones_like()], -1)
}

/// The k1-th smallest value (from 1) of each row of the `[B, N_i]` CPU f32 blocks laid side
/// by side: `topk(k1, largest = false)`'s last value, found in one pass with a sorted list of
/// the k1 smallest so far (topk over the 256 × 10 000 distances of an unsupervised update took
/// longer than computing them). A value, not an index, so ties cannot change it; NaN ranks
/// last, as in `topk`.
fn kth_smallest_per_row(blocks: &[Tensor], k1: usize) -> Tensor {
    assert!(k1 >= 1, "k-th of at least one value");
    let rows = blocks[0].size()[0] as usize;
    // `view`'s contract: no libtorch op touches a block while these slices live.
    let blocks: Vec<(&[f32], usize)> = blocks.iter().map(|b| (crate::blas::view(b), b.size()[1] as usize)).collect();
    fn row((data, width): (&[f32], usize), r: usize) -> &[f32] {
        &data[r * width..(r + 1) * width]
    }
    let mut out = vec![0.0f32; rows];
    let mut best = vec![f32::INFINITY; k1];
    for (r, kth) in out.iter_mut().enumerate() {
        best.fill(f32::INFINITY);
        // The largest of the k1 kept; NaN is never below it, so NaNs are never kept.
        let mut worst = f32::INFINITY;
        for &block in &blocks {
            for &v in row(block, r) {
                if v < worst {
                    // Insert v, keeping `best` ascending: shift the larger ones up by one.
                    let mut i = k1 - 1;
                    while i > 0 && best[i - 1] > v {
                        best[i] = best[i - 1];
                        i -= 1;
                    }
                    best[i] = v;
                    worst = best[k1 - 1];
                }
            }
        }
        // An infinite k1-th is either the value or fewer than k1 non-NaN values (then NaN).
        if worst == f32::INFINITY {
            let numbers: usize = blocks.iter().map(|&b| row(b, r).iter().filter(|v| !v.is_nan()).count()).sum();
            worst = if numbers >= k1 { worst } else { f32::NAN };
        }
        *kth = worst;
    }
    Tensor::from_slice(&out)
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

/// The preference dataset and the answered rounds and labels behind it.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct Labelled {
    pub dataset: Vec<Preference>,
    /// Rounds answered.
    pub rounds: usize,
    /// Labels asked for in answered rounds.
    pub asked: usize,
}

/// The preference dataset and the append-only label log it is rebuilt from.
pub struct Feedback {
    /// What the run has learned from: a checkpoint writes it where it lies.
    pub labels: Labelled,
    log: std::fs::File,
    /// Where each answered round's pairs go whole (`prefs.rs`).
    prefs: std::path::PathBuf,
    /// The dataset sizes and seconds of this process's reward training rounds so far, for the
    /// next round's announced duration.
    trained: (f64, f64),
}

/// Reward training expected to take this long or longer is announced when it starts, and any
/// that took this long when it ends: the run makes no step meanwhile.
const ANNOUNCE_AFTER: std::time::Duration = std::time::Duration::from_secs(5);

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
        let prefs = path.parent().unwrap_or(std::path::Path::new(".")).join(prefs::PREFS_DIR);
        if !resuming {
            if log.metadata()?.len() > 0 {
                log.set_len(0)?;
            }
            if prefs.exists() {
                std::fs::remove_dir_all(&prefs)?;
            }
        }
        Ok(Feedback { labels: Labelled::default(), log, prefs, trained: (0.0, 0.0) })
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
        let pairs = select_pairs(q, ens, replay, &self.labels.dataset, rng)?;
        Ok(PendingRound { id: self.labels.rounds as u64, step, pairs })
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
        let id = round.id;
        // The round's pairs whole, for export (after a resume, unless written before).
        if !prefs::round_path(&self.prefs, round.id).exists() {
            prefs::write_round(&self.prefs, &round, labels, teacher).map_err(RoundError::Prefs)?;
        }
        let mut fresh = Vec::with_capacity(asked);
        for ((a, b), &label) in round.pairs.into_iter().zip(labels) {
            if label != Label::Skip {
                fresh.push(Preference { obs: [a.obs, b.obs], act: [a.actions, b.actions], label });
            }
        }
        let labelled = fresh.len();
        self.labels.dataset.extend(fresh);
        self.labels.rounds += 1;
        self.labels.asked += asked;
        let train = self.train(id, ens, rng);
        Ok(RoundStats { asked, labelled, train })
    }

    /// The ensemble trained on the whole dataset, announced when it may take a while.
    fn train(&mut self, round: u64, ens: &mut RewardEnsemble, rng: &mut impl Rng) -> RewardTrainStats {
        let started = std::time::Instant::now();
        let (labels, max_epochs) = (self.labels.dataset.len(), ens.cfg.max_epochs);
        // Per label of the dataset, the epochs the earlier rounds needed folded in (each stops
        // at the train accuracy, mostly well short of `max_epochs`).
        let expected_s = (self.trained.0 > 0.0).then_some(self.trained.1 / self.trained.0 * labels as f64);
        let announced = expected_s.is_some_and(|s| s >= ANNOUNCE_AFTER.as_secs_f64());
        if let Some(s) = expected_s.filter(|_| announced) {
            tracing::info!(
                "round {round}: training the reward model on {labels} labels (up to {max_epochs} epochs, ~{})",
                reed_common::fmt_duration(s)
            );
        }
        let train = ens.train(&self.labels.dataset, rng);
        let took = started.elapsed();
        self.trained = (self.trained.0 + labels as f64, self.trained.1 + took.as_secs_f64());
        if announced || took >= ANNOUNCE_AFTER {
            tracing::info!(
                "round {round}: reward model trained in {} ({} epochs, train accuracy {:.3})",
                reed_common::fmt_duration(took.as_secs_f64()),
                train.epochs,
                train.accuracy
            );
        }
        train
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
pub fn intrinsic_reward(obs: &Tensor, all: &Tensor, k: usize, engine: Engine, stats: &mut RunningMeanStd) -> Tensor {
    let ent = state_entropy(obs, all, k, engine);
    let v: Vec<f64> = Vec::try_from(ent.to_kind(Kind::Double).view([-1]).to_device(Device::Cpu)).expect("f64");
    stats.update(&v);
    ent / stats.std().max(1e-8)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The libtorch reference: every block side by side, `topk`'s k1-th smallest.
    fn topk_kth(blocks: &[Tensor], k1: usize) -> Vec<f32> {
        let d = Tensor::cat(blocks, 1);
        Vec::try_from(d.topk(k1 as i64, 1, false, true).0.select(1, k1 as i64 - 1)).unwrap()
    }

    #[test]
    fn the_kth_smallest_is_topks_to_the_bit() {
        tch::manual_seed(7);
        // Values rounded to a coarse grid: many ties, within a row and across blocks.
        let grid = |r: i64, c: i64| (Tensor::rand([r, c], (Kind::Float, Device::Cpu)) * 16.0).round() / 16.0;
        for (widths, k1) in [(vec![50], 1), (vec![50], 6), (vec![30, 7, 19], 6), (vec![3, 3], 6), (vec![200, 200], 11)]
        {
            let blocks: Vec<Tensor> = widths.iter().map(|&w| grid(9, w)).collect();
            let ours: Vec<f32> = Vec::try_from(kth_smallest_per_row(&blocks, k1)).unwrap();
            let want = topk_kth(&blocks, k1);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&ours), bits(&want), "widths {widths:?}, k1 {k1}");
        }
    }

    #[test]
    fn the_state_entropy_is_cdist_and_topks_to_the_bit() {
        tch::manual_seed(3);
        let f = (Kind::Float, Device::Cpu);
        // Batches on both sides of cdist's 25-row switch; stores of one part and of two (the
        // second of 1 row and of 7); states spread as DMC observations are and clustered.
        for (rows, n, scale) in
            [(256, 3000, 3.0), (40, 10_007, 1.0), (26, 10_001, 0.01), (12, 400, 5.0), (28, 30, 1.0), (6, 6, 1.0)]
        {
            let all = Tensor::randn([n, 17], f) * scale;
            let obs = all.narrow(0, 0, rows).copy();
            for k in [1, 5] {
                let d = Tensor::cat(
                    &(0..n)
                        .step_by(10_000)
                        .map(|s| Tensor::cdist(&obs, &all.narrow(0, s, 10_000.min(n - s)), 2.0, None::<i64>))
                        .collect::<Vec<_>>(),
                    1,
                );
                let k1 = (k as i64 + 1).min(n);
                let want: Vec<f32> = Vec::try_from(d.topk(k1, 1, false, true).0.select(1, k1 - 1)).unwrap();
                let ours: Vec<f32> = Vec::try_from(state_entropy(&obs, &all, k, Engine::Auto).view([-1])).unwrap();
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&ours), bits(&want), "{rows} rows against {n}, k {k}");
            }
            if rows > 25 {
                // Every distance, not only the selected ones.
                let part = all.narrow(0, 0, 10_000.min(n));
                let d: Vec<f32> = Vec::try_from(Tensor::cdist(&obs, &part, 2.0, None::<i64>).view([-1])).unwrap();
                let ours: Vec<f32> =
                    Vec::try_from(cdist_squared(&cdist_left(&obs), &part).clamp_min(0.0).sqrt().view([-1])).unwrap();
                let differ = d.iter().zip(&ours).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
                assert_eq!(differ, 0, "{rows} rows against {n}: distances not cdist's");
            }
        }
    }

    #[test]
    fn nan_ranks_last_and_infinity_counts() {
        let nan = f32::NAN;
        let inf = f32::INFINITY;
        let block =
            Tensor::from_slice(&[nan, 1.0, nan, 3.0, /* */ inf, 2.0, nan, 5.0, /* */ nan, nan, 4.0, inf]).view([3, 4]);
        let kth = |k1| Vec::<f32>::try_from(kth_smallest_per_row(std::slice::from_ref(&block), k1)).unwrap();
        // Row 0: 1, 3, then NaNs; row 1: 2, 5, ∞, then NaN; row 2: 4, ∞, then NaNs.
        assert_eq!(kth(2)[..2], [3.0, 5.0]);
        assert_eq!(kth(2)[2], inf);
        let third = kth(3);
        assert!(third[0].is_nan() && third[1] == inf && third[2].is_nan(), "{third:?}");
        // topk agrees on every row that has k1 numbers.
        let want = topk_kth(std::slice::from_ref(&block), 2);
        assert_eq!(want[..2], [3.0, 5.0]);
        assert_eq!(want[2], inf);
    }

    #[test]
    fn state_entropy_counts_the_row_itself_as_the_nearest() {
        // Points on a line at 0 … 14: the 3rd neighbour of 0 (itself excluded) is 3.
        let all = Tensor::from_slice(&(0..15).map(|i| i as f32).collect::<Vec<_>>()).view([15, 1]);
        let q = Tensor::from_slice(&[0.0f32, 7.0, 14.0]).view([3, 1]);
        let e: Vec<f32> = Vec::try_from(state_entropy(&q, &all, 3, Engine::Auto).view([-1])).unwrap();
        assert_eq!(e, [3.0, 2.0, 3.0]);
    }
}
