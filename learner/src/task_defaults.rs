//! The paper's per-task numbers (appendix Tables 4, 6 and 8) with a config's overrides applied.
//! Presets leave these keys absent, so each number lives here only.

use reed_common::config::{Algorithm, PebbleSection, PpoSection, RewardNet, RunConfig, SacSection};
use reed_envs::TaskName;

use crate::core::EnvDims;
use crate::ppo::PpoConfig;
use crate::reed::{ReedConfig, SprObjective, SprOptimizer};
use crate::reward::{RewardArch, RewardConfig};
use crate::sac::SacConfig;

/// Table 4's SAC for `task`, with the config's overrides applied.
pub fn sac_config(cfg: &RunConfig, task: TaskName, obs_dim: usize, act_dim: usize) -> SacConfig {
    let lr = match task {
        TaskName::WalkerWalk => 5e-4,
        TaskName::CheetahRun => 1e-3,
        TaskName::QuadrupedWalk => 1e-4,
        TaskName::PointMassReach => 1e-3,
        TaskName::ButtonPress | TaskName::SweepInto => 3e-4,
    };
    let s = &cfg.sac;
    let mut base = SacConfig::dmc(obs_dim as i64, act_dim as i64, s.lr.unwrap_or(lr));
    if task.is_metaworld() {
        // Table 4/8: 3 × 256 networks, batch 1024 for Meta-World.
        (base.hidden_dim, base.hidden_depth, base.batch_size) = (256, 3, 1024);
    }
    SacConfig {
        alpha_lr: s.alpha_lr.unwrap_or(base.alpha_lr),
        batch_size: s.batch_size.unwrap_or(base.batch_size),
        hidden_dim: s.hidden_dim.unwrap_or(base.hidden_dim),
        hidden_depth: s.hidden_depth.unwrap_or(base.hidden_depth),
        discount: s.discount.unwrap_or(base.discount),
        tau: s.tau.unwrap_or(base.tau),
        init_temperature: s.init_temperature.unwrap_or(base.init_temperature),
        critic_target_update_frequency: s.critic_target_update_frequency.unwrap_or(base.critic_target_update_frequency),
        actor_update_frequency: s.actor_update_frequency.unwrap_or(base.actor_update_frequency),
        precision: cfg.device.precision,
        engine: cfg.device.engine,
        ..base
    }
}

/// Table 4's PPO for `task` (and SB3's defaults where it is silent), with the config's
/// overrides applied.
pub fn ppo_config(cfg: &RunConfig, task: TaskName, obs_dim: usize, act_dim: usize) -> PpoConfig {
    // (batch, envs): Table 4 — batch 512 cheetah, 128 the others; 16 envs cheetah and
    // quadruped, 32 walker.
    let (batch, envs) = match task {
        TaskName::CheetahRun => (512, 16),
        TaskName::WalkerWalk => (128, 32),
        TaskName::QuadrupedWalk | TaskName::PointMassReach => (128, 16),
        // Table 4 lists sweep-into under both 8 and 32 envs and button-press under neither: we
        // take 8 for sweep-into and the common 16 for button-press.
        TaskName::SweepInto => (128, 8),
        TaskName::ButtonPress => (128, 16),
    };
    // Meta-World: lr 3e-4, 250-step rollouts.
    let (lr, rollout) = if task.is_metaworld() { (3e-4, 250) } else { (5e-5, 500) };
    let p = &cfg.ppo;
    PpoConfig {
        obs_dim: obs_dim as i64,
        act_dim: act_dim as i64,
        lr: p.lr.unwrap_or(lr),
        batch_size: p.batch_size.unwrap_or(batch),
        n_envs: p.n_envs.unwrap_or(envs),
        rollout: p.rollout.unwrap_or(rollout),
        epochs: p.epochs.unwrap_or(10),
        unsup_epochs: p.unsup_epochs.unwrap_or(50),
        clip: p.clip.unwrap_or(0.2),
        gae_lambda: p.gae_lambda.unwrap_or(0.92),
        discount: p.discount.unwrap_or(0.99),
        ent_coef: p.ent_coef.unwrap_or(0.0),
        vf_coef: p.vf_coef.unwrap_or(0.5),
        max_grad_norm: p.max_grad_norm.unwrap_or(0.5),
        hidden_dim: p.hidden_dim.unwrap_or(256),
        hidden_depth: p.hidden_depth.unwrap_or(3),
        normalize_obs: p.normalize_obs.unwrap_or(true),
    }
}

/// REED's settings for `task`: the config's, else the paper's Table 6.
pub fn reed_config(r: &reed_common::config::ReedSection, task: TaskName) -> ReedConfig {
    use reed_common::config::{SprObjective as O, SprOptimizer as Opt};
    // (optimizer, lr, epochs, batch)
    let (opt, lr, epochs, batch) = match task {
        TaskName::WalkerWalk | TaskName::CheetahRun => (Opt::Sgd, 1e-3, 20, 12),
        TaskName::QuadrupedWalk | TaskName::PointMassReach => (Opt::Adam, 1e-4, 20, 128),
        TaskName::ButtonPress => (Opt::Adam, 1e-4, 10, 128),
        TaskName::SweepInto => (Opt::Adam, 5e-5, 5, 256),
    };
    let heads = r.heads.unwrap_or_default();
    // Table 8's comparison units with the paper's heads; ml-reed's 256
    // (`self_future_consistency_comparison_hidden_size`, `train_REED.yaml`) with the official.
    let comparison = match task {
        _ if heads == reed_common::config::SprHeads::Official => 256,
        TaskName::WalkerWalk => 5,
        TaskName::CheetahRun | TaskName::PointMassReach => 4,
        TaskName::QuadrupedWalk => 10,
        TaskName::ButtonPress | TaskName::SweepInto => 5,
    };
    let objective = match r.objective {
        O::Simsiam => SprObjective::SimSiam,
        // NT-Xent temperature: 0.5 DMC, 0.1 Meta-World.
        O::Contrastive => SprObjective::Contrastive {
            temperature: r.temperature.unwrap_or(if task.is_metaworld() { 0.1 } else { 0.5 }),
        },
    };
    ReedConfig {
        objective,
        optimizer: match r.optimizer.unwrap_or(opt) {
            Opt::Sgd => SprOptimizer::Sgd,
            Opt::Adam => SprOptimizer::Adam,
        },
        lr: r.lr.unwrap_or(lr),
        epochs: r.epochs.unwrap_or(epochs),
        batch_size: r.batch_size.unwrap_or(batch),
        comparison_dim: r.comparison_dim.unwrap_or(comparison),
        heads,
        max_steps_per_update: r.max_steps_per_update,
        k_step: r.k_step.unwrap_or(if task == TaskName::SweepInto { 10 } else { 1 }),
        // (`[device]`'s, which the caller sets: `reed_config` sees only `[reed]`.)
        engine: reed_common::config::Engine::Auto,
    }
}

/// `cfg` with its policy learner's section (`[sac]` or `[ppo]`), its `[reed]` section and the
/// reward model's minibatch filled with the numbers the run will use (the task's defaults
/// where the config leaves a key absent): what `reed-learner resolve` prints.
pub fn resolved(cfg: &RunConfig, task: TaskName, obs_dim: usize, act_dim: usize) -> RunConfig {
    let mut out = cfg.clone();
    match cfg.algorithm {
        Algorithm::Sac => {
            let s = sac_config(cfg, task, obs_dim, act_dim);
            out.sac = SacSection {
                lr: Some(s.actor_lr),
                alpha_lr: Some(s.alpha_lr),
                batch_size: Some(s.batch_size),
                hidden_dim: Some(s.hidden_dim),
                hidden_depth: Some(s.hidden_depth),
                discount: Some(s.discount),
                tau: Some(s.tau),
                init_temperature: Some(s.init_temperature),
                critic_target_update_frequency: Some(s.critic_target_update_frequency),
                actor_update_frequency: Some(s.actor_update_frequency),
            };
        }
        Algorithm::Ppo => {
            let p = ppo_config(cfg, task, obs_dim, act_dim);
            out.ppo = PpoSection {
                lr: Some(p.lr),
                batch_size: Some(p.batch_size),
                n_envs: Some(p.n_envs),
                rollout: Some(p.rollout),
                epochs: Some(p.epochs),
                unsup_epochs: Some(p.unsup_epochs),
                clip: Some(p.clip),
                gae_lambda: Some(p.gae_lambda),
                discount: Some(p.discount),
                ent_coef: Some(p.ent_coef),
                vf_coef: Some(p.vf_coef),
                max_grad_norm: Some(p.max_grad_norm),
                hidden_dim: Some(p.hidden_dim),
                hidden_depth: Some(p.hidden_depth),
                normalize_obs: Some(p.normalize_obs),
            };
        }
    }
    if let Some(p) = out.pebble.as_mut() {
        p.reward_train_batch = Some(p.reward_train_batch.unwrap_or(p.reward_batch));
    }
    if let Some(r) = &cfg.reed {
        use reed_common::config::SprOptimizer as Opt;
        let c = reed_config(r, task);
        out.reed = Some(reed_common::config::ReedSection {
            objective: r.objective,
            temperature: match c.objective {
                SprObjective::Contrastive { temperature } => Some(temperature),
                SprObjective::SimSiam => None,
            },
            optimizer: Some(match c.optimizer {
                SprOptimizer::Sgd => Opt::Sgd,
                SprOptimizer::Adam => Opt::Adam,
            }),
            lr: Some(c.lr),
            epochs: Some(c.epochs),
            batch_size: Some(c.batch_size),
            comparison_dim: Some(c.comparison_dim),
            heads: Some(c.heads),
            max_steps_per_update: c.max_steps_per_update,
            k_step: Some(c.k_step),
        });
    }
    out
}

/// The reward ensemble's shape and training as a `[pebble]` section and the task say.
pub fn reward_config(p: &PebbleSection, task: TaskName, dims: EnvDims) -> RewardConfig {
    let arch = match p.reward_net {
        RewardNet::Base => RewardArch::Base,
        RewardNet::Saf => {
            // Table 8's SAF embedding sizes.
            let (state_embed, action_embed) = p.embed.unwrap_or(match task {
                TaskName::WalkerWalk => (20, 10),
                TaskName::CheetahRun => (17, 6),
                TaskName::QuadrupedWalk => (78, 12),
                TaskName::PointMassReach => (4, 2),
                TaskName::ButtonPress | TaskName::SweepInto => (30, 4),
            });
            RewardArch::Saf { state_embed, action_embed }
        }
    };
    RewardConfig {
        lr: p.reward_lr,
        max_epochs: p.reward_update,
        batch_size: p.reward_train_batch.unwrap_or(p.reward_batch),
        ..RewardConfig::pebble(dims.obs_dim as i64, dims.act_dim as i64, arch)
    }
}
