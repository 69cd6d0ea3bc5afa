//! Table 4's SAC for each task (Table 8: Meta-World's wider networks and batches), with a
//! config's `[sac]` overrides applied. Presets leave these keys absent, so each number lives here only.

use reed_common::config::RunConfig;
use reed_envs::TaskName;

use super::SacConfig;

/// Table 4's SAC for `task`, with the config's overrides applied.
pub fn sac_config(cfg: &RunConfig, task: TaskName, obs_dim: usize, act_dim: usize) -> SacConfig {
    let lr = match task {
        // A task file: walker's (the paper's first DMC task).
        TaskName::WalkerWalk | TaskName::File(_) => 5e-4,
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
