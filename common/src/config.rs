//! The run configuration: one TOML file per run, every key known (an unknown or misspelt key
//! fails at start, naming it), defaults from the paper's tables.

use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("config: {0}")]
    Parse(#[from] toml::de::Error),
    #[error("config: `{field}`: {reason}")]
    Invalid { field: &'static str, reason: String },
    #[error("reading config {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("--set {0}: expected KEY=VALUE with a dotted key, e.g. sac.batch_size=128")]
    Override(String),
    #[error("--set {key}: {reason}")]
    OverrideInvalid { key: String, reason: String },
}

/// A command line's duration in seconds (`--query-timeout-s 30`): finite, not negative, at
/// most a week — as a clap `value_parser`, so a bad value is refused naming the flag instead
/// of panicking in `Duration::from_secs_f64`.
pub fn parse_seconds(text: &str) -> Result<f64, String> {
    let s: f64 = text.trim().parse().map_err(|_| format!("`{text}` is not a number of seconds"))?;
    if !(s.is_finite() && (0.0..=604_800.0).contains(&s)) {
        return Err(format!("{text} s: must be a finite number of seconds in [0, 604800]"));
    }
    Ok(s)
}

/// Which reward SAC trains on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardSource {
    /// The environment's own reward: the normaliser of the paper's normalised return.
    True,
    /// The reward model learned from preferences (PEBBLE / REED).
    Learned,
    /// A finished run's reward model, frozen (`reward_model` names the run): a fresh policy
    /// trained on a reward learned before, with no feedback.
    Model,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeviceKind {
    Cpu,
    Cuda,
    /// CUDA when present, else CPU.
    Auto,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Precision {
    #[serde(rename = "f32")]
    F32,
    /// f32 weights and optimiser state; matrix products in bfloat16 (fast on AMX CPUs).
    #[serde(rename = "bf16-matmul")]
    Bf16Matmul,
}

/// Who computes a CPU learner's SAC, SPR and reward updates and its state entropy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Engine {
    /// reed's hand-written steps (`learner/src/sac_cpu.rs`, `reed_cpu.rs`, `reward_cpu.rs`:
    /// the same functions without libtorch's per-op overhead; the k-NN selection of
    /// `pebble::state_entropy`, the same values) where they apply — a CPU learner in f32 (the
    /// reward ensemble trains in f32 whatever the precision) — and libtorch elsewhere.
    Auto,
    /// libtorch's ops and autograd everywhere: the reference the hand-written steps are
    /// tested against.
    Libtorch,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceConfig {
    #[serde(default = "DeviceConfig::default_kind")]
    pub kind: DeviceKind,
    /// Threads for libtorch's CPU kernels.
    #[serde(default = "DeviceConfig::default_threads")]
    pub threads: usize,
    #[serde(default = "DeviceConfig::default_precision")]
    pub precision: Precision,
    #[serde(default = "DeviceConfig::default_engine")]
    pub engine: Engine,
}

impl DeviceConfig {
    fn default_kind() -> DeviceKind {
        DeviceKind::Cpu
    }
    fn default_threads() -> usize {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    }
    fn default_precision() -> Precision {
        Precision::F32
    }
    fn default_engine() -> Engine {
        Engine::Auto
    }
}

impl Default for DeviceConfig {
    fn default() -> Self {
        DeviceConfig {
            kind: Self::default_kind(),
            threads: Self::default_threads(),
            precision: Self::default_precision(),
            engine: Self::default_engine(),
        }
    }
}

/// SAC settings; absent keys take the paper's Table 4 value for the task.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SacSection {
    /// Actor and critic learning rate (Table 4: walker 5e-4, cheetah 1e-3, quadruped 1e-4).
    pub lr: Option<f64>,
    pub alpha_lr: Option<f64>,
    pub batch_size: Option<usize>,
    pub hidden_dim: Option<i64>,
    pub hidden_depth: Option<usize>,
    pub discount: Option<f64>,
    pub tau: Option<f64>,
    pub init_temperature: Option<f64>,
    pub critic_target_update_frequency: Option<u64>,
    pub actor_update_frequency: Option<u64>,
}

/// B-Pref's six query samplers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Sampler {
    #[serde(rename = "uniform")]
    Uniform,
    #[serde(rename = "disagreement")]
    Disagreement,
    #[serde(rename = "entropy")]
    Entropy,
    #[serde(rename = "kcenter")]
    KCenter,
    #[serde(rename = "kcenter-disagreement")]
    KCenterDisagreement,
    #[serde(rename = "kcenter-entropy")]
    KCenterEntropy,
}

/// The reward network architecture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardNet {
    /// PEBBLE's net on concat(s, a).
    Base,
    /// The paper's state-action fusion net (separate state and action encoders).
    Saf,
}

/// PEBBLE's preference schedule (paper Table 5; B-Pref's names in parentheses).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PebbleSection {
    /// SAC on the k-NN state-entropy reward after the seed steps (`num_unsup_steps`).
    #[serde(default = "PebbleSection::default_unsup")]
    pub num_unsup_steps: u64,
    /// Steps between feedback rounds, K (`num_interact`).
    pub num_interact: u64,
    /// Labels in total (`max_feedback`).
    pub max_feedback: usize,
    /// Pairs per round, M (`reward_batch`).
    pub reward_batch: usize,
    /// Segment length (`segment`): 50 DMC, 25 Meta-World.
    #[serde(default = "PebbleSection::default_segment")]
    pub segment: usize,
    #[serde(default = "PebbleSection::default_sampler")]
    pub sampler: Sampler,
    #[serde(default = "PebbleSection::default_net")]
    pub reward_net: RewardNet,
    /// SAF state and action embedding sizes; absent: Table 8's for the task (walker 20/10,
    /// cheetah 17/6, quadruped 78/12).
    pub embed: Option<(i64, i64)>,
    /// Agent updates right after the first round's critic reset (`reset_update`).
    #[serde(default = "PebbleSection::default_reset_update")]
    pub reset_update: u64,
    /// Epochs of reward training per round at most (`reward_update`).
    #[serde(default = "PebbleSection::default_reward_update")]
    pub reward_update: usize,
    /// The reward model's training minibatch; absent: M (`reward_batch`), as the paper's §5.1
    /// says ("the batch size for training on the preference dataset is M") and ml-reed's
    /// `run_preference_experiment.py` sets (`reward_train_batch = max_feedback / num_updates`).
    /// B-Pref's `RewardModel` uses 128.
    #[serde(default)]
    pub reward_train_batch: Option<usize>,
    #[serde(default = "PebbleSection::default_reward_lr")]
    pub reward_lr: f64,
    /// k of the k-nearest-neighbour state entropy (`topK`).
    #[serde(default = "PebbleSection::default_k")]
    pub knn_k: usize,
    /// oracle, mistake, noisy, skip, myopic or equal.
    #[serde(default = "PebbleSection::default_teacher")]
    pub teacher: crate::TeacherKind,
    /// B-Pref applies ε twice to the skip/equal thresholds after the first round.
    #[serde(default)]
    pub bpref_eps_squared: bool,
    /// Labelled pairs to start the preference dataset from: a file `reed-learner
    /// export-prefs` wrote (another run's labels, a person's). They train the reward model
    /// with the run's own; they do not count against `max_feedback`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_preferences: Option<String>,
}

impl PebbleSection {
    fn default_unsup() -> u64 {
        9000
    }
    fn default_segment() -> usize {
        50
    }
    fn default_sampler() -> Sampler {
        Sampler::Disagreement
    }
    fn default_net() -> RewardNet {
        RewardNet::Base
    }
    fn default_reset_update() -> u64 {
        100
    }
    fn default_reward_update() -> usize {
        200
    }
    fn default_reward_lr() -> f64 {
        3e-4
    }
    fn default_k() -> usize {
        5
    }
    fn default_teacher() -> crate::TeacherKind {
        crate::TeacherKind::Oracle
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SprObjective {
    Simsiam,
    Contrastive,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SprOptimizer {
    Sgd,
    Adam,
}

/// The SPR task's projection and prediction heads.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SprHeads {
    /// The paper's text and Table 8: a linear projection to the "comparison units" (4–10)
    /// and a linear prediction head on it, for both objectives.
    Paper,
    /// apple/ml-reed's code: a linear projection to 256 units; SimSiam's prediction head is
    /// Linear → BatchNorm → ReLU → Linear through a 32-unit bottleneck; contrastive has none.
    /// The paper's listing contradicts its own text here, so the official code decides.
    #[default]
    Official,
}

/// REED's SPR task (paper Table 6); absent keys take the task's value from that table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReedSection {
    pub objective: SprObjective,
    /// NT-Xent temperature (0.5 DMC, 0.1 Meta-World).
    pub temperature: Option<f64>,
    pub optimizer: Option<SprOptimizer>,
    pub lr: Option<f64>,
    pub epochs: Option<usize>,
    pub batch_size: Option<usize>,
    /// Projection width; absent: Table 8's (walker 5, cheetah 4, quadruped 10) with the
    /// paper's heads, 256 with the official ones.
    pub comparison_dim: Option<i64>,
    /// `paper` or `official` (default) projection and prediction heads.
    #[serde(default)]
    pub heads: Option<SprHeads>,
    /// Gradient steps per update at most; absent (the paper): no cap.
    pub max_steps_per_update: Option<usize>,
    /// The SPR target's distance in steps, k; absent: the task's (10 sweep-into, else 1).
    pub k_step: Option<usize>,
}

/// What trains the policy.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// Off-policy, from the replay buffer (SAC; PEBBLE with a learned reward).
    #[default]
    Sac,
    /// On-policy rollout rounds (PPO; PrefPPO with a learned reward).
    Ppo,
}

/// PPO settings (paper Table 4; stable-baselines3's defaults where the paper is silent);
/// absent keys take the task's value.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PpoSection {
    /// Adam's learning rate (5e-5 DMC).
    pub lr: Option<f64>,
    /// Minibatch size (512 cheetah, 128 the others).
    pub batch_size: Option<usize>,
    /// Environments stepped per round, over all actors (16 cheetah/quadruped, 32 walker).
    pub n_envs: Option<usize>,
    /// Steps per environment per round (500 DMC).
    pub rollout: Option<usize>,
    /// Passes over each round's rollout (SB3: 10).
    pub epochs: Option<usize>,
    /// Passes over each rollout during the unsupervised phase (B-Pref's `unsuper_n_epochs`, 50).
    pub unsup_epochs: Option<usize>,
    /// Surrogate clip range (0.2).
    pub clip: Option<f64>,
    /// GAE λ (0.92).
    pub gae_lambda: Option<f64>,
    pub discount: Option<f64>,
    /// Entropy bonus coefficient (0).
    pub ent_coef: Option<f64>,
    /// Value-loss coefficient (SB3: 0.5).
    pub vf_coef: Option<f64>,
    /// Gradient-norm clip (SB3: 0.5).
    pub max_grad_norm: Option<f64>,
    /// Policy and value MLPs: layers × units (Table 8: 3 × 256).
    pub hidden_dim: Option<i64>,
    pub hidden_depth: Option<usize>,
    /// Running mean/std observation normalisation, as B-Pref's `VecNormalize` (on).
    pub normalize_obs: Option<bool>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// The run directory's name: `runs/<name>/`.
    pub name: String,
    /// walker-walk, cheetah-run, quadruped-walk or point-mass-reach.
    pub task: String,
    #[serde(default)]
    pub seed: u32,
    pub reward: RewardSource,
    /// With `reward = "model"`: the run directory whose `reward_model.pt` (and the `[pebble]`
    /// section of its `config.toml`, for the net's shape) gives the reward.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reward_model: Option<std::path::PathBuf>,
    /// sac (SAC, PEBBLE) or ppo (PPO, PrefPPO).
    #[serde(default)]
    pub algorithm: Algorithm,
    pub num_train_steps: u64,
    /// Uniform random actions before SAC acts (B-Pref's `num_seed_steps`); absent: 5000 for
    /// SAC, and PPO has none (its policy acts from the first step).
    pub num_seed_steps: Option<u64>,
    #[serde(default = "RunConfig::default_eval_frequency")]
    pub eval_frequency: u64,
    #[serde(default = "RunConfig::default_eval_episodes")]
    pub num_eval_episodes: usize,
    /// Replay capacity in transitions; absent: the whole run fits (B-Pref's choice).
    pub replay_capacity: Option<usize>,
    #[serde(default)]
    pub sac: SacSection,
    #[serde(default)]
    pub ppo: PpoSection,
    /// The preference schedule — PEBBLE's, and PrefPPO's, which is the same (Table 5).
    /// Required when `reward = "learned"`.
    pub pebble: Option<PebbleSection>,
    /// REED on top of PEBBLE (needs `pebble.reward_net = "saf"`).
    pub reed: Option<ReedSection>,
    #[serde(default)]
    pub device: DeviceConfig,
    /// How the distributed runtime's processes reach each other (unused by `reed-local`).
    #[serde(default)]
    pub transport: crate::session::TransportConfig,
}

impl RunConfig {
    /// Uniform random steps before the policy acts.
    pub fn seed_steps(&self) -> u64 {
        self.num_seed_steps.unwrap_or(match self.algorithm {
            Algorithm::Sac => 5000,
            Algorithm::Ppo => 0,
        })
    }
    fn default_eval_frequency() -> u64 {
        10_000
    }
    fn default_eval_episodes() -> usize {
        10
    }

    pub fn from_toml(text: &str) -> Result<RunConfig, ConfigError> {
        let cfg: RunConfig = toml::from_str(text)?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn from_file(path: &std::path::Path) -> Result<RunConfig, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Io { path: path.display().to_string(), source })?;
        Self::from_toml(&text)
    }

    /// A fresh SAC run on the reward model this finished learned-reward run left in
    /// `run_dir`: the same task and schedule, the reward frozen, no feedback.
    pub fn reusing_reward_of(
        &self,
        run_dir: &std::path::Path,
        seed: u32,
        name: String,
    ) -> Result<RunConfig, ConfigError> {
        if self.reward != RewardSource::Learned {
            return Err(ConfigError::Invalid {
                field: "reward",
                reason: format!("{} trained on the true reward: it learned no reward model to reuse", self.name),
            });
        }
        let cfg = RunConfig {
            name,
            seed,
            reward: RewardSource::Model,
            reward_model: Some(run_dir.to_path_buf()),
            algorithm: Algorithm::Sac,
            // A PPO source has no seed steps; SAC needs its own then.
            num_seed_steps: if self.algorithm == Algorithm::Sac { Some(self.seed_steps()) } else { None },
            pebble: None,
            reed: None,
            ..self.clone()
        };
        Self::from_toml(&cfg.to_toml())
    }

    /// The config with `key=value` overrides applied (dotted TOML paths, e.g.
    /// `reed.heads=paper` or `sac.batch_size=128`), parsed and validated like the file: an
    /// unknown key or a bad value fails naming it. A value that is not TOML is a string.
    pub fn with_overrides(&self, sets: &[String]) -> Result<RunConfig, ConfigError> {
        if sets.is_empty() {
            return Ok(self.clone());
        }
        let mut root: toml::Table = toml::from_str(&self.to_toml())?;
        for set in sets {
            let Some((key, value)) = set.split_once('=') else { return Err(ConfigError::Override(set.clone())) };
            let key = key.trim();
            let path: Vec<&str> = key.split('.').collect();
            if path.iter().any(|p| p.is_empty()) {
                return Err(ConfigError::Override(set.clone()));
            }
            let value = value.trim();
            let value = toml::from_str::<toml::Table>(&format!("v = {value}"))
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(value.to_string()));
            let mut table = &mut root;
            for part in &path[..path.len() - 1] {
                let entry = table.entry(part.to_string()).or_insert_with(|| toml::Value::Table(Default::default()));
                table = entry.as_table_mut().ok_or_else(|| ConfigError::OverrideInvalid {
                    key: key.to_string(),
                    reason: format!("`{part}` is a value, not a section"),
                })?;
            }
            table.insert(path[path.len() - 1].to_string(), value);
        }
        let text = toml::to_string(&root).expect("a TOML table serialises");
        Self::from_toml(&text).map_err(|e| ConfigError::OverrideInvalid { key: sets.join(" "), reason: e.to_string() })
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a RunConfig always serialises")
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field, reason: &str| Err(ConfigError::Invalid { field, reason: reason.to_string() });
        if crate::keys::RunKeys::new(&self.name).is_err() {
            return bad("name", "1-64 characters of [A-Za-z0-9_-]");
        }
        if !(1..=1_000_000_000).contains(&self.num_train_steps) {
            return bad("num_train_steps", "must be in 1..=10^9");
        }
        if self.replay_capacity.is_some_and(|c| c > 1_000_000_000) {
            return bad("replay_capacity", "must be at most 10^9 (and fit in memory)");
        }
        if self.eval_frequency == 0 {
            return bad("eval_frequency", "must be positive");
        }
        if self.device.threads == 0 {
            return bad("device.threads", "must be positive");
        }
        // Every number in range and finite, sizes bounded by what this machine could hold:
        // a NaN rate or a negative temperature otherwise trains on silently, and a huge size
        // aborts on allocation mid-run.
        let positive = |x: Option<f64>| x.is_none_or(|v| v > 0.0 && v.is_finite());
        let unit = |x: Option<f64>| x.is_none_or(|v| v > 0.0 && v <= 1.0);
        let within = |x: Option<usize>, hi: usize| x.is_none_or(|v| (1..=hi).contains(&v));
        let s = &self.sac;
        for (field, ok) in [
            ("sac.lr", positive(s.lr)),
            ("sac.alpha_lr", positive(s.alpha_lr)),
            ("sac.init_temperature", positive(s.init_temperature)),
        ] {
            if !ok {
                return bad(field, "must be a positive, finite number");
            }
        }
        for (field, ok) in [("sac.discount", unit(s.discount)), ("sac.tau", unit(s.tau))] {
            if !ok {
                return bad(field, "must be in (0, 1]");
            }
        }
        if !within(s.batch_size, 1 << 16) {
            return bad("sac.batch_size", "must be in 1..=65536");
        }
        if s.hidden_dim.is_some_and(|h| !(1..=16_384).contains(&h)) {
            return bad("sac.hidden_dim", "must be in 1..=16384");
        }
        if !within(s.hidden_depth, 16) {
            return bad("sac.hidden_depth", "must be in 1..=16");
        }
        if s.critic_target_update_frequency == Some(0) || s.actor_update_frequency == Some(0) {
            return bad("sac.critic_target_update_frequency", "update frequencies must be positive");
        }
        if self.num_eval_episodes > 1000 {
            return bad("num_eval_episodes", "must be at most 1000");
        }
        if self.algorithm == Algorithm::Ppo {
            if self.num_seed_steps.is_some_and(|n| n > 0) {
                return bad("num_seed_steps", "PPO acts with its policy from the first step: leave it out or set 0");
            }
            let p = &self.ppo;
            for (field, v) in [
                ("ppo.batch_size", p.batch_size),
                ("ppo.n_envs", p.n_envs),
                ("ppo.rollout", p.rollout),
                ("ppo.epochs", p.epochs),
                ("ppo.unsup_epochs", p.unsup_epochs),
            ] {
                if v == Some(0) {
                    return bad(field, "must be positive");
                }
            }
            if let Some(lr) = p.lr
                && !(lr > 0.0 && lr.is_finite())
            {
                return bad("ppo.lr", "must be a positive number");
            }
            if let Some(c) = p.clip
                && !(c > 0.0 && c < 1.0)
            {
                return bad("ppo.clip", "must be in (0, 1)");
            }
            if let Some(l) = p.gae_lambda
                && !(0.0..=1.0).contains(&l)
            {
                return bad("ppo.gae_lambda", "must be in [0, 1]");
            }
            let non_negative = |x: Option<f64>| x.is_none_or(|v| v >= 0.0 && v.is_finite());
            if !non_negative(p.ent_coef) || !non_negative(p.vf_coef) {
                return bad("ppo.ent_coef", "ent_coef and vf_coef must be finite and not negative");
            }
            if !positive(p.max_grad_norm) {
                return bad("ppo.max_grad_norm", "must be a positive, finite number");
            }
            if !unit(p.discount) {
                return bad("ppo.discount", "must be in (0, 1]");
            }
            if !within(p.n_envs, 1024) || !within(p.rollout, 1 << 20) || !within(p.batch_size, 1 << 20) {
                return bad("ppo.n_envs", "n_envs at most 1024, rollout and batch_size at most 2^20");
            }
            if p.hidden_dim.is_some_and(|h| !(1..=16_384).contains(&h)) || !within(p.hidden_depth, 16) {
                return bad("ppo.hidden_dim", "hidden_dim in 1..=16384, hidden_depth in 1..=16");
            }
        }
        if self.replay_capacity == Some(0) {
            return bad("replay_capacity", "must be positive");
        }
        match (&self.reward, &self.reward_model) {
            (RewardSource::Model, None) => {
                return bad("reward_model", "reward = \"model\" needs reward_model = \"<a finished run's directory>\"");
            }
            (RewardSource::Model, Some(_)) if self.pebble.is_some() || self.reed.is_some() => {
                return bad("pebble", "a reused reward model asks for no feedback: drop [pebble] and [reed]");
            }
            (RewardSource::Model, Some(_)) if self.algorithm == Algorithm::Ppo => {
                return bad("algorithm", "a reused reward model trains SAC only (for now)");
            }
            (RewardSource::True | RewardSource::Learned, Some(_)) => {
                return bad("reward_model", "only reward = \"model\" reads a reward model");
            }
            _ => {}
        }
        match (&self.reward, &self.pebble) {
            (RewardSource::Learned, None) => return bad("pebble", "reward = \"learned\" needs a [pebble] section"),
            (_, Some(p)) => {
                if p.reward_batch == 0 || p.max_feedback == 0 {
                    return bad("pebble.reward_batch", "reward_batch and max_feedback must be positive");
                }
                if p.segment < 2 {
                    return bad("pebble.segment", "must be at least 2");
                }
                if p.num_interact == 0 {
                    return bad("pebble.num_interact", "must be positive");
                }
                if p.knn_k == 0 {
                    return bad("pebble.knn_k", "must be positive");
                }
                if p.reward_train_batch == Some(0) {
                    return bad("pebble.reward_train_batch", "must be positive");
                }
                if !positive(Some(p.reward_lr)) {
                    return bad("pebble.reward_lr", "must be a positive, finite number");
                }
                if p.segment > 10_000 {
                    return bad("pebble.segment", "must be at most 10000 (and at most an episode)");
                }
                if p.reward_update == 0 {
                    return bad("pebble.reward_update", "must be positive");
                }
            }
            _ => {}
        }
        if self.reed.is_some() && self.pebble.as_ref().is_none_or(|p| p.reward_net != RewardNet::Saf) {
            return bad("reed", "REED shares the SAF reward net's encoders: set pebble.reward_net = \"saf\"");
        }
        if let Some(r) = &self.reed {
            if r.batch_size == Some(0) || r.epochs == Some(0) || r.k_step == Some(0) {
                return bad("reed.batch_size", "batch_size, epochs and k_step must be positive");
            }
            if !positive(r.lr) || !positive(r.temperature) {
                return bad("reed.lr", "lr and temperature must be positive, finite numbers");
            }
            if r.comparison_dim.is_some_and(|c| !(1..=4096).contains(&c)) {
                return bad("reed.comparison_dim", "must be in 1..=4096");
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "name = \"r1\"\ntask = \"cheetah-run\"\nreward = \"true\"\nnum_train_steps = 1000\n";

    #[test]
    fn durations_are_finite_and_not_negative() {
        assert_eq!(parse_seconds("2.5"), Ok(2.5));
        for bad in ["-1", "nan", "inf", "1e9", "soon"] {
            assert!(parse_seconds(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn numbers_out_of_range_are_refused_naming_the_field() {
        let text = format!(
            "{}[pebble]\nnum_interact = 20000\nmax_feedback = 100\nreward_batch = 10\nreward_net = \"saf\"\n\
             [reed]\nobjective = \"simsiam\"\n",
            MINIMAL.replace("\"true\"", "\"learned\"")
        );
        let base = RunConfig::from_toml(&text).unwrap();
        for (set, field) in [
            ("sac.init_temperature=-1", "sac.init_temperature"),
            ("sac.lr=nan", "sac.lr"),
            ("sac.alpha_lr=inf", "sac.alpha_lr"),
            ("sac.tau=0", "sac.tau"),
            ("sac.discount=1.5", "sac.discount"),
            ("sac.hidden_dim=-5", "sac.hidden_dim"),
            ("sac.batch_size=1000000000000", "sac.batch_size"),
            ("sac.actor_update_frequency=0", "sac.critic_target_update_frequency"),
            ("pebble.reward_lr=-0.1", "pebble.reward_lr"),
            ("pebble.segment=100000", "pebble.segment"),
            ("reed.lr=nan", "reed.lr"),
            ("reed.temperature=0", "reed.lr"),
        ] {
            let e = base.with_overrides(&[set.to_string()]).unwrap_err().to_string();
            assert!(e.contains(&format!("`{field}`")), "{set}: {e}");
        }
    }

    #[test]
    fn overrides_take_effect_and_a_bad_key_fails_naming_it() {
        let pebble = "[pebble]\nnum_interact = 20000\nmax_feedback = 100\nreward_batch = 10\n";
        let c = RunConfig::from_toml(&format!("{}{pebble}", MINIMAL.replace("\"true\"", "\"learned\""))).unwrap();
        let sets = ["sac.batch_size=128", "pebble.max_feedback = 60", "pebble.teacher=mistake"].map(String::from);
        let o = c.with_overrides(&sets).unwrap();
        assert_eq!(o.sac.batch_size, Some(128));
        let p = o.pebble.unwrap();
        assert_eq!((p.max_feedback, p.teacher), (60, crate::TeacherKind::Mistake));
        let e = c.with_overrides(&["sac.nope=1".into()]).unwrap_err().to_string();
        assert!(e.contains("sac.nope") && e.contains("nope"), "{e}");
        let e = c.with_overrides(&["sac.batch_size=-3".into()]).unwrap_err().to_string();
        assert!(e.contains("sac.batch_size"), "{e}");
        assert!(c.with_overrides(&["sac".into()]).is_err());
        assert!(c.with_overrides(&["seed.x=1".into()]).unwrap_err().to_string().contains("not a section"));
    }

    #[test]
    fn defaults_fill_what_is_absent() {
        let c = RunConfig::from_toml(MINIMAL).unwrap();
        assert_eq!((c.seed_steps(), c.eval_frequency, c.num_eval_episodes), (5000, 10_000, 10));
        assert_eq!(c.algorithm, Algorithm::Sac);
        assert_eq!(c.device.precision, Precision::F32);
        assert_eq!(RunConfig::from_toml(&c.to_toml()).unwrap(), c, "the resolved config round-trips");
    }

    #[test]
    fn unknown_keys_and_bad_values_name_the_field() {
        let e = RunConfig::from_toml(&format!("{MINIMAL}num_trian_steps = 5\n")).unwrap_err().to_string();
        assert!(e.contains("num_trian_steps"), "{e}");
        let e = RunConfig::from_toml(&format!("{MINIMAL}[sac]\nlearning_rate = 1.0\n")).unwrap_err().to_string();
        assert!(e.contains("learning_rate"), "{e}");
        let e = RunConfig::from_toml(&format!("{MINIMAL}[sac]\nlr = -1.0\n")).unwrap_err().to_string();
        assert_eq!(e, "config: `sac.lr`: must be a positive, finite number");
        let e = RunConfig::from_toml(&MINIMAL.replace("\"true\"", "\"human\"")).unwrap_err().to_string();
        assert!(e.contains("human"), "{e}");
        let e = RunConfig::from_toml(&MINIMAL.replace("r1", "a/b")).unwrap_err().to_string();
        assert!(e.contains("`name`"), "{e}");
        let e = RunConfig::from_toml(&MINIMAL.replace("\"true\"", "\"learned\"")).unwrap_err().to_string();
        assert!(e.contains("`pebble`"), "{e}");
        let ppo = MINIMAL.replace("reward", "algorithm = \"ppo\"\nreward");
        assert_eq!(RunConfig::from_toml(&ppo).unwrap().seed_steps(), 0, "PPO has no seed steps");
        let e = RunConfig::from_toml(&format!("{ppo}num_seed_steps = 100\n")).unwrap_err().to_string();
        assert!(e.contains("`num_seed_steps`") && e.contains("PPO"), "{e}");
        let e = RunConfig::from_toml(&format!("{ppo}[ppo]\nclip = 2.0\n")).unwrap_err().to_string();
        assert_eq!(e, "config: `ppo.clip`: must be in (0, 1)");
        let e = RunConfig::from_toml(&format!("{ppo}[ppo]\nrollut = 5\n")).unwrap_err().to_string();
        assert!(e.contains("rollut"), "{e}");
        let pebble = "[pebble]\nnum_interact = 20000\nmax_feedback = 100\nreward_batch = 10\nsampler = \"entropy\"\n";
        let c = RunConfig::from_toml(&format!("{}{pebble}", MINIMAL.replace("\"true\"", "\"learned\""))).unwrap();
        let p = c.pebble.unwrap();
        assert_eq!((p.num_unsup_steps, p.segment, p.reset_update, p.sampler), (9000, 50, 100, Sampler::Entropy));
    }
}
