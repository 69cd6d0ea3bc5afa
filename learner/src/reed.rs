//! REED: a self-supervised next-state (SPR) task over every transition, whose state encoder,
//! action encoder and trunk the SAF reward net then starts from (paper §3, appendix B).
//!
//!   z_s = f_s(s), z_a = f_a(a), z_sa = f_sa([z_s, z_a])          (shared with the reward net)
//!   ŷ = h_pre(h_pro(g_d(z_sa)))                                  (g_d, h_pro, h_pre: linear;
//!                                                                 h_pro a bottleneck)
//!   y = sg(h_pro(f_s(s')))                                       (target: no gradient)
//!   SimSiam:     L = −cos(ŷ, y)
//!   Contrastive: NT-Xent over the 2B L2-normalised {ŷ_i, y_i}, the positive of ŷ_i being y_i.
//!
//! One SPR net per ensemble member. Before each feedback round the SPR nets train on
//! (s, a, s′) from the whole replay buffer; their shared layers are then copied into the
//! reward members, which preference training fine-tunes.

use rand::Rng;
use rand::seq::SliceRandom;
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::nets::{LinearInit, linear};
use crate::optim::Optim;
use crate::replay::{BatchRows, ReplayBuffer, RewardColumn};
use crate::reward::{RewardArch, RewardConfig, RewardEnsemble};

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
    /// Width of the projection bottleneck where ŷ and y are compared (Table 8's "comparison
    /// units": 5 walker, 4 cheetah, 10 quadruped, 5 Meta-World).
    pub comparison_dim: i64,
    /// Gradient steps per update at most (off in the paper presets: 20 epochs over a 500k
    /// buffer at batch 12 is ~800k steps).
    pub max_steps_per_update: Option<usize>,
    /// How far ahead the target is: y = sg(h_pro(f_s(s_{t+k}))) (1: the next state; sweep-into
    /// 10). Pairs with k > 1 come from completed episodes.
    pub k_step: usize,
}

/// −cos(ŷ, y) averaged over the batch (y is a target: detach it first).
pub fn negative_cosine(y_hat: &Tensor, y: &Tensor) -> Tensor {
    -Tensor::cosine_similarity(y_hat, y, 1, 1e-8).mean(None)
}

/// NT-Xent (SimCLR) over the 2B L2-normalised vectors [ŷ; y]: for every vector, softmax over
/// the 2B − 1 others with temperature τ, the positive being its partner (ŷ_i ↔ y_i).
pub fn nt_xent(y_hat: &Tensor, y: &Tensor, temperature: f64) -> Tensor {
    let b = y_hat.size()[0];
    let z = Tensor::cat(&[y_hat, y], 0);
    let z = &z / z.norm_scalaropt_dim(2, [1], true).clamp_min(1e-8);
    let sim = z.matmul(&z.tr()) / temperature;
    // A vector is not its own candidate.
    let eye = Tensor::eye(2 * b, (Kind::Bool, y_hat.device()));
    let sim = sim.masked_fill(&eye, f64::NEG_INFINITY);
    let partner = Tensor::cat(
        &[
            Tensor::arange_start(b, 2 * b, (Kind::Int64, y_hat.device())),
            Tensor::arange(b, (Kind::Int64, y_hat.device())),
        ],
        0,
    );
    // (tch's `cross_entropy_for_logits` would compute in f32 whatever the input.)
    -sim.log_softmax(-1, None).gather(1, &partner.unsqueeze(1), false).mean(None)
}

/// One SPR network; its `state_encoder`, `action_encoder` and `trunk` mirror a SAF member's.
#[derive(Debug)]
pub struct SprNet {
    state_encoder: nn::Linear,
    action_encoder: nn::Linear,
    trunk: Vec<nn::Linear>,
    predictor: nn::Linear,
    projector: nn::Linear,
    head: nn::Linear,
}

impl SprNet {
    pub fn new(p: &nn::Path, cfg: &RewardConfig, comparison_dim: i64) -> SprNet {
        let RewardArch::Saf { state_embed, action_embed } = cfg.arch else {
            panic!("REED shares the SAF reward net's encoders: the reward net must be SAF")
        };
        let init = LinearInit::TorchDefault;
        let mut width = state_embed + action_embed;
        let trunk = (0..cfg.layers)
            .map(|i| {
                let l = linear(p / "trunk" / i.to_string(), width, cfg.hidden, init);
                width = cfg.hidden;
                l
            })
            .collect();
        SprNet {
            state_encoder: linear(p / "state_encoder", cfg.obs_dim, state_embed, init),
            action_encoder: linear(p / "action_encoder", cfg.act_dim, action_embed, init),
            trunk,
            predictor: linear(p / "next_state_predictor", cfg.hidden, state_embed, init),
            // The paper's text: a bottleneck projection, then a prediction head on it.
            projector: linear(p / "next_state_projector", state_embed, comparison_dim, init),
            head: linear(p / "consistency_predictor", comparison_dim, comparison_dim, init),
        }
    }

    /// ŷ = h_pre(h_pro(g_d(f_sa([f_s(s), f_a(a)])))).
    pub fn predict(&self, s: &Tensor, a: &Tensor) -> Tensor {
        let z =
            Tensor::cat(&[self.state_encoder.forward(s).leaky_relu(), self.action_encoder.forward(a).leaky_relu()], -1);
        let z_sa = self.trunk.iter().fold(z, |h, l| l.forward(&h).leaky_relu());
        self.head.forward(&self.projector.forward(&self.predictor.forward(&z_sa)))
    }

    /// y = sg(h_pro(f_s(s′))): computed without gradient.
    pub fn target(&self, s_next: &Tensor) -> Tensor {
        tch::no_grad(|| self.projector.forward(&self.state_encoder.forward(s_next).leaky_relu()))
    }
}

/// What one REED update did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReedStats {
    pub steps: usize,
    pub first_loss: f64,
    pub last_loss: f64,
}

pub struct Reed {
    pub cfg: ReedConfig,
    pub vs: nn::VarStore,
    pub nets: Vec<SprNet>,
    pub opt: Optim,
    device: Device,
}

impl Reed {
    pub fn new(cfg: ReedConfig, reward: &RewardConfig, device: Device) -> Reed {
        let vs = nn::VarStore::new(device);
        let nets = (0..reward.members)
            .map(|m| SprNet::new(&(vs.root() / format!("member{m}")), reward, cfg.comparison_dim))
            .collect();
        let opt = match cfg.optimizer {
            SprOptimizer::Sgd => Optim::sgd(&vs, cfg.lr),
            SprOptimizer::Adam => Optim::adam(&vs, cfg.lr, (0.9, 0.999)),
        };
        Reed { cfg, vs, nets, opt, device }
    }

    /// The configured objective between predictions ŷ and targets y.
    pub fn objective(&self, y_hat: &Tensor, y: &Tensor) -> Tensor {
        match self.cfg.objective {
            SprObjective::SimSiam => negative_cosine(y_hat, y),
            SprObjective::Contrastive { temperature } => nt_xent(y_hat, y, temperature),
        }
    }

    pub fn loss(&self, net: &SprNet, s: &Tensor, a: &Tensor, s_next: &Tensor) -> Tensor {
        self.objective(&net.predict(s, a), &net.target(s_next))
    }

    /// One optimiser step on a batch: every member's loss, summed. Returns the mean loss.
    pub fn step(&mut self, s: &Tensor, a: &Tensor, s_next: &Tensor) -> f64 {
        let losses: Vec<Tensor> = self.nets.iter().map(|net| self.loss(net, s, a, s_next)).collect();
        let loss = Tensor::stack(&losses, 0).sum(None);
        self.opt.zero_grad();
        loss.backward();
        self.opt.step();
        loss.double_value(&[]) / self.nets.len() as f64
    }

    /// `epochs` passes over every stored (s_t, a_t, s_{t+k}) (one shuffle per epoch, all
    /// members on the same minibatch, their losses summed into one step), capped by
    /// `max_steps_per_update`.
    pub fn train(&mut self, replay: &ReplayBuffer, rng: &mut impl Rng) -> ReedStats {
        let (od, ad) = (replay.obs_dim() as i64, replay.act_dim() as i64);
        let cap = self.cfg.max_steps_per_update.unwrap_or(usize::MAX);
        let mut stats = ReedStats { steps: 0, first_loss: f64::NAN, last_loss: f64::NAN };
        let (mut rows, mut later_rows) = (BatchRows::default(), BatchRows::default());
        let mut order = replay.k_step_pairs(self.cfg.k_step);
        let (mut firsts, mut laters) = (Vec::new(), Vec::new());
        'epochs: for _ in 0..self.cfg.epochs {
            order.shuffle(rng);
            for chunk in order.chunks(self.cfg.batch_size) {
                if stats.steps >= cap {
                    break 'epochs;
                }
                firsts.clear();
                laters.clear();
                firsts.extend(chunk.iter().map(|p| p.0));
                laters.extend(chunk.iter().map(|p| p.1));
                replay.gather(&firsts, RewardColumn::True, &mut rows);
                // s_{t+k} is the next observation of the row k − 1 steps later (itself for k = 1).
                let targets = if self.cfg.k_step == 1 {
                    &rows.next_obs
                } else {
                    replay.gather(&laters, RewardColumn::True, &mut later_rows);
                    &later_rows.next_obs
                };
                let b = chunk.len() as i64;
                let t = |v: &[f32], d: i64| Tensor::from_slice(v).view([b, d]).to_device(self.device);
                let (s, a, s2) = (t(&rows.obs, od), t(&rows.action, ad), t(targets, od));
                let l = self.step(&s, &a, &s2);
                if stats.steps == 0 {
                    stats.first_loss = l;
                }
                stats.last_loss = l;
                stats.steps += 1;
            }
        }
        stats
    }

    /// Copies each SPR net's state encoder, action encoder and trunk into the matching reward
    /// member (same parameter names); returns how many tensors were copied.
    pub fn copy_into(&self, ens: &mut RewardEnsemble) -> usize {
        copy_shared(&self.vs, &ens.vs)
    }

    /// The other way: the reward members' (fine-tuned) shared layers into the SPR nets, so the
    /// next SPR update continues from them — together the two copies act as one shared module.
    pub fn copy_from(&mut self, ens: &RewardEnsemble) -> usize {
        copy_shared(&ens.vs, &self.vs)
    }
}

/// Copies the tensors named `member<m>.{state_encoder,action_encoder,trunk}.*` from `src` to
/// the same names in `dst`.
fn copy_shared(src: &nn::VarStore, dst: &nn::VarStore) -> usize {
    let dst = dst.variables();
    let mut copied = 0;
    tch::no_grad(|| {
        for (name, s) in src.variables() {
            let shared = ["state_encoder", "action_encoder", "trunk"].iter().any(|p| name.split('.').nth(1) == Some(p));
            if let (true, Some(d)) = (shared, dst.get(&name)) {
                d.shallow_clone().copy_(&s);
                copied += 1;
            }
        }
    });
    copied
}
