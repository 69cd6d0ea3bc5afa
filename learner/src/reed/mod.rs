//! REED: a self-supervised next-state (SPR) task over every transition, whose state encoder,
//! action encoder and trunk the SAF reward net then starts from (paper §3, appendix B).
//!
//!   z_s = f_s(s), z_a = f_a(a), z_sa = f_sa([z_s, z_a])          (shared with the reward net)
//!   ŷ = h_pre(h_pro(g_d(z_sa)))                                  (g_d: linear, to z_s's size)
//!   y = sg(h_pro(f_s(s')))                                       (target: no gradient)
//!   SimSiam:     L = −cos(ŷ, y)
//!   Contrastive: NT-Xent over the 2B L2-normalised {ŷ_i, y_i}, the positive of ŷ_i being y_i.
//!
//! The heads h_pro and h_pre come in two forms (`reed.heads`). The paper's text and Table 8:
//! h_pro a linear bottleneck of 4–10 "comparison units", h_pre linear on it, for both
//! objectives. apple/ml-reed (`reed/models/self_predictive_representations_model.py`,
//! `StateActionSelfPredictiveRepresentationsNetwork`): h_pro = Linear(z_s → 256); SimSiam's
//! h_pre = Linear(256, 32, no bias) → BatchNorm → ReLU → Linear(32, 256); contrastive has no
//! h_pre (`with_consistency_prediction_head = not contrastive_sfc`, `reed/algorithms/reed.py`).
//! The paper's listing contradicts its text, so the official code is the default.
//!
//! One SPR net per ensemble member, held as one stacked network: every layer is `[E, out, in]`
//! weights applied with one batched matmul, so E members cost one op per layer. Each round, as
//! ml-reed's `train_reward_on_environment_dynamics` does: a fresh optimiser; the transitions
//! split 80/20 at random (`training_split_size: 0.8`, `train_REED.yaml`), the 20 % only
//! evaluated; every member its own shuffle of the training part
//! (`EnvironmentTransitionEnsembleDataLoader`); member losses summed into one step. The
//! shared layers are then copied into the reward members, which preference training fine-tunes.

use rand::Rng;
use rand::seq::SliceRandom;
use reed_common::config::{Engine, SprHeads};
use tch::nn;
use tch::{Device, Kind, Tensor};

use crate::optim::Optim;
use crate::replay::{BatchRows, ReplayBuffer, RewardColumn};
use crate::reward::{RewardArch, RewardConfig, RewardEnsemble};
use crate::saveable::{Saveable, StateError, load_vars, vars};
use cpu::CpuSpr;

pub mod ahead;
pub mod cpu;
mod defaults;
pub use defaults::reed_config;

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SprObjective {
    SimSiam,
    Contrastive { temperature: f64 },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SprOptimizer {
    Sgd,
    Adam,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ReedConfig {
    pub objective: SprObjective,
    pub optimizer: SprOptimizer,
    pub lr: f64,
    pub epochs: usize,
    pub batch_size: usize,
    /// Width of the space where ŷ and y are compared: Table 8's "comparison units" (5 walker,
    /// 4 cheetah, 10 quadruped, 5 Meta-World) with the paper's heads, 256 with the official.
    pub comparison_dim: i64,
    pub heads: SprHeads,
    /// Gradient steps per update at most (no preset sets one: a cap in steps starves the
    /// later, larger rounds).
    pub max_steps_per_update: Option<usize>,
    /// How far ahead the target is: y = sg(h_pro(f_s(s_{t+k}))) (1: the next state; sweep-into
    /// 10). Pairs with k > 1 come from completed episodes.
    pub k_step: usize,
    /// `Auto`: on the CPU the SPR step is `reed_cpu`'s.
    pub engine: Engine,
    /// Each round's SPR task after the first trains beside SAC on its own thread, begun at the
    /// previous answer (`ahead.rs`); the caller sets it (`device.threads ≥ 2` on the CPU).
    pub ahead: bool,
}

/// The share of a round's transitions SPR trains on; the rest is only evaluated.
pub const TRAIN_SPLIT: f64 = 0.8;

/// −cos(ŷ, y) averaged over the batch, summed over members: `[B, d]` (one member) or
/// `[E, B, d]`. y is a target: detach it first.
pub fn negative_cosine(y_hat: &Tensor, y: &Tensor) -> Tensor {
    let d = y_hat.dim() as i64 - 1;
    -Tensor::cosine_similarity(y_hat, y, d, 1e-8).mean_dim(-1, false, None).sum(None)
}

/// NT-Xent (SimCLR) over the 2B L2-normalised vectors [ŷ; y] of each member: for every vector,
/// softmax over the 2B − 1 others with temperature τ, the positive being its partner
/// (ŷ_i ↔ y_i); the mean over the 2B rows, summed over members. `[B, d]` or `[E, B, d]`.
pub fn nt_xent(y_hat: &Tensor, y: &Tensor, temperature: f64) -> Tensor {
    let (y_hat, y) = if y_hat.dim() == 2 {
        (y_hat.unsqueeze(0), y.unsqueeze(0))
    } else {
        (y_hat.shallow_clone(), y.shallow_clone())
    };
    let (e, b) = (y_hat.size()[0], y_hat.size()[1]);
    let dev = y_hat.device();
    let z = Tensor::cat(&[&y_hat, &y], 1);
    let z = &z / z.norm_scalaropt_dim(2, [2], true).clamp_min(1e-8);
    let sim = z.bmm(&z.transpose(1, 2)) / temperature;
    // A vector is not its own candidate.
    let eye = Tensor::eye(2 * b, (Kind::Bool, dev));
    let sim = sim.masked_fill(&eye, f64::NEG_INFINITY);
    let partner =
        Tensor::cat(&[Tensor::arange_start(b, 2 * b, (Kind::Int64, dev)), Tensor::arange(b, (Kind::Int64, dev))], 0);
    let partner = partner.view([1, 2 * b, 1]).expand([e, 2 * b, 1], false);
    // (tch's `cross_entropy_for_logits` would compute in f32 whatever the input.)
    -sim.log_softmax(-1, None).gather(2, &partner, false).mean_dim(1, false, None).sum(None)
}

/// E linear layers stacked: weights `[E, out, in]`, bias `[E, 1, out]`; `[E, B, in]` →
/// `[E, B, out]` in one batched matmul. Each member starts as PyTorch's `nn.Linear` does:
/// weight and bias ~ U(−1/√in, 1/√in).
#[derive(Debug)]
pub struct StackedLinear {
    pub ws: Tensor,
    pub bs: Option<Tensor>,
}

impl StackedLinear {
    pub fn new(p: nn::Path, members: i64, input: i64, output: i64, bias: bool) -> StackedLinear {
        let bound = 1.0 / (input as f64).sqrt();
        let init = nn::Init::Uniform { lo: -bound, up: bound };
        let ws = p.var("weight", &[members, output, input], init);
        let bs = bias.then(|| p.var("bias", &[members, 1, output], init));
        StackedLinear { ws, bs }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let w = self.ws.transpose(1, 2);
        match &self.bs {
            Some(b) => b.baddbmm(x, &w, 1, 1),
            None => x.bmm(&w),
        }
    }
}

/// BatchNorm1d in training mode over the batch axis of `[E, B, d]`, one per member (biased
/// variance, ε = 1e-5, affine; PyTorch's). SPR is only ever run in training mode, so no
/// running statistics are kept.
#[derive(Debug)]
pub struct StackedBatchNorm {
    pub gamma: Tensor,
    pub beta: Tensor,
}

impl StackedBatchNorm {
    pub fn new(p: nn::Path, members: i64, dim: i64) -> StackedBatchNorm {
        StackedBatchNorm {
            gamma: p.var("weight", &[members, 1, dim], nn::Init::Const(1.0)),
            beta: p.var("bias", &[members, 1, dim], nn::Init::Const(0.0)),
        }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let mean = x.mean_dim(1, true, None);
        let var = x.var_correction(&[1i64][..], 0, true);
        (x - mean) / (var + 1e-5).sqrt() * &self.gamma + &self.beta
    }
}

/// The prediction head h_pre.
#[derive(Debug)]
pub enum PredictionHead {
    /// The paper's: one linear layer.
    Linear(StackedLinear),
    /// ml-reed's SimSiam predictor: Linear(no bias) → BatchNorm → ReLU → Linear.
    Bottleneck(StackedLinear, StackedBatchNorm, StackedLinear),
    /// ml-reed's contrastive variant has none.
    None,
}

/// The E SPR networks; `state_encoder`, `action_encoder` and `trunk` mirror the SAF members'.
#[derive(Debug)]
pub struct SprNets {
    pub members: i64,
    state_encoder: StackedLinear,
    action_encoder: StackedLinear,
    trunk: Vec<StackedLinear>,
    predictor: StackedLinear,
    projector: StackedLinear,
    head: PredictionHead,
}

impl SprNets {
    pub fn new(p: &nn::Path, cfg: &RewardConfig, reed: &ReedConfig) -> SprNets {
        let RewardArch::Saf { state_embed, action_embed } = cfg.arch else {
            panic!("REED shares the SAF reward net's encoders: the reward net must be SAF")
        };
        let e = cfg.members as i64;
        let mut width = state_embed + action_embed;
        let trunk = (0..cfg.layers)
            .map(|i| {
                let l = StackedLinear::new(p / "trunk" / i.to_string(), e, width, cfg.hidden, true);
                width = cfg.hidden;
                l
            })
            .collect();
        let c = reed.comparison_dim;
        let head = match (reed.heads, reed.objective) {
            (SprHeads::Paper, _) => {
                PredictionHead::Linear(StackedLinear::new(p / "consistency_predictor", e, c, c, true))
            }
            (SprHeads::Official, SprObjective::Contrastive { .. }) => PredictionHead::None,
            (SprHeads::Official, SprObjective::SimSiam) => {
                // ml-reed: `int(dim / 8) if dim > 8 * 2 else dim` hidden units.
                let h = if c > 16 { c / 8 } else { c };
                let p = p / "consistency_predictor";
                PredictionHead::Bottleneck(
                    StackedLinear::new(&p / "0", e, c, h, false),
                    StackedBatchNorm::new(&p / "1", e, h),
                    StackedLinear::new(&p / "3", e, h, c, true),
                )
            }
        };
        SprNets {
            members: e,
            state_encoder: StackedLinear::new(p / "state_encoder", e, cfg.obs_dim, state_embed, true),
            action_encoder: StackedLinear::new(p / "action_encoder", e, cfg.act_dim, action_embed, true),
            trunk,
            predictor: StackedLinear::new(p / "next_state_predictor", e, cfg.hidden, state_embed, true),
            projector: StackedLinear::new(p / "next_state_projector", e, state_embed, c, true),
            head,
        }
    }

    /// ŷ = h_pre(h_pro(g_d(f_sa([f_s(s), f_a(a)])))) for `[E, B, obs]` and `[E, B, act]`.
    pub fn predict(&self, s: &Tensor, a: &Tensor) -> Tensor {
        let z =
            Tensor::cat(&[self.state_encoder.forward(s).leaky_relu(), self.action_encoder.forward(a).leaky_relu()], -1);
        let z_sa = self.trunk.iter().fold(z, |h, l| l.forward(&h).leaky_relu());
        let projected = self.projector.forward(&self.predictor.forward(&z_sa));
        match &self.head {
            PredictionHead::Linear(l) => l.forward(&projected),
            PredictionHead::Bottleneck(l1, bn, l2) => l2.forward(&bn.forward(&l1.forward(&projected)).relu()),
            PredictionHead::None => projected,
        }
    }

    /// y = sg(h_pro(f_s(s′))): computed without gradient.
    pub fn target(&self, s_next: &Tensor) -> Tensor {
        tch::no_grad(|| self.projector.forward(&self.state_encoder.forward(s_next).leaky_relu()))
    }

    /// The layers shared with the reward net, by the reward net's layer names.
    fn shared(&self) -> Vec<(String, &StackedLinear)> {
        let mut out =
            vec![("state_encoder".to_string(), &self.state_encoder), ("action_encoder".into(), &self.action_encoder)];
        out.extend(self.trunk.iter().enumerate().map(|(i, l)| (format!("trunk.{i}"), l)));
        out
    }
}

/// What one REED update did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReedStats {
    pub steps: usize,
    /// The mean loss (per member) over the first and over the last epoch's minibatches.
    pub first_loss: f64,
    pub last_loss: f64,
    /// The objective on the held-out 20 % after training (mean per member and batch).
    pub valid_loss: f64,
    /// A collapse diagnostic: the std across held-out transitions of the L2-normalised
    /// targets y, per dimension, averaged, times √d — about 1 for spread-out projections, 0
    /// for a collapsed representation (SimSiam's paper, §4.1).
    pub projection_spread: f64,
}

pub struct Reed {
    pub cfg: ReedConfig,
    pub vs: nn::VarStore,
    pub nets: SprNets,
    device: Device,
    /// The sample-epochs and seconds of this process's rounds so far, for the next round's
    /// announced duration.
    trained: (f64, f64),
    /// The coming round's SPR task in flight beside SAC (`ahead.rs`).
    ahead: Option<ahead::SprJob>,
    /// How long this process's rounds have waited for that task to finish.
    ahead_waited: std::time::Duration,
}

/// A round's SPR training expected to take this long or longer (or with no estimate yet, the
/// first round) is announced when it starts and when it ends: the run makes no step meanwhile.
const ANNOUNCE_AFTER: std::time::Duration = std::time::Duration::from_secs(5);

impl Reed {
    pub fn new(cfg: ReedConfig, reward: &RewardConfig, device: Device) -> Reed {
        let vs = nn::VarStore::new(device);
        let nets = SprNets::new(&vs.root(), reward, &cfg);
        Reed { cfg, vs, nets, device, trained: (0.0, 0.0), ahead: None, ahead_waited: std::time::Duration::ZERO }
    }

    /// The configured objective between predictions ŷ and targets y, summed over members.
    pub fn objective(&self, y_hat: &Tensor, y: &Tensor) -> Tensor {
        match self.cfg.objective {
            SprObjective::SimSiam => negative_cosine(y_hat, y),
            SprObjective::Contrastive { temperature } => nt_xent(y_hat, y, temperature),
        }
    }

    pub fn loss(&self, s: &Tensor, a: &Tensor, s_next: &Tensor) -> Tensor {
        self.objective(&self.nets.predict(s, a), &self.nets.target(s_next))
    }

    /// A fresh optimiser over every SPR parameter (each round starts one, as ml-reed builds a
    /// new trainer per update).
    pub fn optimizer(&self) -> Optim {
        match self.cfg.optimizer {
            SprOptimizer::Sgd => Optim::sgd(&self.vs, self.cfg.lr),
            SprOptimizer::Adam => Optim::adam(&self.vs, self.cfg.lr, (0.9, 0.999)),
        }
    }

    /// One optimiser step on `[E, B, d]` batches (member m on its own rows): the members'
    /// losses summed. Returns the mean loss per member.
    pub fn step(&self, opt: &mut Optim, s: &Tensor, a: &Tensor, s_next: &Tensor) -> f64 {
        let loss = self.loss(s, a, s_next);
        opt.backward_step(&loss);
        loss.double_value(&[]) / self.nets.members as f64
    }

    /// [`gather_rows`] as `[E, B, d]` tensors on the nets' device: s, a and the targets.
    fn gather(&self, replay: &ReplayBuffer, idx: &[usize], later: &[usize], rows: &mut [BatchRows; 2]) -> [Tensor; 3] {
        let (od, ad) = (replay.obs_dim() as i64, replay.act_dim() as i64);
        let (e, b) = (self.nets.members, (idx.len() as i64) / self.nets.members);
        let (r, targets) = gather_rows(self.cfg.k_step, replay, idx, later, rows);
        let t = |v: &[f32], d: i64| Tensor::from_slice(v).view([e, b, d]).to_device(self.device);
        [t(&r.obs, od), t(&r.action, ad), t(targets, od)]
    }

    /// A round of SPR: `epochs` passes over 80 % of every stored (s_t, a_t, s_{t+k}), each
    /// member on its own shuffle, their losses summed into one step of a fresh optimiser;
    /// then the objective and the projections' spread on the other 20 %.
    pub fn train(&mut self, replay: &ReplayBuffer, rng: &mut impl Rng) -> ReedStats {
        let started = std::time::Instant::now();
        let (train, valid) = split_at_random(replay.k_step_pairs(self.cfg.k_step), rng);
        let sample_epochs = self.sample_epochs(train.len());
        let expected_s = (self.trained.0 > 0.0).then_some(self.trained.1 / self.trained.0 * sample_epochs);
        let announced = expected_s.is_none_or(|s| s >= ANNOUNCE_AFTER.as_secs_f64());
        if announced {
            let about = expected_s.map_or(String::new(), |s| format!(", ~{}", reed_common::fmt_duration(s)));
            tracing::info!(
                "training REED's SPR task over {} transitions ({} epochs{about})",
                train.len() + valid.len(),
                self.cfg.epochs
            );
        }
        // On the CPU the step runs without libtorch (`reed_cpu`: the same function, ~3× faster
        // at these sizes); on a GPU through it.
        let members = self.nets.members as usize;
        let mut rows = [BatchRows::default(), BatchRows::default()];
        let mut stats = if self.device == Device::Cpu && self.cfg.engine == Engine::Auto {
            let mut cpu = CpuSpr::load(self);
            // (Its products on one thread whatever `device.threads` is: a second only slows them.)
            let stats = {
                let _one_thread = crate::blas::one_thread_here();
                cpu_epochs(&self.cfg, members, &mut cpu, replay, &train, rng)
            };
            cpu.store(self);
            stats
        } else {
            let mut opt = self.optimizer();
            run_epochs(&self.cfg, members, &train, rng, |idx, later, _b| {
                let [s, a, s2] = self.gather(replay, idx, later, &mut rows);
                self.step(&mut opt, &s, &a, &s2)
            })
        };
        self.finish_round(&mut stats, replay, &valid, sample_epochs, started.elapsed(), announced, &mut rows);
        stats
    }

    /// The sample-epochs a round over `train` pairs makes (every sample of the training share
    /// once an epoch; the step cap may stop it short): the unit of its expected duration.
    fn sample_epochs(&self, train: usize) -> f64 {
        let cap = self.cfg.max_steps_per_update.unwrap_or(usize::MAX);
        (train * self.cfg.epochs).min(cap.saturating_mul(self.cfg.batch_size)) as f64
    }

    /// A round's end, wherever its epochs ran: the objective and the spread on the held-out
    /// pairs `valid` (of `replay`), the duration kept for the next round's estimate, the log.
    #[allow(clippy::too_many_arguments)]
    fn finish_round(
        &mut self,
        stats: &mut ReedStats,
        replay: &ReplayBuffer,
        valid: &[(usize, usize)],
        sample_epochs: f64,
        took: std::time::Duration,
        announced: bool,
        rows: &mut [BatchRows; 2],
    ) {
        if !valid.is_empty() {
            let (valid_loss, spread) = self.evaluate(replay, valid, rows);
            (stats.valid_loss, stats.projection_spread) = (valid_loss, spread);
        }
        self.trained = (self.trained.0 + sample_epochs, self.trained.1 + took.as_secs_f64());
        if announced || took >= ANNOUNCE_AFTER {
            tracing::info!(
                "REED's SPR task trained in {} ({} steps; loss {:.4} -> {:.4}, held-out {:.4})",
                reed_common::fmt_duration(took.as_secs_f64()),
                stats.steps,
                stats.first_loss,
                stats.last_loss,
                stats.valid_loss
            );
        }
    }

    /// The objective on `pairs` in minibatches of the training size (every member on the
    /// same ones), and the projections' spread over up to 1024 of them.
    fn evaluate(&self, replay: &ReplayBuffer, pairs: &[(usize, usize)], rows: &mut [BatchRows; 2]) -> (f64, f64) {
        let e = self.nets.members as usize;
        let repeat = |ps: &[(usize, usize)], f: fn(&(usize, usize)) -> usize| -> Vec<usize> {
            (0..e).flat_map(|_| ps.iter().map(f)).collect()
        };
        tch::no_grad(|| {
            let (mut sum, mut batches) = (0.0, 0);
            for chunk in pairs.chunks(self.cfg.batch_size) {
                let [s, a, s2] = self.gather(replay, &repeat(chunk, |p| p.0), &repeat(chunk, |p| p.1), rows);
                sum += self.loss(&s, &a, &s2).double_value(&[]) / e as f64;
                batches += 1;
            }
            let some = &pairs[..pairs.len().min(1024)];
            let [_, _, s2] = self.gather(replay, &repeat(some, |p| p.0), &repeat(some, |p| p.1), rows);
            (sum / batches as f64, projection_spread(&self.nets.target(&s2)))
        })
    }

    /// Copies the SPR nets' state encoder, action encoder and trunk into the reward members
    /// (member m's slice into `member<m>.<layer>`); returns how many tensors were copied.
    pub fn copy_into(&self, ens: &mut RewardEnsemble) -> usize {
        self.copy_shared(ens, |spr, member| member.shallow_clone().copy_(&spr.view_as(member)))
    }

    /// The other way: the reward members' (fine-tuned) shared layers into the SPR nets, so the
    /// next SPR update continues from them — together the two copies act as one shared module.
    pub fn copy_from(&mut self, ens: &RewardEnsemble) -> usize {
        self.copy_shared(ens, |mut spr, member| spr.copy_(&member.view_as(&spr)))
    }

    /// `copy(member m's slice of an SPR tensor, the reward member's tensor)` for every tensor
    /// of the shared layers; returns how many pairs there were.
    fn copy_shared(&self, ens: &RewardEnsemble, copy: impl Fn(Tensor, &Tensor)) -> usize {
        let vars = ens.vs.variables();
        let mut copied = 0;
        tch::no_grad(|| {
            for (layer, l) in self.nets.shared() {
                for m in 0..self.nets.members {
                    let pairs = [("weight", Some(&l.ws)), ("bias", l.bs.as_ref())];
                    for (kind, spr) in pairs.into_iter().filter_map(|(k, t)| t.map(|t| (k, t))) {
                        copy(spr.get(m), &vars[&format!("member{m}.{layer}.{kind}")]);
                        copied += 1;
                    }
                }
            }
        });
        copied
    }
}

/// (s_t row, s_{t+k} row) pairs of the replay: what SPR trains on.
type Pairs = Vec<(usize, usize)>;

/// A round's pairs shuffled and split: [`TRAIN_SPLIT`] of them to train on, the rest held out.
fn split_at_random(mut pairs: Pairs, rng: &mut impl Rng) -> (Pairs, Pairs) {
    pairs.shuffle(rng);
    let n_train = ((pairs.len() as f64) * TRAIN_SPLIT) as usize;
    let valid = pairs.split_off(n_train);
    (pairs, valid)
}

/// The rows `idx` (member-major: E × B indices) of the buffer into `rows[0]`, and the
/// targets: the next observations of the rows `later` (k − 1 rows on; `idx` itself for k = 1,
/// read from `rows[0]`).
fn gather_rows<'r>(
    k_step: usize,
    replay: &ReplayBuffer,
    idx: &[usize],
    later: &[usize],
    rows: &'r mut [BatchRows; 2],
) -> (&'r BatchRows, &'r [f32]) {
    let [first, later_rows] = rows;
    replay.gather(idx, RewardColumn::True, first);
    if k_step == 1 {
        return (first, &first.next_obs);
    }
    replay.gather(later, RewardColumn::True, later_rows);
    (first, &later_rows.next_obs)
}

/// [`run_epochs`] over the `train` pairs of `replay`, each step reed's hand-written CPU one.
fn cpu_epochs(
    cfg: &ReedConfig,
    members: usize,
    cpu: &mut CpuSpr,
    replay: &ReplayBuffer,
    train: &[(usize, usize)],
    rng: &mut impl Rng,
) -> ReedStats {
    let mut rows = [BatchRows::default(), BatchRows::default()];
    run_epochs(cfg, members, train, rng, |idx, later, b| {
        let (r, targets) = gather_rows(cfg.k_step, replay, idx, later, &mut rows);
        cpu.step(&r.obs, &r.action, targets, b)
    })
}

/// A round's epochs over the `train` pairs: each epoch every member its own shuffle of them,
/// in minibatches of `batch_size` pairs a member, until `max_steps_per_update` steps if set.
/// `step(idx, later, b)` makes one optimiser step on the pairs' rows (member-major, `b` a
/// member) and returns its loss per member. The held-out fields are left NaN.
fn run_epochs(
    cfg: &ReedConfig,
    members: usize,
    train: &[(usize, usize)],
    rng: &mut impl Rng,
    mut step: impl FnMut(&[usize], &[usize], usize) -> f64,
) -> ReedStats {
    let cap = cfg.max_steps_per_update.unwrap_or(usize::MAX);
    let mut stats = ReedStats {
        steps: 0,
        first_loss: f64::NAN,
        last_loss: f64::NAN,
        valid_loss: f64::NAN,
        projection_spread: f64::NAN,
    };
    let mut orders: Vec<Vec<(usize, usize)>> = vec![train.to_vec(); members];
    let (mut idx, mut later) = (Vec::new(), Vec::new());
    let (mut epoch_sum, mut epoch_steps) = (0.0, 0);
    'epochs: for epoch in 0..cfg.epochs {
        for o in &mut orders {
            o.shuffle(rng);
        }
        let (mut sum, mut steps) = (0.0, 0);
        for start in (0..train.len()).step_by(cfg.batch_size) {
            if stats.steps >= cap {
                // The last epoch is the part of this one that ran, or (the cap met at an
                // epoch's start) the one before: never an epoch of no steps (a NaN).
                if steps > 0 {
                    (epoch_sum, epoch_steps) = (sum, steps);
                }
                break 'epochs;
            }
            let end = (start + cfg.batch_size).min(train.len());
            idx.clear();
            later.clear();
            for o in &orders {
                idx.extend(o[start..end].iter().map(|p| p.0));
                later.extend(o[start..end].iter().map(|p| p.1));
            }
            sum += step(&idx, &later, end - start);
            steps += 1;
            stats.steps += 1;
        }
        (epoch_sum, epoch_steps) = (sum, steps);
        if epoch == 0 {
            stats.first_loss = epoch_sum / epoch_steps.max(1) as f64;
        }
    }
    if epoch_steps > 0 {
        stats.last_loss = epoch_sum / epoch_steps as f64;
    }
    if stats.first_loss.is_nan() {
        stats.first_loss = stats.last_loss;
    }
    stats
}

/// √d · mean over dimensions of the std across the batch of the L2-normalised rows of
/// `[E, B, d]` (mean over members too).
pub fn projection_spread(y: &Tensor) -> f64 {
    let d = y.size()[2];
    let z = y / y.norm_scalaropt_dim(2, [2], true).clamp_min(1e-8);
    let std = z.std_correction(&[1i64][..], 0, false);
    std.mean(None).double_value(&[]) * (d as f64).sqrt()
}

/// The SPR networks; no optimiser state: every SPR round starts a fresh one (ml-reed builds
/// a new trainer per update).
impl Saveable for Reed {
    fn save(&self) -> Vec<(String, Tensor)> {
        vars("reed", &self.vs)
    }
    fn restore(&mut self, all: &[(String, Tensor)]) -> Result<(), StateError> {
        load_vars("reed", &mut self.vs, all)
    }
}
