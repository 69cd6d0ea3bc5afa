//! Soft Actor-Critic as in B-Pref's `agent/sac.py` (Haarnoja et al. 2018; hyper-parameters of
//! the REED paper's Table 4): clipped double-Q, learned temperature with target entropy −|A|,
//! the critic target updated every 2 steps by Polyak averaging.
//!
//! One update, for a batch (s, a, r, s', d) with d = 1 unless the episode *terminated*:
//!
//!   a' ~ π(·|s'),            V(s') = min(Q̄₁, Q̄₂)(s', a') − α·log π(a'|s')
//!   y = r + γ·d·V(s')        L_Q = ‖Q₁(s, a) − y‖² + ‖Q₂(s, a) − y‖²        (MSE, each)
//!   ã ~ π(·|s),              L_π = mean(α·log π(ã|s) − min(Q₁, Q₂)(s, ã))   (every `actor_update_frequency`)
//!                            L_α = mean(α·(−log π(ã|s) − H̄))               (H̄ = −|A|)
//!   every `critic_target_update_frequency` steps: θ̄ ← τ·θ + (1 − τ)·θ̄

use tch::nn;
use tch::{Device, Kind, Tensor};

use reed_common::config::{Engine, Precision};

use crate::nets::{Actor, DoubleQ, tensors_to_safetensors};
use crate::optim::Optim;
use crate::saveable::{Saveable, StateError, load_optimiser, load_vars, vars, with_prefix};

pub mod cpu;
mod defaults;
pub use defaults::sac_config;

#[derive(Debug, Clone, PartialEq)]
pub struct SacConfig {
    pub obs_dim: i64,
    pub act_dim: i64,
    /// Hidden width and depth of actor and critics: 1024 × 2 (DMC), 256 × 3 (Meta-World).
    pub hidden_dim: i64,
    pub hidden_depth: usize,
    pub actor_lr: f64,
    pub critic_lr: f64,
    /// B-Pref keeps its default 1e-4 here whatever the task's actor/critic rate.
    pub alpha_lr: f64,
    pub betas: (f64, f64),
    pub batch_size: usize,
    pub discount: f64,
    pub tau: f64,
    pub critic_target_update_frequency: u64,
    pub actor_update_frequency: u64,
    pub init_temperature: f64,
    pub learnable_temperature: bool,
    pub log_std_bounds: (f64, f64),
    pub precision: Precision,
    /// `Auto`: [`Sac::update`] runs `sac_cpu` where it applies.
    pub engine: Engine,
}

impl SacConfig {
    /// Table 4's SAC for a DMC task with the given learning rate (walker 5e-4, cheetah 1e-3,
    /// quadruped 1e-4).
    pub fn dmc(obs_dim: i64, act_dim: i64, lr: f64) -> SacConfig {
        SacConfig {
            obs_dim,
            act_dim,
            hidden_dim: 1024,
            hidden_depth: 2,
            actor_lr: lr,
            critic_lr: lr,
            alpha_lr: 1e-4,
            betas: (0.9, 0.999),
            batch_size: 512,
            discount: 0.99,
            tau: 5e-3,
            critic_target_update_frequency: 2,
            actor_update_frequency: 1,
            init_temperature: 0.1,
            learnable_temperature: true,
            log_std_bounds: (-5.0, 2.0),
            precision: Precision::F32,
            engine: Engine::Auto,
        }
    }
}

impl SacConfig {
    /// Table 4's SAC for Meta-World: 3 × 256 networks, batch 1024, lr 3e-4.
    pub fn metaworld(obs_dim: i64, act_dim: i64) -> SacConfig {
        SacConfig { hidden_dim: 256, hidden_depth: 3, batch_size: 1024, ..SacConfig::dmc(obs_dim, act_dim, 3e-4) }
    }
}

/// A batch of transitions as `[batch, ·]` tensors on the learner's device.
pub struct Batch {
    pub obs: Tensor,
    pub action: Tensor,
    /// `[batch, 1]`: the reward SAC trains on (predicted, or true for the baseline).
    pub reward: Tensor,
    pub next_obs: Tensor,
    /// `[batch, 1]`: 0 where the episode terminated, 1 otherwise (time limits bootstrap).
    pub not_done: Tensor,
}

/// What one update measured.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateStats {
    pub critic_loss: f64,
    pub actor_loss: Option<f64>,
    pub alpha_loss: Option<f64>,
    pub alpha: f64,
    pub entropy: Option<f64>,
    /// Whether this update soft-updated the target critic.
    pub target_updated: bool,
}

pub struct Sac {
    pub cfg: SacConfig,
    device: Device,
    pub actor_vs: nn::VarStore,
    pub actor: Actor,
    pub critic_vs: nn::VarStore,
    pub critic: DoubleQ,
    pub target_vs: nn::VarStore,
    pub critic_target: DoubleQ,
    pub alpha_vs: nn::VarStore,
    pub log_alpha: Tensor,
    pub actor_opt: Optim,
    pub critic_opt: Optim,
    pub alpha_opt: Optim,
    target_entropy: f64,
    /// The actor bound for acting on reed's CPU path (`sac_cpu::ActingPolicy`), bound at the
    /// first draw: binding costs more than a draw.
    acting: std::sync::OnceLock<cpu::ActingPolicy>,
    /// The actor file's self-description (`reed_common::policy::ActorHeader`), built once:
    /// it goes with every policy update.
    actor_header: reed_common::policy::ActorHeader,
    /// `sac_cpu` runs the twin critics' passes on two threads ([`Sac::run_critics_apart`]).
    critics_apart: bool,
}

fn adam(vs: &nn::VarStore, lr: f64, betas: (f64, f64)) -> Optim {
    Optim::adam(vs, lr, betas)
}

impl Sac {
    pub fn new(cfg: SacConfig, device: Device) -> Sac {
        let actor_vs = nn::VarStore::new(device);
        let actor = Actor::with_precision(
            &actor_vs.root(),
            cfg.obs_dim,
            cfg.act_dim,
            cfg.hidden_dim,
            cfg.hidden_depth,
            cfg.log_std_bounds,
            cfg.precision,
        );
        let (critic_vs, critic, target_vs, critic_target) = Self::fresh_critics(&cfg, device);
        let alpha_vs = nn::VarStore::new(device);
        let log_alpha = alpha_vs.root().var("log_alpha", &[], nn::Init::Const(cfg.init_temperature.ln()));
        let actor_opt = adam(&actor_vs, cfg.actor_lr, cfg.betas);
        let critic_opt = adam(&critic_vs, cfg.critic_lr, cfg.betas);
        let alpha_opt = adam(&alpha_vs, cfg.alpha_lr, cfg.betas);
        let target_entropy = -(cfg.act_dim as f64);
        let actor_header = reed_common::policy::ActorHeader {
            kind: reed_common::policy::ActorKind::Sac { log_std_bounds: cfg.log_std_bounds },
            obs_dim: cfg.obs_dim as usize,
            act_dim: cfg.act_dim as usize,
            hidden: cfg.hidden_dim as usize,
            depth: cfg.hidden_depth,
            task: None,
            reed_commit: None,
        };
        Sac {
            cfg,
            device,
            actor_vs,
            actor,
            critic_vs,
            critic,
            target_vs,
            critic_target,
            alpha_vs,
            log_alpha,
            actor_opt,
            critic_opt,
            alpha_opt,
            target_entropy,
            acting: std::sync::OnceLock::new(),
            actor_header,
            critics_apart: false,
        }
    }

    /// With `apart`, the CPU update (`sac_cpu`) runs Q₁'s and Q₂'s passes, and the actor's two
    /// forward passes, on two threads, each product on one MKL thread: the update one thread
    /// makes, bit for bit, whatever holds the cores (`device.threads ≥ 2`, `core::device`).
    /// Unlike MKL's own threads, it needs no fixed count of free cores to stay repeatable, so
    /// it soaks up a core that REED's SPR task beside SAC leaves idle.
    pub fn run_critics_apart(&mut self, apart: bool) {
        self.critics_apart = apart;
    }

    /// Names the run's task and the build's commit in the actor file's header (`task`,
    /// `reed_commit`).
    pub fn set_task(&mut self, task: &str, commit: &str) {
        (self.actor_header.task, self.actor_header.reed_commit) = (Some(task.to_string()), Some(commit.to_string()));
    }

    fn fresh_critics(cfg: &SacConfig, device: Device) -> (nn::VarStore, DoubleQ, nn::VarStore, DoubleQ) {
        let critic_vs = nn::VarStore::new(device);
        let critic =
            DoubleQ::new(&critic_vs.root(), cfg.obs_dim, cfg.act_dim, cfg.hidden_dim, cfg.hidden_depth, cfg.precision);
        let mut target_vs = nn::VarStore::new(device);
        let critic_target =
            DoubleQ::new(&target_vs.root(), cfg.obs_dim, cfg.act_dim, cfg.hidden_dim, cfg.hidden_depth, cfg.precision);
        target_vs.copy(&critic_vs).expect("same architecture");
        target_vs.freeze();
        (critic_vs, critic, target_vs, critic_target)
    }

    pub fn device(&self) -> Device {
        self.device
    }

    pub fn alpha(&self) -> Tensor {
        self.log_alpha.exp()
    }

    /// PEBBLE resets the critic (and its target and optimiser) after the first feedback round,
    /// keeping the actor and the temperature.
    pub fn reset_critic(&mut self) {
        let (critic_vs, critic, target_vs, critic_target) = Self::fresh_critics(&self.cfg, self.device);
        self.critic_opt = adam(&critic_vs, self.cfg.critic_lr, self.cfg.betas);
        (self.critic_vs, self.critic, self.target_vs, self.critic_target) =
            (critic_vs, critic, target_vs, critic_target);
    }

    /// The critic loss for next-action noise `noise` (`[batch, act_dim]` standard normal).
    pub fn critic_loss(&self, b: &Batch, noise: &Tensor) -> Tensor {
        let target_q = tch::no_grad(|| {
            let next = self.actor.sample_with_noise(&b.next_obs, noise);
            let (q1, q2) = self.critic_target.forward(&b.next_obs, &next.action);
            let target_v = q1.minimum(&q2) - self.alpha() * next.log_prob;
            &b.reward + &b.not_done * self.cfg.discount * target_v
        });
        let (q1, q2) = self.critic.forward(&b.obs, &b.action);
        q1.mse_loss(&target_q, tch::Reduction::Mean) + q2.mse_loss(&target_q, tch::Reduction::Mean)
    }

    /// The actor loss and the temperature loss, for action noise `noise`. The actor loss
    /// reaches the critic's parameters too; the critic's optimiser zeroes those before its step.
    pub fn actor_and_alpha_loss(&self, obs: &Tensor, noise: &Tensor) -> (Tensor, Tensor, Tensor) {
        let s = self.actor.sample_with_noise(obs, noise);
        let (q1, q2) = self.critic.forward(obs, &s.action);
        let alpha = self.alpha();
        let actor_loss = (alpha.detach() * &s.log_prob - q1.minimum(&q2)).mean(None);
        let alpha_loss = (&alpha * (-&s.log_prob - self.target_entropy).detach()).mean(None);
        (actor_loss, alpha_loss, s.log_prob)
    }

    /// One SAC update at environment step `step` (B-Pref's `update` with gradient_update = 1):
    /// on the CPU by `sac_cpu` (the same function without libtorch's per-op overhead),
    /// elsewhere by [`Sac::update_libtorch`].
    pub fn update(&mut self, b: &Batch, step: u64) -> UpdateStats {
        if !self.cpu_step() {
            return self.update_libtorch(b, step);
        }
        // The noise is drawn as `update_libtorch` draws it: a seed draws the same stream.
        let noise = Tensor::randn([b.obs.size()[0], self.cfg.act_dim], (Kind::Float, self.device));
        let noise_actor = step.is_multiple_of(self.cfg.actor_update_frequency).then(|| noise.randn_like());
        cpu::update(self, b, step, &noise, noise_actor.as_ref())
    }

    /// Whether [`Sac::update`] runs `sac_cpu`: a CPU learner with the `auto` engine (CUDA
    /// stays libtorch's).
    fn cpu_step(&self) -> bool {
        self.device == Device::Cpu && self.cfg.engine == Engine::Auto
    }

    /// [`Sac::update`] through libtorch's autograd and ops.
    pub fn update_libtorch(&mut self, b: &Batch, step: u64) -> UpdateStats {
        let noise = Tensor::randn([b.obs.size()[0], self.cfg.act_dim], (Kind::Float, self.device));
        let critic_loss = self.critic_loss(b, &noise);
        self.critic_opt.zero_grad();
        critic_loss.backward();
        self.critic_opt.step();
        let mut stats = UpdateStats { critic_loss: critic_loss.double_value(&[]), ..Default::default() };

        if step.is_multiple_of(self.cfg.actor_update_frequency) {
            let noise = noise.randn_like();
            let (actor_loss, alpha_loss, log_prob) = self.actor_and_alpha_loss(&b.obs, &noise);
            self.actor_opt.zero_grad();
            actor_loss.backward();
            self.actor_opt.step();
            stats.actor_loss = Some(actor_loss.double_value(&[]));
            stats.entropy = Some(-log_prob.mean(None).double_value(&[]));
            if self.cfg.learnable_temperature {
                self.alpha_opt.zero_grad();
                alpha_loss.backward();
                self.alpha_opt.step();
                stats.alpha_loss = Some(alpha_loss.double_value(&[]));
            }
        }
        if step.is_multiple_of(self.cfg.critic_target_update_frequency) {
            crate::nets::soft_update(&self.critic_vs, &mut self.target_vs, self.cfg.tau);
            stats.target_updated = true;
        }
        stats.alpha = self.alpha().double_value(&[]);
        stats
    }

    /// B-Pref's `update_after_reset`: `n` updates on batches from `batch`, counted by their own
    /// index rather than the env step — the actor and α every `actor_update_frequency`-th,
    /// the target every `critic_target_update_frequency`-th (`index % 2 == 0`: 50 of 100).
    /// Returns the last update's stats and how many soft-updated the target.
    pub fn update_after_reset(&mut self, n: u64, mut batch: impl FnMut() -> Batch) -> (UpdateStats, u64) {
        let (mut last, mut target_updates) = (UpdateStats::default(), 0);
        for index in 0..n {
            last = self.update(&batch(), index);
            target_updates += u64::from(last.target_updated);
        }
        (last, target_updates)
    }

    /// The actor's weights as safetensors, for actors' pure-Rust inference, with the actor's
    /// description in the header (`reed_common::policy::ActorHeader`): among it the log-std
    /// clamp it was trained with (`LOG_STD_BOUNDS_KEY`), so whatever acts with them clamps the
    /// same.
    pub fn actor_weights(&self) -> Vec<u8> {
        tensors_to_safetensors(self.actor_vs.variables().into_iter().collect(), Some(self.actor_header.to_metadata()))
            .expect("serialising f32 tensors")
    }

    /// Acting for one observation: the tanh-mean (`sample = false`) or a sample. On reed's CPU
    /// path in f32, `sac_cpu::ActingPolicy`'s draw, libtorch's values to the bit.
    pub fn act(&self, obs: &[f32], sample: bool) -> Vec<f32> {
        if self.cpu_step() && self.cfg.precision == Precision::F32 {
            return self.acting.get_or_init(|| cpu::ActingPolicy::bind(self)).act(obs, sample);
        }
        self.act_libtorch(obs, sample)
    }

    /// [`Sac::act`] through libtorch's ops.
    pub fn act_libtorch(&self, obs: &[f32], sample: bool) -> Vec<f32> {
        tch::no_grad(|| {
            let o = Tensor::from_slice(obs).to_device(self.device).view([1, self.cfg.obs_dim]);
            let a = if sample { self.actor.sample_action(&o) } else { self.actor.mean_action(&o) };
            Vec::<f32>::try_from(a.view([-1]).to_device(Device::Cpu)).expect("f32 action")
        })
    }
}

/// SAC's four networks and three optimisers, under the names every checkpoint has used.
impl Saveable for Sac {
    fn save(&self) -> Vec<(String, Tensor)> {
        let mut t = vars("sac.actor", &self.actor_vs);
        t.extend(vars("sac.critic", &self.critic_vs));
        t.extend(vars("sac.target", &self.target_vs));
        t.extend(vars("sac.alpha", &self.alpha_vs));
        t.extend(with_prefix("opt.actor", self.actor_opt.state()));
        t.extend(with_prefix("opt.critic", self.critic_opt.state()));
        t.extend(with_prefix("opt.alpha", self.alpha_opt.state()));
        t
    }
    fn restore(&mut self, all: &[(String, Tensor)]) -> Result<(), StateError> {
        load_vars("sac.actor", &mut self.actor_vs, all)?;
        load_vars("sac.critic", &mut self.critic_vs, all)?;
        load_vars("sac.target", &mut self.target_vs, all)?;
        load_vars("sac.alpha", &mut self.alpha_vs, all)?;
        load_optimiser("opt.actor", &mut self.actor_opt, all)?;
        load_optimiser("opt.critic", &mut self.critic_opt, all)?;
        load_optimiser("opt.alpha", &mut self.alpha_opt, all)
    }
}
