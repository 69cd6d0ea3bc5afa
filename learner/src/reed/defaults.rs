//! Table 6's REED settings and Table 8's comparison units for each task, with a config's
//! `[reed]` overrides applied. Presets leave these keys absent, so each number lives here only.

use reed_envs::TaskName;

use super::{ReedConfig, SprObjective, SprOptimizer};

/// REED's settings for `task`: the config's, else the paper's Table 6.
pub fn reed_config(r: &reed_common::config::ReedSection, task: TaskName) -> ReedConfig {
    use reed_common::config::{SprObjective as O, SprOptimizer as Opt};
    // (optimizer, lr, epochs, batch)
    let (opt, lr, epochs, batch) = match task {
        // A task file takes the DMC locomotion settings (walker's and cheetah's).
        TaskName::WalkerWalk | TaskName::CheetahRun | TaskName::File(_) => (Opt::Sgd, 1e-3, 20, 12),
        TaskName::QuadrupedWalk | TaskName::PointMassReach => (Opt::Adam, 1e-4, 20, 128),
        TaskName::ButtonPress => (Opt::Adam, 1e-4, 10, 128),
        TaskName::SweepInto => (Opt::Adam, 5e-5, 5, 256),
    };
    let heads = r.heads.unwrap_or_default();
    // Table 8's comparison units with the paper's heads; ml-reed's 256
    // (`self_future_consistency_comparison_hidden_size`, `train_REED.yaml`) with the official.
    let comparison = match task {
        _ if heads == reed_common::config::SprHeads::Official => 256,
        TaskName::WalkerWalk | TaskName::File(_) => 5,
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
        ahead: false,
    }
}
