//! Table 4's PPO for each task (and SB3's defaults where it is silent), with a config's `[ppo]`
//! overrides applied. Presets leave these keys absent, so each number lives here only.

use reed_common::config::RunConfig;
use reed_envs::TaskName;

use super::PpoConfig;

/// Table 4's PPO for `task` (and SB3's defaults where it is silent), with the config's
/// overrides applied.
pub fn ppo_config(cfg: &RunConfig, task: TaskName, obs_dim: usize, act_dim: usize) -> PpoConfig {
    // (batch, envs): Table 4 — batch 512 cheetah, 128 the others; 16 envs cheetah and
    // quadruped, 32 walker.
    let (batch, envs) = match task {
        TaskName::CheetahRun => (512, 16),
        TaskName::WalkerWalk => (128, 32),
        TaskName::QuadrupedWalk | TaskName::PointMassReach | TaskName::File(_) => (128, 16),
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
