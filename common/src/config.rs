//! The run configuration: one TOML file per run, every key known (an unknown or misspelt key
//! fails at start, naming it), defaults from the paper's tables.

use reed_task::TaskName;
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// TOML that is not a config: where (`FILE:LINE:COLUMN`, or `config: line L, column C`
    /// of a text that came from no file) and what, with the nearest valid name for a
    /// mistyped key or value (`did you mean`).
    #[error("{location}: {message}")]
    Parse { location: String, message: String },
    #[error("config: `{field}`: {reason}")]
    Invalid { field: &'static str, reason: String },
    /// [`ConfigError::Invalid`] of a config file, naming it.
    #[error("{path}: `{field}`: {reason}")]
    InvalidIn { path: String, field: &'static str, reason: String },
    #[error("reading config {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("--set {0}: expected KEY=VALUE with a dotted key, e.g. sac.batch_size=128")]
    Override(String),
    #[error("--set {key}: {reason}")]
    OverrideInvalid { key: String, reason: String },
    /// A command line flag's value the config refuses (`--name a/b`).
    #[error("{flag}: {reason}")]
    Flag { flag: String, reason: String },
}

/// A command line's duration in seconds (`--query-timeout-s 30`): finite, not negative, at
/// most a week — as a clap `value_parser`, so a bad value is refused naming the flag instead
/// of panicking in `Duration::from_secs_f64`.
pub fn parse_seconds(text: &str) -> Result<f64, SecondsError> {
    let s: f64 = text.trim().parse().map_err(|_| SecondsError::NotANumber(text.to_string()))?;
    if !(s.is_finite() && (0.0..=604_800.0).contains(&s)) {
        return Err(SecondsError::OutOfRange(text.to_string()));
    }
    Ok(s)
}

/// Why a command line's duration is refused ([`parse_seconds`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SecondsError {
    #[error("`{0}` is not a number of seconds")]
    NotANumber(String),
    #[error("{0} s: must be a finite number of seconds in [0, 604800]")]
    OutOfRange(String),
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
    /// reed's hand-written steps (`learner/src/sac/cpu.rs`, `reed/cpu.rs`, `reward/cpu.rs`:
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
    /// Where the learner's networks run: cpu (default), cuda, or auto (CUDA when present).
    #[serde(default = "DeviceConfig::default_kind")]
    pub kind: DeviceKind,
    /// Threads for the learner's CPU work. With 2 or more, SAC's hand-written update runs its
    /// twin critics (and the target's and the actor's forward passes) on two threads, each
    /// product on one MKL thread: the same bits as its update at 1 (`sac/cpu.rs` `both`); and
    /// with REED on the CPU each round's SPR task after the first trains beside SAC, begun at
    /// the previous answer and topped up in line at the round over the transitions since
    /// (docs/fidelity.md). libtorch stays on one thread in such a SAC run, so it is the
    /// one-thread run to the bit until the second round (PPO, `engine = "libtorch"` and CUDA
    /// give libtorch all of them). 1, every preset's: all in line. Not for results: over 3
    /// seeds of the long walker REED run, 2 learned worse than 1 without the top-up; with it,
    /// over 5 seeds, no difference was shown and none under 0.36 of SAC's area ruled out
    /// (docs/benchmarks.md, "one run on two cores").
    #[serde(default = "DeviceConfig::default_threads")]
    pub threads: usize,
    /// f32 (default), or bf16-matmul: matrix products in bfloat16 (fast on AMX CPUs only).
    #[serde(default = "DeviceConfig::default_precision")]
    pub precision: Precision,
    /// auto (default): reed's hand-written CPU steps where they apply; libtorch: its ops everywhere.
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
    /// The temperature α's learning rate (B-Pref's `config/agent/sac.yaml`: 1e-4).
    pub alpha_lr: Option<f64>,
    /// Replay minibatch (Table 4: 512 DMC; Table 8: 1024 Meta-World).
    pub batch_size: Option<usize>,
    /// Actor and critic hidden units (Table 8: 1024 DMC, 256 Meta-World).
    pub hidden_dim: Option<i64>,
    /// Actor and critic hidden layers (Table 8: 2 DMC, 3 Meta-World).
    pub hidden_depth: Option<usize>,
    /// Discount γ (Table 4: 0.99).
    pub discount: Option<f64>,
    /// Target critic's soft-update rate τ (Table 4: 0.005).
    pub tau: Option<f64>,
    /// Initial temperature α (Table 4: 0.1).
    pub init_temperature: Option<f64>,
    /// Updates between target-critic updates (B-Pref's `sac.yaml`: 2).
    pub critic_target_update_frequency: Option<u64>,
    /// Updates between actor updates (B-Pref's `sac.yaml`: 1).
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
    /// Query sampler, one of B-Pref's six (`feed_type`): uniform, disagreement (default),
    /// entropy, kcenter, kcenter-disagreement, kcenter-entropy.
    #[serde(default = "PebbleSection::default_sampler")]
    pub sampler: Sampler,
    /// base (PEBBLE's net on concat(s, a), default) or saf (the paper's state-action fusion net).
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
    /// The reward ensemble's Adam learning rate (B-Pref's `reward_lr`: 3e-4).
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
    /// The SPR objective: simsiam or contrastive (NT-Xent).
    pub objective: SprObjective,
    /// NT-Xent temperature (0.5 DMC, 0.1 Meta-World).
    pub temperature: Option<f64>,
    /// sgd or adam (Table 6: SGD walker and cheetah, Adam the others).
    pub optimizer: Option<SprOptimizer>,
    /// The SPR learning rate (Table 6: 1e-3 walker and cheetah, 1e-4 quadruped).
    pub lr: Option<f64>,
    /// Passes over the replay buffer per update (Table 6: 20 DMC).
    pub epochs: Option<usize>,
    /// SPR minibatch (Table 6: 12 walker and cheetah, 128 quadruped).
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
    /// Discount γ (SB3: 0.99).
    pub discount: Option<f64>,
    /// Entropy bonus coefficient (0).
    pub ent_coef: Option<f64>,
    /// Value-loss coefficient (SB3: 0.5).
    pub vf_coef: Option<f64>,
    /// Gradient-norm clip (SB3: 0.5).
    pub max_grad_norm: Option<f64>,
    /// Policy and value MLPs' hidden units (Table 8: 256).
    pub hidden_dim: Option<i64>,
    /// Policy and value MLPs' hidden layers (Table 8: 3).
    pub hidden_depth: Option<usize>,
    /// Running mean/std observation normalisation, as B-Pref's `VecNormalize` (on).
    pub normalize_obs: Option<bool>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// The run directory's name: `runs/<name>/`.
    pub name: String,
    /// walker-walk, cheetah-run, quadruped-walk, point-mass-reach, button-press or sweep-into.
    pub task: TaskName,
    /// Seeds the envs, the networks' initialisation and every draw of the run.
    #[serde(default)]
    pub seed: u32,
    /// What rewards the policy: true (the task's), learned (PEBBLE/REED, from preferences) or
    /// model (another run's reward model, frozen).
    pub reward: RewardSource,
    /// With `reward = "model"`: the run directory whose `reward_model.pt` (and the `[pebble]`
    /// section of its `config.toml`, for the net's shape) gives the reward.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reward_model: Option<std::path::PathBuf>,
    /// sac (SAC, PEBBLE) or ppo (PPO, PrefPPO).
    #[serde(default)]
    pub algorithm: Algorithm,
    /// Environment steps in the run (B-Pref's `num_train_steps`).
    pub num_train_steps: u64,
    /// Uniform random actions before SAC acts (B-Pref's `num_seed_steps`); absent: 5000 for
    /// SAC, and PPO has none (its policy acts from the first step).
    pub num_seed_steps: Option<u64>,
    /// Steps between evaluations of the policy (B-Pref's `eval_frequency`: 10000).
    #[serde(default = "RunConfig::default_eval_frequency")]
    pub eval_frequency: u64,
    /// Episodes per evaluation (B-Pref's `num_eval_episodes`: 10).
    #[serde(default = "RunConfig::default_eval_episodes")]
    pub num_eval_episodes: usize,
    /// Replay capacity in transitions; absent: the whole run fits (B-Pref's choice).
    pub replay_capacity: Option<usize>,
    /// SAC's settings (`algorithm = "sac"`).
    #[serde(default)]
    pub sac: SacSection,
    /// PPO's settings (`algorithm = "ppo"`).
    #[serde(default)]
    pub ppo: PpoSection,
    /// The preference schedule — PEBBLE's, and PrefPPO's, which is the same (Table 5).
    /// Required when `reward = "learned"`.
    pub pebble: Option<PebbleSection>,
    /// REED on top of PEBBLE (needs `pebble.reward_net = "saf"`).
    pub reed: Option<ReedSection>,
    /// Where and how the learner computes.
    #[serde(default)]
    pub device: DeviceConfig,
    /// How the distributed runtime's processes reach each other (unused by `reed-local`).
    #[serde(default)]
    pub transport: crate::transport::TransportConfig,
}

impl RunConfig {
    /// The replay buffer's rows: `replay_capacity`, else the whole run (B-Pref's choice).
    pub fn replay_rows(&self) -> usize {
        self.replay_capacity.unwrap_or(self.num_train_steps as usize)
    }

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
        let cfg: RunConfig = toml::from_str(text).map_err(|e| {
            let message = toml_message(&e);
            match line_column(text, &e) {
                Some((line, column)) => {
                    ConfigError::Parse { location: format!("config: line {line}, column {column}"), message }
                }
                None => ConfigError::Parse { location: "config".into(), message },
            }
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// A config file: an error names the file, and the line and column in it where it is one.
    pub fn from_file(path: &std::path::Path) -> Result<RunConfig, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Io { path: path.display().to_string(), source })?;
        let cfg: RunConfig =
            toml::from_str(&text).map_err(|e| toml_file_error(&path.display().to_string(), &text, &e))?;
        cfg.validate().map_err(|e| match e {
            ConfigError::Invalid { field, reason } => {
                ConfigError::InvalidIn { path: path.display().to_string(), field, reason }
            }
            other => other,
        })?;
        Ok(cfg)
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
        let mut root: toml::Table = toml::from_str(&self.to_toml()).expect("a RunConfig's TOML parses");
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
        // The merged TOML is reed's, not the user's: an error names the `--set` it came from
        // (found by the dotted key of the line it points at), never a line of this text.
        let text = toml::to_string(&root).expect("a TOML table serialises");
        let culprit = |key: Option<&str>| {
            let key = key.map(|k| k.trim_matches('.'));
            let named = sets.iter().find(|s| s.split_once('=').map(|(k, _)| k.trim()) == key);
            named.cloned().unwrap_or_else(|| sets.join(" --set "))
        };
        let cfg: RunConfig = toml::from_str(&text).map_err(|e| ConfigError::OverrideInvalid {
            key: culprit(dotted_key_at(&text, &e).as_deref()),
            reason: toml_message(&e),
        })?;
        cfg.validate().map_err(|e| match e {
            ConfigError::Invalid { field, reason } => {
                ConfigError::OverrideInvalid { key: culprit(Some(field)), reason: format!("`{field}`: {reason}") }
            }
            other => ConfigError::OverrideInvalid { key: sets.join(" --set "), reason: other.to_string() },
        })?;
        Ok(cfg)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a RunConfig always serialises")
    }

    /// [`RunConfig::to_toml`] with each key's doc comment (from its declaration, the `///`
    /// lines of this file and of `transport.rs`) as TOML comments above it: what
    /// `reed-learner resolve` prints.
    pub fn to_documented_toml(&self) -> String {
        let docs = field_docs();
        let mut struct_of = "RunConfig";
        let mut out = String::new();
        let comment = |out: &mut String, doc: &[&str]| {
            for d in doc {
                out.push_str(&format!("# {d}\n").replace("# \n", "#\n"));
            }
        };
        for line in self.to_toml().lines() {
            if let Some(section) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                struct_of = SECTIONS.iter().find(|(s, _)| *s == section).map_or("", |(_, t)| *t);
                comment(&mut out, docs.get(&(struct_of, "")).map_or(&[], |d| d.as_slice()));
            } else if let Some((key, _)) = line.split_once(" = ")
                && let Some(doc) = docs.get(&(struct_of, key.trim()))
            {
                comment(&mut out, doc);
            }
            out.push_str(line);
            out.push('\n');
        }
        out
    }

    fn validate(&self) -> Result<(), ConfigError> {
        /// Threads a run may ask for.
        const MAX_THREADS: usize = 1024;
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
        // (Each thread is a stack and an OpenMP worker: a hundred thousand abort the process.)
        if !(1..=MAX_THREADS).contains(&self.device.threads) {
            return bad("device.threads", "must be in 1..=1024");
        }
        self.sac.validate()?;
        if self.num_eval_episodes > 1000 {
            return bad("num_eval_episodes", "must be at most 1000");
        }
        if self.algorithm == Algorithm::Ppo {
            if self.num_seed_steps.is_some_and(|n| n > 0) {
                return bad("num_seed_steps", "PPO acts with its policy from the first step: leave it out or set 0");
            }
            self.ppo.validate()?;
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
            (_, Some(p)) => p.validate()?,
            _ => {}
        }
        if self.reed.is_some() && self.pebble.as_ref().is_none_or(|p| p.reward_net != RewardNet::Saf) {
            return bad("reed", "REED shares the SAF reward net's encoders: set pebble.reward_net = \"saf\"");
        }
        if let Some(r) = &self.reed {
            r.validate()?;
        }
        Ok(())
    }
}

/// A TOML file's parse error as `FILE:LINE:COLUMN: message` (the line and column in that
/// file, 1-based), a mistyped name with the nearest valid one: for every TOML file reed reads.
pub fn toml_file_error(path: &str, text: &str, e: &toml::de::Error) -> ConfigError {
    let location = match line_column(text, e) {
        Some((line, column)) => format!("{path}:{line}:{column}"),
        None => path.to_string(),
    };
    let mut message = toml_message(e);
    // A value refused (an unknown variant, a wrong type) names its key, as a field does.
    if !message.starts_with("unknown field")
        && let Some(key) = dotted_key_at(text, e).filter(|k| !message.contains(&format!("`{k}`")))
    {
        message = format!("`{key}`: {message}");
    }
    ConfigError::Parse { location, message }
}

/// Where in `text` the error points: 1-based line and column (in characters).
fn line_column(text: &str, e: &toml::de::Error) -> Option<(usize, usize)> {
    let mut start = e.span()?.start.min(text.len());
    while !text.is_char_boundary(start) {
        start -= 1;
    }
    let before = &text[..start];
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    Some((before.matches('\n').count() + 1, before[line_start..].chars().count() + 1))
}

/// The dotted key of the line an error in reed's own TOML points at (`key = value` under
/// `[a.b]` is `a.b.key`), the way `toml::to_string` writes a table.
fn dotted_key_at(text: &str, e: &toml::de::Error) -> Option<String> {
    let (line, _) = line_column(text, e)?;
    let lines: Vec<&str> = text.lines().collect();
    let here = lines.get(line - 1)?.trim();
    let key = |l: &str| l.trim_start_matches('[').trim_end_matches(']').trim().trim_matches('"').to_string();
    if here.starts_with('[') {
        return Some(key(here));
    }
    let name = here.split_once('=')?.0.trim().trim_matches('"');
    let section = lines[..line - 1].iter().rev().map(|l| l.trim()).find(|l| l.starts_with('['));
    Some(match section {
        Some(s) => format!("{}.{name}", key(s)),
        None => name.to_string(),
    })
}

/// The parser's message without its excerpt of the text (that names a line, and the caller
/// says where), and for an unknown field or variant the nearest valid one instead of all of
/// them: ``unknown field `max_feedbak`, did you mean `max_feedback`?``.
fn toml_message(e: &toml::de::Error) -> String {
    let message = e.message().trim();
    for what in ["unknown field `", "unknown variant `"] {
        let Some(rest) = message.strip_prefix(what) else { continue };
        let Some((typed, rest)) = rest.split_once('`') else { continue };
        let Some(expected) = rest.strip_prefix(", expected ") else { continue };
        let names: Vec<&str> = expected
            .trim_start_matches("one of ")
            .split(", ")
            .flat_map(|n| n.split(" or "))
            .map(|n| n.trim().trim_matches('`'))
            .collect();
        if let Some(near) = did_you_mean(typed, &names) {
            return format!("{what}{typed}`, did you mean `{near}`?");
        }
    }
    message.to_string()
}

/// The name among `names` nearest to `typed` (edit distance, ignoring case), if near enough
/// to be a typo: at most one edit in three characters, at least one.
fn did_you_mean<'a>(typed: &str, names: &[&'a str]) -> Option<&'a str> {
    let typed = typed.to_lowercase();
    let reach = (typed.chars().count() / 3).max(1);
    names
        .iter()
        .map(|n| (edit_distance(&typed, &n.to_lowercase()), *n))
        .filter(|&(d, _)| d <= reach)
        .min_by_key(|&(d, _)| d)
        .map(|(_, n)| n)
}

/// Edits from `a` to `b`: insertions, deletions and substitutions of a character, and
/// swaps of two adjacent ones (`cdua` is one from `cuda`).
fn edit_distance(a: &str, b: &str) -> usize {
    let (a, b): (Vec<char>, Vec<char>) = (a.chars().collect(), b.chars().collect());
    // d[i][j]: from a[..i] to b[..j].
    let mut d = vec![vec![0; b.len() + 1]; a.len() + 1];
    for (i, row) in d.iter_mut().enumerate() {
        row[0] = i;
    }
    d[0] = (0..=b.len()).collect();
    for i in 1..=a.len() {
        for j in 1..=b.len() {
            let cost = usize::from(a[i - 1] != b[j - 1]);
            d[i][j] = (d[i - 1][j - 1] + cost).min(d[i - 1][j] + 1).min(d[i][j - 1] + 1);
            if i > 1 && j > 1 && a[i - 1] == b[j - 2] && a[i - 2] == b[j - 1] {
                d[i][j] = d[i][j].min(d[i - 2][j - 2] + 1);
            }
        }
    }
    d[a.len()][b.len()]
}

/// A config's field refused, and why.
fn bad(field: &'static str, reason: &str) -> Result<(), ConfigError> {
    Err(ConfigError::Invalid { field, reason: reason.to_string() })
}

// Every number in range and finite, sizes bounded by what this machine could hold: a NaN rate
// or a negative temperature otherwise trains on silently, and a huge size aborts on allocation
// mid-run.

/// Absent, or positive and finite.
fn positive(x: Option<f64>) -> bool {
    x.is_none_or(|v| v > 0.0 && v.is_finite())
}

/// Absent, or in (0, 1]: a learning rate above 1 (B-Pref's are 1e-4 … 1e-3) diverges at the
/// first update, and so rates are in (0, 1] as discounts are.
fn unit(x: Option<f64>) -> bool {
    x.is_none_or(|v| v > 0.0 && v <= 1.0)
}

/// Absent, or in 1..=hi.
fn within(x: Option<usize>, hi: usize) -> bool {
    x.is_none_or(|v| (1..=hi).contains(&v))
}

/// The widest network (hidden_dim² × hidden_depth): 256 MB of f32 weights, and more for its
/// optimiser; bigger than any CPU here steps in reasonable time.
const MAX_NET_WEIGHTS: u64 = 1 << 26;

/// Whether a network of `h` units × `d` layers (the task's defaults where absent) is wider than
/// [`MAX_NET_WEIGHTS`].
fn wide(h: Option<i64>, d: Option<usize>) -> bool {
    (h.unwrap_or(1024).max(0) as u64).pow(2) * d.unwrap_or(3) as u64 > MAX_NET_WEIGHTS
}

impl SacSection {
    fn validate(&self) -> Result<(), ConfigError> {
        let s = self;
        for (field, ok) in [("sac.lr", unit(s.lr)), ("sac.alpha_lr", unit(s.alpha_lr))] {
            if !ok {
                return bad(field, "must be a learning rate in (0, 1]");
            }
        }
        if !s.init_temperature.is_none_or(|t| t > 0.0 && t <= 1e3) {
            return bad("sac.init_temperature", "must be in (0, 1000]");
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
        if wide(s.hidden_dim, s.hidden_depth) {
            return bad("sac.hidden_dim", "hidden_dim² × hidden_depth must be at most 2^26 (64M weights a network)");
        }
        if s.critic_target_update_frequency == Some(0) || s.actor_update_frequency == Some(0) {
            return bad("sac.critic_target_update_frequency", "update frequencies must be positive");
        }
        Ok(())
    }
}

impl PpoSection {
    fn validate(&self) -> Result<(), ConfigError> {
        let p = self;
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
        if !unit(p.lr) {
            return bad("ppo.lr", "must be a learning rate in (0, 1]");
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
        if wide(p.hidden_dim, p.hidden_depth) {
            return bad("ppo.hidden_dim", "hidden_dim² × hidden_depth must be at most 2^26 (64M weights a network)");
        }
        Ok(())
    }
}

impl PebbleSection {
    fn validate(&self) -> Result<(), ConfigError> {
        let p = self;
        if p.reward_batch == 0 || p.max_feedback == 0 {
            return bad("pebble.reward_batch", "reward_batch and max_feedback must be positive");
        }
        if p.segment < 2 {
            return bad("pebble.segment", "must be at least 2");
        }
        if p.num_interact == 0 {
            return bad("pebble.num_interact", "must be positive");
        }
        // (Each state-entropy reward sorts k distances per row: B-Pref's k is 5.)
        if !(1..=1024).contains(&p.knn_k) {
            return bad("pebble.knn_k", "must be in 1..=1024");
        }
        if let Some((state, action)) = p.embed
            && !((1..=16_384).contains(&state) && (1..=16_384).contains(&action))
        {
            return bad("pebble.embed", "[state, action] embedding sizes, each in 1..=16384");
        }
        if p.reward_train_batch == Some(0) {
            return bad("pebble.reward_train_batch", "must be positive");
        }
        if !unit(Some(p.reward_lr)) {
            return bad("pebble.reward_lr", "must be a learning rate in (0, 1]");
        }
        if p.segment > 10_000 {
            return bad("pebble.segment", "must be at most 10000 (and at most an episode)");
        }
        if p.reward_update == 0 {
            return bad("pebble.reward_update", "must be positive");
        }
        Ok(())
    }
}

impl ReedSection {
    fn validate(&self) -> Result<(), ConfigError> {
        let r = self;
        if r.batch_size == Some(0) || r.epochs == Some(0) || r.k_step == Some(0) {
            return bad("reed.batch_size", "batch_size, epochs and k_step must be positive");
        }
        if !unit(r.lr) {
            return bad("reed.lr", "must be a learning rate in (0, 1]");
        }
        if !positive(r.temperature) {
            return bad("reed.temperature", "must be a positive, finite number");
        }
        if r.comparison_dim.is_some_and(|c| !(1..=4096).contains(&c)) {
            return bad("reed.comparison_dim", "must be in 1..=4096");
        }
        Ok(())
    }
}

/// The TOML sections of a [`RunConfig`] and the structs they are.
const SECTIONS: [(&str, &str); 6] = [
    ("sac", "SacSection"),
    ("ppo", "PpoSection"),
    ("pebble", "PebbleSection"),
    ("reed", "ReedSection"),
    ("device", "DeviceConfig"),
    ("transport", "TransportConfig"),
];

/// Each config field's doc comment, by (struct, field), read from the sources that declare
/// them: the docs live once, beside the fields.
fn field_docs() -> std::collections::HashMap<(&'static str, &'static str), Vec<&'static str>> {
    const SOURCES: [&str; 2] = [include_str!("config.rs"), include_str!("transport.rs")];
    let mut docs = std::collections::HashMap::new();
    for src in SOURCES {
        let (mut strukt, mut doc) = ("", Vec::new());
        for line in src.lines() {
            let t = line.trim();
            if let Some(name) = line.strip_prefix("pub struct ").and_then(|l| l.split([' ', '{']).next()) {
                strukt = name;
                // The struct's own doc, under the empty field name: its section's.
                docs.insert((strukt, ""), std::mem::take(&mut doc));
            } else if let Some(d) = t.strip_prefix("///") {
                doc.push(d.strip_prefix(' ').unwrap_or(d));
            } else if let Some(field) = line.strip_prefix("    pub ").and_then(|l| l.split_once(':')).map(|(f, _)| f) {
                if !field.contains(' ') && !doc.is_empty() {
                    docs.insert((strukt, field), std::mem::take(&mut doc));
                }
                doc.clear();
            } else if !t.starts_with("#[") {
                doc.clear();
            }
        }
    }
    docs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_a_resolved_config_prints_has_its_doc_above_it() {
        for preset in [
            "quick/walker-walk/sac",
            "quick/walker-walk/reed-contrastive/100/oracle",
            "tiny/walker-walk/prefppo/50/oracle",
        ] {
            let mut cfg = preset.parse::<crate::presets::Preset>().unwrap().config();
            // Every optional key present, as `resolve` fills them in.
            cfg.transport.mode = Some(crate::transport::Mode::Peer);
            cfg.transport.multicast_scouting = Some(false);
            cfg.transport.zenoh_config = Some("z.json5".into());
            cfg.transport.wait_before_close_us = Some(1);
            cfg.num_seed_steps = Some(1000);
            cfg.replay_capacity = Some(1000);
            let text = cfg.to_documented_toml();
            let lines: Vec<&str> = text.lines().collect();
            let mut keys = 0;
            for (i, line) in lines.iter().enumerate() {
                if line.contains(" = ") && !line.starts_with(' ') && !line.starts_with('#') {
                    keys += 1;
                    assert!(i > 0 && lines[i - 1].starts_with('#'), "{preset}: `{line}` has no doc above it:\n{text}");
                }
            }
            assert!(keys > 20, "{preset}: {keys} keys");
            let sac = lines.iter().position(|l| *l == "[sac]").unwrap();
            assert!(lines[sac - 1].starts_with("# SAC settings"), "a section's doc above its header:\n{text}");
            assert!(!lines[sac + 1].starts_with("# SAC settings"), "a section's doc is not its first key's:\n{text}");
            let back: RunConfig = toml::from_str(&text).unwrap();
            assert_eq!(back, cfg, "the comments change nothing");
        }
    }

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
            ("reed.temperature=0", "reed.temperature"),
            // What passed validation and then crashed or misled (the reliability audit's T12).
            ("sac.lr=1e300", "sac.lr"),
            ("sac.alpha_lr=2", "sac.alpha_lr"),
            ("sac.init_temperature=1e300", "sac.init_temperature"),
            ("device.threads=100000", "device.threads"),
            ("pebble.embed=[-3, 0]", "pebble.embed"),
            ("pebble.embed=[20, 0]", "pebble.embed"),
            ("pebble.knn_k=1000000000", "pebble.knn_k"),
            ("pebble.reward_lr=10", "pebble.reward_lr"),
            ("reed.lr=1e300", "reed.lr"),
        ] {
            let e = base.with_overrides(&[set.to_string()]).unwrap_err().to_string();
            assert!(e.contains(&format!("`{field}`")), "{set}: {e}");
        }
        let wide = ["sac.hidden_dim=16384".to_string(), "sac.hidden_depth=16".to_string()];
        let e = base.with_overrides(&wide).unwrap_err().to_string();
        assert!(e.contains("`sac.hidden_dim`") && e.contains("2^26"), "{e}");
        // The widest networks reed's presets use still pass.
        base.with_overrides(&["sac.hidden_dim=1024".to_string(), "sac.hidden_depth=3".to_string()]).unwrap();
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
        assert_eq!(e, "config: `sac.lr`: must be a learning rate in (0, 1]");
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

    fn learned() -> RunConfig {
        let pebble = "[pebble]\nnum_interact = 20000\nmax_feedback = 100\nreward_batch = 10\n";
        RunConfig::from_toml(&format!("{}{pebble}", MINIMAL.replace("\"true\"", "\"learned\""))).unwrap()
    }

    /// `--set pebble.max_feedbak=30`: the flag as given and a suggestion, not a line of the
    /// TOML the overrides were merged into (the user never saw it).
    #[test]
    fn a_mistyped_set_names_the_flag_and_what_was_meant() {
        let c = learned();
        let sets = ["sac.batch_size=64", "pebble.max_feedbak=30"].map(String::from);
        let e = c.with_overrides(&sets).unwrap_err().to_string();
        assert_eq!(e, "--set pebble.max_feedbak=30: unknown field `max_feedbak`, did you mean `max_feedback`?");
        let e = c.with_overrides(&["pebbel.max_feedback=30".into()]).unwrap_err().to_string();
        assert!(e.starts_with("--set pebbel.max_feedback=30: unknown field `pebbel`, did you mean `pebble`?"), "{e}");
        let e = c.with_overrides(&["device.kind=cdua".into()]).unwrap_err().to_string();
        assert!(e.starts_with("--set device.kind=cdua: unknown variant `cdua`, did you mean `cuda`?"), "{e}");
        // Nothing near: the valid keys, as serde lists them.
        let e = c.with_overrides(&["sac.nope=1".into()]).unwrap_err().to_string();
        assert!(e.starts_with("--set sac.nope=1: unknown field `nope`, expected one of `lr`, "), "{e}");
        // A bad value: which of the sets it was.
        let sets = ["sac.batch_size=64", "pebble.max_feedback=lots", "sac.lr=0.001"].map(String::from);
        let e = c.with_overrides(&sets).unwrap_err().to_string();
        assert!(e.starts_with("--set pebble.max_feedback=lots: invalid type: string \"lots\""), "{e}");
        for e in [&e, &c.with_overrides(&["pebble.max_feedbak=30".into()]).unwrap_err().to_string()] {
            assert!(!e.contains("line") && !e.contains("column") && !e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn did_you_mean_is_the_nearest_name_within_reach() {
        let names = ["num_interact", "max_feedback", "reward_batch"];
        assert_eq!(did_you_mean("max_feedbak", &names), Some("max_feedback"));
        assert_eq!(did_you_mean("MAX_FEEDBACK", &names), Some("max_feedback"));
        assert_eq!(did_you_mean("num_iteract", &names), Some("num_interact"));
        assert_eq!(did_you_mean("nope", &names), None);
        assert_eq!(did_you_mean("batch", &names), None);
        assert_eq!(did_you_mean("cdua", &["cpu", "cuda", "auto"]), Some("cuda"));
        let d = |a, b| edit_distance(a, b);
        assert_eq!((d("kitten", "sitting"), d("", "ab"), d("é", "e"), d("ab", "ba"), d("abc", "abc")), (3, 2, 1, 1, 0));
    }

    /// A config file's error names the file and the line and column in it (once, whatever
    /// prints its causes), with the same suggestion.
    #[test]
    fn a_config_file_error_names_the_file_and_its_line() {
        let dir = std::env::temp_dir().join(format!("reed-config-error-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.toml");
        let learned = MINIMAL.replace("\"true\"", "\"learned\"");
        std::fs::write(
            &path,
            format!("{learned}[pebble]\nnum_interact = 20000\n  max_feedbak = 100\nreward_batch = 10\n"),
        )
        .unwrap();
        let err = RunConfig::from_file(&path).unwrap_err();
        let want = format!("{}:7:3: unknown field `max_feedbak`, did you mean `max_feedback`?", path.display());
        assert_eq!(err.to_string(), want);
        assert_eq!(crate::cli::message(&err), want);
        std::fs::write(&path, format!("{MINIMAL}[sac]\nlr = -1.0\n")).unwrap();
        let err = RunConfig::from_file(&path).unwrap_err();
        let want = format!("{}: `sac.lr`: must be a learning rate in (0, 1]", path.display());
        assert_eq!((err.to_string(), crate::cli::message(&err)), (want.clone(), want));
        std::fs::remove_file(&path).unwrap();
        let err = RunConfig::from_file(&path).unwrap_err();
        let text = crate::cli::message(&err);
        assert!(text.starts_with(&format!("reading config {}: ", path.display())), "{text}");
        assert_eq!(text.matches("No such file").count(), 1, "{text}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
