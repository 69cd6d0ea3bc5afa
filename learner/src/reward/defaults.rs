//! The reward ensemble a `[pebble]` section asks for: Table 8's SAF embedding sizes for each
//! task, PEBBLE's network otherwise. Presets leave these keys absent, so each number lives here only.

use reed_common::config::{PebbleSection, RewardNet};
use reed_envs::TaskName;

use super::{RewardArch, RewardConfig};

/// The reward ensemble's shape and training as a `[pebble]` section and the task say.
pub fn reward_config(p: &PebbleSection, task: TaskName, obs_dim: usize, act_dim: usize) -> RewardConfig {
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
                // A task file: an embedding as wide as the inputs (Table 8's rule for cheetah
                // and quadruped).
                TaskName::File(_) => (obs_dim as i64, act_dim as i64),
            });
            RewardArch::Saf { state_embed, action_embed }
        }
    };
    RewardConfig {
        lr: p.reward_lr,
        max_epochs: p.reward_update,
        batch_size: p.reward_train_batch.unwrap_or(p.reward_batch),
        ..RewardConfig::pebble(obs_dim as i64, act_dim as i64, arch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reward_model_trains_at_minibatch_m_for_the_presets_epochs() {
        // Paper §5.1 and ml-reed: the preference minibatch is M (B-Pref's 128 before).
        for (preset, m, epochs) in
            [("quick/cheetah-run/reed-contrastive/100/oracle", 20, 50), ("paper/cheetah-run/pebble/50/oracle", 5, 50)]
        {
            let cfg = preset.parse::<reed_common::presets::Preset>().unwrap().config();
            let r = reward_config(cfg.pebble.as_ref().unwrap(), TaskName::CheetahRun, 17, 6);
            assert_eq!((r.batch_size, r.max_epochs), (m, epochs), "{preset}");
        }
        let cfg = "quick/cheetah-run/pebble/100/oracle".parse::<reed_common::presets::Preset>().unwrap().config();
        let cfg = cfg.with_overrides(&["pebble.reward_train_batch=128".into()]).unwrap();
        assert_eq!(reward_config(cfg.pebble.as_ref().unwrap(), TaskName::CheetahRun, 17, 6).batch_size, 128);
    }
}
