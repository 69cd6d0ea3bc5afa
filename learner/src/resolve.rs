//! A config with every number its run will use written in: what `reed-learner resolve` prints.
//! The numbers themselves live beside each algorithm's config (`sac::defaults`,
//! `ppo::defaults`, `reed::defaults`, `reward::defaults`).

use reed_common::config::{Algorithm, PpoSection, RunConfig, SacSection};
use reed_envs::TaskName;

use crate::ppo::ppo_config;
use crate::reed::{SprObjective, SprOptimizer, reed_config};
use crate::sac::sac_config;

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
