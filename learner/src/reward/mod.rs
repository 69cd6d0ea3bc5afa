//! The preference-learned reward: an ensemble of reward networks trained with the
//! Bradley–Terry model on segment pairs (the paper's eq. 1–2, PEBBLE's `reward_model.py`).
//!
//!   P[σ1 ≻ σ0] = exp Σ_t r̂(s¹_t, a¹_t) / (exp Σ_t r̂(s⁰_t, a⁰_t) + exp Σ_t r̂(s¹_t, a¹_t))
//!   L = −E[(1 − y)·log P[σ0 ≻ σ1] + y·log P[σ1 ≻ σ0]],  y ∈ {0, ½, 1} (½ for Equal)
//!
//! Two architectures: PEBBLE's **base** net on concat(s, a), and the paper's **SAF** net,
//! which encodes state and action separately first so REED's SPR task can share the encoders.

use rand::Rng;
use rand::seq::SliceRandom;
use reed_common::Label;
use reed_common::config::Engine;
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::nets::{LinearInit, linear};
use crate::optim::Optim;
use crate::saveable::{Saveable, StateError, load_optimiser, load_vars, vars, with_prefix};
use cpu::{BoundEnsemble, CpuReward};

pub mod cpu;
mod defaults;
pub use defaults::reward_config;

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RewardArch {
    /// concat(s, a) → `layers` × (Linear(hidden) + LeakyReLU) → Linear(1) → tanh.
    Base,
    /// s → Linear(state_embed) + LeakyReLU; a → Linear(action_embed) + LeakyReLU; concat →
    /// `layers` × (Linear(hidden) + LeakyReLU) → Linear(1) → tanh.
    Saf { state_embed: i64, action_embed: i64 },
}

#[derive(Debug, Clone, PartialEq)]
pub struct RewardConfig {
    pub obs_dim: i64,
    pub act_dim: i64,
    pub arch: RewardArch,
    pub hidden: i64,
    pub layers: usize,
    pub members: usize,
    pub lr: f64,
    pub batch_size: usize,
    /// Epochs per round at most (B-Pref's `reward_update`).
    pub max_epochs: usize,
    /// Stop a round once mean train accuracy reaches this.
    pub stop_accuracy: f64,
    /// Who trains a CPU ensemble: reed's step (`reward/cpu.rs`) or libtorch's ops.
    pub engine: Engine,
}

impl RewardConfig {
    /// PEBBLE's reward model: 3 members of 3 × 256, Adam 3e-4, minibatch 128.
    pub fn pebble(obs_dim: i64, act_dim: i64, arch: RewardArch) -> RewardConfig {
        RewardConfig {
            obs_dim,
            act_dim,
            arch,
            hidden: 256,
            layers: 3,
            members: 3,
            lr: 3e-4,
            batch_size: 128,
            max_epochs: 200,
            stop_accuracy: 0.97,
            engine: Engine::Auto,
        }
    }
}

/// One member of the ensemble.
#[derive(Debug)]
pub struct RewardNet {
    state_encoder: Option<nn::Linear>,
    action_encoder: Option<nn::Linear>,
    trunk: Vec<nn::Linear>,
    head: nn::Linear,
}

impl RewardNet {
    pub fn new(p: &nn::Path, cfg: &RewardConfig) -> RewardNet {
        let init = LinearInit::TorchDefault;
        let (state_encoder, action_encoder, mut width) = match cfg.arch {
            RewardArch::Base => (None, None, cfg.obs_dim + cfg.act_dim),
            RewardArch::Saf { state_embed, action_embed } => (
                Some(linear(p / "state_encoder", cfg.obs_dim, state_embed, init)),
                Some(linear(p / "action_encoder", cfg.act_dim, action_embed, init)),
                state_embed + action_embed,
            ),
        };
        let trunk = (0..cfg.layers)
            .map(|i| {
                let l = linear(p / "trunk" / i.to_string(), width, cfg.hidden, init);
                width = cfg.hidden;
                l
            })
            .collect();
        RewardNet { state_encoder, action_encoder, trunk, head: linear(p / "head", width, 1, init) }
    }

    /// r̂(s, a) ∈ (−1, 1) for `[..., obs]` and `[..., act]`: `[..., 1]`.
    pub fn forward(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        let mut h = match (&self.state_encoder, &self.action_encoder) {
            (Some(se), Some(ae)) => Tensor::cat(&[se.forward(obs).leaky_relu(), ae.forward(act).leaky_relu()], -1),
            _ => Tensor::cat(&[obs, act], -1),
        };
        for l in &self.trunk {
            h = l.forward(&h).leaky_relu();
        }
        self.head.forward(&h).tanh()
    }
}

/// A labelled segment pair, as stored in the preference dataset.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Preference {
    /// `[len × obs_dim]` and `[len × act_dim]`, row-major, for σ0 and σ1.
    pub obs: [Vec<f32>; 2],
    pub act: [Vec<f32>; 2],
    pub label: Label,
}

/// A minibatch of pairs as tensors: obs `[B, 2, L, obs]`, act `[B, 2, L, act]`, target `[B]`.
pub struct PairBatch {
    pub obs: Tensor,
    pub act: Tensor,
    /// P[σ1 ≻ σ0]: 0, ½ or 1.
    pub target: Tensor,
}

/// The Bradley–Terry cross-entropy of one member on a batch, and how many of the batch's
/// strict preferences (targets 0 or 1) it ranks right.
pub fn bradley_terry_loss(net: &RewardNet, b: &PairBatch) -> (Tensor, i64) {
    // Σ_t r̂ over each segment: [B, 2].
    let returns = net.forward(&b.obs, &b.act).squeeze_dim(-1).sum_dim_intlist(-1, false, None);
    let log_p = returns.log_softmax(-1, None);
    let t = &b.target;
    let loss = -(log_p.select(1, 0) * (-t + 1.0) + log_p.select(1, 1) * t).mean(None);
    let strict = t.ne(0.5);
    let predicted_second = returns.select(1, 1).gt_tensor(&returns.select(1, 0));
    let right = predicted_second.eq_tensor(&t.gt(0.5)).logical_and(&strict).sum(Kind::Int64).int64_value(&[]);
    (loss, right)
}

/// What one round of reward training did.
#[derive(Debug, Clone, PartialEq)]
pub struct RewardTrainStats {
    pub epochs: usize,
    /// Mean over members of train accuracy on strict preferences in the last epoch.
    pub accuracy: f64,
    pub loss: f64,
}

pub struct RewardEnsemble {
    pub cfg: RewardConfig,
    pub vs: nn::VarStore,
    pub members: Vec<RewardNet>,
    pub opt: Optim,
    device: Device,
    /// The members bound for [`RewardEnsemble::predict`] on the CPU (their tensors shared:
    /// every write to them is in place, `copy_` or the optimiser's, so the binding holds).
    bound: std::sync::OnceLock<BoundEnsemble>,
}

impl RewardEnsemble {
    pub fn new(cfg: RewardConfig, device: Device) -> RewardEnsemble {
        let vs = nn::VarStore::new(device);
        let members = (0..cfg.members).map(|m| RewardNet::new(&(vs.root() / format!("member{m}")), &cfg)).collect();
        // One Adam over every member's parameters, as PEBBLE's reward model has.
        let opt = Optim::adam(&vs, cfg.lr, (0.9, 0.999));
        RewardEnsemble { cfg, vs, members, opt, device, bound: std::sync::OnceLock::new() }
    }

    /// The ensemble as safetensors, for PyTorch and anything else: PyTorch's names for the
    /// `nn.Linear`s (`member{m}.state_encoder.weight`, `member{m}.trunk.{i}.bias`,
    /// `member{m}.head.weight`, …) and the architecture in the header's metadata, so a
    /// module built from it (`examples/reward_model.py`) loads them with `load_state_dict`
    /// and predicts what [`RewardEnsemble::predict`] does: per member, LeakyReLU(0.01) after
    /// every layer but the head, tanh on the head, and the members' mean.
    pub fn to_safetensors(&self) -> Vec<u8> {
        let (state_embed, action_embed) = match self.cfg.arch {
            RewardArch::Base => (0, 0),
            RewardArch::Saf { state_embed, action_embed } => (state_embed, action_embed),
        };
        let meta = [
            ("format", "reed reward ensemble".to_string()),
            ("obs_dim", self.cfg.obs_dim.to_string()),
            ("act_dim", self.cfg.act_dim.to_string()),
            ("members", self.cfg.members.to_string()),
            ("layers", self.cfg.layers.to_string()),
            ("hidden", self.cfg.hidden.to_string()),
            ("state_embed", state_embed.to_string()),
            ("action_embed", action_embed.to_string()),
            ("activation", "leaky_relu(0.01)".to_string()),
            ("output", "tanh, members averaged".to_string()),
        ];
        let meta = meta.into_iter().map(|(k, v)| (k.to_string(), v)).collect();
        crate::nets::tensors_to_safetensors(self.vs.variables().into_iter().collect(), Some(meta))
            .expect("serialising f32 tensors")
    }

    /// The ensemble mean r̂(s, a) for `n` rows (row-major obs and actions): what relabelling
    /// writes into the replay buffer, and what every step stores. On the CPU it runs without
    /// libtorch (`BoundEnsemble::predict`: the same calls into MKL, libtorch's values to the bit),
    /// as the step's ~30 small ops cost far more in dispatch than in arithmetic.
    pub fn predict(&self, obs: &[f32], act: &[f32]) -> Vec<f32> {
        if self.on_reeds_cpu_step() {
            // Bound once: binding costs more than a one-row prediction.
            return self.bound.get_or_init(|| BoundEnsemble::bind(&self.vs, &self.cfg)).predict(obs, act);
        }
        self.predict_libtorch(obs, act)
    }

    /// Whether this ensemble trains and predicts through `reward_cpu` (a CPU ensemble under
    /// `Engine::Auto`) rather than libtorch's ops.
    fn on_reeds_cpu_step(&self) -> bool {
        self.device == Device::Cpu && self.cfg.engine == Engine::Auto
    }

    /// [`RewardEnsemble::predict`] through libtorch's ops.
    pub fn predict_libtorch(&self, obs: &[f32], act: &[f32]) -> Vec<f32> {
        let n = (obs.len() / self.cfg.obs_dim as usize) as i64;
        tch::no_grad(|| {
            let o = Tensor::from_slice(obs).view([n, self.cfg.obs_dim]).to_device(self.device);
            let a = Tensor::from_slice(act).view([n, self.cfg.act_dim]).to_device(self.device);
            let rs: Vec<Tensor> = self.members.iter().map(|m| m.forward(&o, &a)).collect();
            let mean = Tensor::stack(&rs, 0).mean_dim(0, false, None).view([-1]).to_device(Device::Cpu);
            Vec::<f32>::try_from(mean).expect("f32")
        })
    }

    /// Stacks pairs `idx` of `data` into a batch (Skip labels must not be in `data`).
    pub fn batch(&self, data: &[Preference], idx: &[usize]) -> PairBatch {
        let (b, od, ad) = (idx.len() as i64, self.cfg.obs_dim, self.cfg.act_dim);
        let len = (data[idx[0]].obs[0].len() as i64) / od;
        let mut obs = Vec::with_capacity((b * 2 * len * od) as usize);
        let mut act = Vec::with_capacity((b * 2 * len * ad) as usize);
        let mut target = Vec::with_capacity(idx.len());
        for &i in idx {
            let p = &data[i];
            for k in 0..2 {
                obs.extend_from_slice(&p.obs[k]);
                act.extend_from_slice(&p.act[k]);
            }
            target.push(p.label.target().expect("Skip labels are dropped before training") as f32);
        }
        PairBatch {
            obs: Tensor::from_slice(&obs).view([b, 2, len, od]).to_device(self.device),
            act: Tensor::from_slice(&act).view([b, 2, len, ad]).to_device(self.device),
            target: Tensor::from_slice(&target).to_device(self.device),
        }
    }

    /// One pass over `data`: every member sees its own shuffle, minibatch by minibatch; the
    /// members' losses are summed into one optimiser step (PEBBLE's `train_reward`).
    pub fn train_epoch(&mut self, data: &[Preference], rng: &mut impl Rng) -> (f64, f64) {
        let n = data.len();
        let orders: Vec<Vec<usize>> = (0..self.members.len())
            .map(|_| {
                let mut o: Vec<usize> = (0..n).collect();
                o.shuffle(rng);
                o
            })
            .collect();
        let strict = data.iter().filter(|p| p.label.target() != Some(0.5)).count().max(1);
        // On the CPU the step runs without libtorch (`reward_cpu`: the same function); on a
        // GPU through it.
        let mut cpu = self.on_reeds_cpu_step().then(|| CpuReward::bind(self));
        let (mut right, mut loss_sum, mut steps) = (vec![0i64; self.members.len()], 0.0, 0);
        for start in (0..n).step_by(self.cfg.batch_size) {
            let end = (start + self.cfg.batch_size).min(n);
            loss_sum += match cpu.as_mut() {
                Some(cpu) => {
                    let order: Vec<&[usize]> = orders.iter().map(|o| &o[start..end]).collect();
                    let st = cpu.minibatch(data, &order);
                    right.iter_mut().zip(&st.right).for_each(|(r, s)| *r += s);
                    self.opt.step_with(|name| cpu.grad(name));
                    st.loss
                }
                None => {
                    let mut losses = Vec::with_capacity(self.members.len());
                    for (m, net) in self.members.iter().enumerate() {
                        let b = self.batch(data, &orders[m][start..end]);
                        let (l, r) = bradley_terry_loss(net, &b);
                        losses.push(l);
                        right[m] += r;
                    }
                    let loss = Tensor::stack(&losses, 0).sum(None);
                    self.opt.zero_grad();
                    loss.backward();
                    self.opt.step();
                    loss.double_value(&[])
                }
            };
            steps += 1;
        }
        let acc = right.iter().map(|&r| r as f64 / strict as f64).sum::<f64>() / self.members.len() as f64;
        (acc, loss_sum / steps.max(1) as f64)
    }

    /// A round of reward learning: epochs until the mean train accuracy reaches
    /// `stop_accuracy`, or `max_epochs`. Skipped pairs must already be dropped.
    pub fn train(&mut self, data: &[Preference], rng: &mut impl Rng) -> RewardTrainStats {
        let mut stats = RewardTrainStats { epochs: 0, accuracy: 0.0, loss: f64::NAN };
        if data.is_empty() {
            return stats;
        }
        for epoch in 1..=self.cfg.max_epochs {
            let (acc, loss) = self.train_epoch(data, rng);
            stats = RewardTrainStats { epochs: epoch, accuracy: acc, loss };
            if acc >= self.cfg.stop_accuracy {
                break;
            }
        }
        stats
    }
}

/// Every member and the ensemble's optimiser.
impl Saveable for RewardEnsemble {
    fn save(&self) -> Vec<(String, Tensor)> {
        let mut t = vars("ens", &self.vs);
        t.extend(with_prefix("opt.ens", self.opt.state()));
        t
    }
    fn restore(&mut self, all: &[(String, Tensor)]) -> Result<(), StateError> {
        load_vars("ens", &mut self.vs, all)?;
        load_optimiser("opt.ens", &mut self.opt, all)
    }
}
