//! Named run presets: every configuration of the paper's DMC and Meta-World experiments (SAC /
//! PEBBLE and PPO / PrefPPO, with and without REED), and quick versions that fit a 2-core CPU.
//!
//! A preset is named `SCALE/TASK/METHOD[/FEEDBACK/TEACHER]`, e.g.
//! `paper/walker-walk/reed-contrastive/100/oracle` or `quick/cheetah-run/sac`. The SAC
//! baseline takes no feedback amount or teacher. `reed-learner presets` lists them all and
//! `reed-learner preset NAME` prints one as TOML to copy and edit.
//!
//! What the paper fixes (appendix Tables 4–6) and what is left to the per-task defaults the
//! learner already applies (SAC's learning rate, REED's optimiser/lr/epochs/batch, SAF's
//! embedding sizes) stays absent here, so there is one source for each number.

use std::fmt;
use std::str::FromStr;

use reed_task::TaskName;

use crate::config::{
    Algorithm, DeviceConfig, DeviceKind, PebbleSection, PpoSection, ReedSection, RewardNet, RewardSource, RunConfig,
    SacSection, Sampler, SprObjective,
};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PresetError {
    #[error(
        "preset `{0}`: expected SCALE/TASK/METHOD[/FEEDBACK/TEACHER], e.g. quick/cheetah-run/reed-contrastive/100/oracle"
    )]
    Shape(String),
    #[error("preset `{name}`: unknown {what} `{value}` (one of: {choices})")]
    Unknown { name: String, what: &'static str, value: String, choices: String },
    #[error("preset `{0}`: the SAC and PPO baselines train on the true reward and take no feedback amount or teacher")]
    SacWithFeedback(String),
}

/// How long and how large a run is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scale {
    /// The paper's settings (500k steps walker/cheetah, 1M quadruped, SAC 2×1024 batch 512).
    Paper,
    /// 100k steps, SAC 2×256 batch 256, ten rounds of M = amount / 10 with K = 6k from 10k on
    /// (the paper's M, not its K of 20k), so every round is over by 64k, before 2/3 of the
    /// run: a scale at which walker's SAC baseline learns to walk.
    Long,
    /// 30k steps, SAC 2×256 batch 256, K = 5k, five feedback rounds: one seed of one method in
    /// about 6 (SAC, PEBBLE) to 10–14 (REED) minutes on one core here.
    Quick,
    /// 4000 steps, SAC 2×64 batch 128, K = 300, five rounds: a smoke run of the whole system
    /// (tests, `run_local.sh --preset tiny`) in well under a minute of learning.
    Tiny,
}

/// What trains the policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Method {
    /// SAC on the true reward: the normalising baseline.
    Sac,
    /// PEBBLE with its base reward net.
    Pebble,
    /// PEBBLE with the SAF reward net and no REED: the architecture ablation.
    PebbleSaf,
    /// PEBBLE + REED, SimSiam objective.
    ReedSimsiam,
    /// PEBBLE + REED, contrastive (NT-Xent) objective.
    ReedContrastive,
    /// PPO on the true reward: PrefPPO's normalising baseline.
    Ppo,
    /// PrefPPO with its base reward net.
    PrefPpo,
    /// PrefPPO + REED, SimSiam objective.
    PrefPpoSimsiam,
    /// PrefPPO + REED, contrastive objective.
    PrefPpoContrastive,
}

pub const SCALES: [(&str, Scale); 4] =
    [("paper", Scale::Paper), ("long", Scale::Long), ("quick", Scale::Quick), ("tiny", Scale::Tiny)];
/// The tasks with presets: DeepMind Control's three and Meta-World's two.
pub const TASKS: [TaskName; 5] =
    [TaskName::WalkerWalk, TaskName::CheetahRun, TaskName::QuadrupedWalk, TaskName::ButtonPress, TaskName::SweepInto];
pub const METHODS: [(&str, Method); 9] = [
    ("sac", Method::Sac),
    ("pebble", Method::Pebble),
    ("pebble-saf", Method::PebbleSaf),
    ("reed-simsiam", Method::ReedSimsiam),
    ("reed-contrastive", Method::ReedContrastive),
    ("ppo", Method::Ppo),
    ("prefppo", Method::PrefPpo),
    ("prefppo-simsiam", Method::PrefPpoSimsiam),
    ("prefppo-contrastive", Method::PrefPpoContrastive),
];
/// Table 5's DMC feedback amounts.
pub const FEEDBACK: [usize; 5] = [1000, 500, 200, 100, 50];
/// Table 5's Meta-World feedback amounts.
pub const FEEDBACK_METAWORLD: [usize; 4] = [20_000, 10_000, 5000, 2500];

/// The feedback amounts a task's presets offer.
pub fn feedback_amounts(task: TaskName) -> &'static [usize] {
    if task.is_metaworld() { &FEEDBACK_METAWORLD } else { &FEEDBACK }
}
/// B-Pref's six scripted teachers.
pub const TEACHERS: [&str; 6] = {
    let k = crate::TeacherKind::ALL;
    [k[0].name(), k[1].name(), k[2].name(), k[3].name(), k[4].name(), k[5].name()]
};

impl Method {
    pub fn name(self) -> &'static str {
        METHODS.iter().find(|(_, m)| *m == self).map(|(n, _)| *n).expect("every method is listed")
    }

    /// The method a config runs, whatever its origin (preset or hand-written TOML).
    pub fn of(cfg: &RunConfig) -> Method {
        let sac = match (&cfg.reward, &cfg.pebble, &cfg.reed) {
            (RewardSource::True, _, _) | (_, None, _) => Method::Sac,
            (_, _, Some(r)) if r.objective == SprObjective::Simsiam => Method::ReedSimsiam,
            (_, _, Some(_)) => Method::ReedContrastive,
            (_, Some(p), None) if p.reward_net == RewardNet::Saf => Method::PebbleSaf,
            _ => Method::Pebble,
        };
        match (cfg.algorithm, sac) {
            (Algorithm::Sac, m) => m,
            (Algorithm::Ppo, Method::Sac) => Method::Ppo,
            (Algorithm::Ppo, Method::ReedSimsiam) => Method::PrefPpoSimsiam,
            (Algorithm::Ppo, Method::ReedContrastive) => Method::PrefPpoContrastive,
            (Algorithm::Ppo, _) => Method::PrefPpo,
        }
    }

    /// The policy learner behind the method.
    pub fn algorithm(self) -> Algorithm {
        match self {
            Method::Ppo | Method::PrefPpo | Method::PrefPpoSimsiam | Method::PrefPpoContrastive => Algorithm::Ppo,
            _ => Algorithm::Sac,
        }
    }

    /// The true-reward baseline its normalised return is measured against (SAC or PPO).
    pub fn baseline(self) -> Method {
        match self.algorithm() {
            Algorithm::Sac => Method::Sac,
            Algorithm::Ppo => Method::Ppo,
        }
    }

    /// Trains on the true reward (a baseline: no feedback amount, no teacher).
    pub fn is_baseline(self) -> bool {
        self == self.baseline()
    }

    /// Trains its reward model's encoders with REED's SPR task.
    pub fn uses_reed(self) -> bool {
        matches!(
            self,
            Method::ReedSimsiam | Method::ReedContrastive | Method::PrefPpoSimsiam | Method::PrefPpoContrastive
        )
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Preset {
    pub scale: Scale,
    pub task: TaskName,
    pub method: Method,
    /// `(feedback amount, teacher)`; `None` for SAC.
    pub feedback: Option<(usize, &'static str)>,
}

fn pick<T: Copy>(name: &str, what: &'static str, value: &str, table: &[(&'static str, T)]) -> Result<T, PresetError> {
    table.iter().find(|(n, _)| *n == value).map(|(_, t)| *t).ok_or_else(|| PresetError::Unknown {
        name: name.to_string(),
        what,
        value: value.to_string(),
        choices: table.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", "),
    })
}

impl FromStr for Preset {
    type Err = PresetError;
    fn from_str(name: &str) -> Result<Preset, PresetError> {
        let parts: Vec<&str> = name.split('/').collect();
        if parts.len() != 3 && parts.len() != 5 {
            return Err(PresetError::Shape(name.to_string()));
        }
        let scale = pick(name, "scale", parts[0], &SCALES)?;
        let task = pick(name, "task", parts[1], &TASKS.map(|t| (t.as_str(), t)))?;
        let method = pick(name, "method", parts[2], &METHODS)?;
        let feedback = match (&parts[3..], method.is_baseline()) {
            ([], true) => None,
            ([], false) => return Err(PresetError::Shape(name.to_string())),
            (_, true) => return Err(PresetError::SacWithFeedback(name.to_string())),
            ([amount, teacher], _) => {
                let amount = amount.parse().ok().filter(|a| feedback_amounts(task).contains(a)).ok_or_else(|| {
                    PresetError::Unknown {
                        name: name.to_string(),
                        what: "feedback amount",
                        value: amount.to_string(),
                        choices: feedback_amounts(task).iter().map(|a| a.to_string()).collect::<Vec<_>>().join(", "),
                    }
                })?;
                Some((amount, pick(name, "teacher", teacher, &TEACHERS.map(|t| (t, t)))?))
            }
            _ => unreachable!("length checked above"),
        };
        Ok(Preset { scale, task, method, feedback })
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let scale = SCALES.iter().find(|(_, s)| *s == self.scale).map(|(n, _)| *n).expect("listed");
        write!(f, "{scale}/{}/{}", self.task, self.method)?;
        if let Some((amount, teacher)) = self.feedback {
            write!(f, "/{amount}/{teacher}")?;
        }
        Ok(())
    }
}

impl Preset {
    /// Every preset: 4 scales × (3 DMC tasks × (2 baselines + 7 methods × 5 amounts × 6
    /// teachers) + 2 Meta-World tasks × (2 + 7 × 4 × 6)).
    pub fn all() -> Vec<Preset> {
        let mut out = Vec::new();
        for (_, scale) in SCALES {
            for task in TASKS {
                for (_, method) in METHODS {
                    if method.is_baseline() {
                        out.push(Preset { scale, task, method, feedback: None });
                        continue;
                    }
                    for &amount in feedback_amounts(task) {
                        for teacher in TEACHERS {
                            out.push(Preset { scale, task, method, feedback: Some((amount, teacher)) });
                        }
                    }
                }
            }
        }
        out
    }

    /// The run directory name: the preset's path with `-` for `/`.
    pub fn run_name(&self) -> String {
        self.to_string().replace('/', "-")
    }

    pub fn config(&self) -> RunConfig {
        if self.method.algorithm() == Algorithm::Ppo {
            return self.ppo_config();
        }
        let mw = self.metaworld();
        // The long and quick scales' SAC: 2 × 256 (Meta-World 3 × 256), batch 256.
        let small_sac = SacSection {
            hidden_dim: Some(256),
            hidden_depth: Some(if mw { 3 } else { 2 }),
            batch_size: Some(256),
            ..Default::default()
        };
        let (num_train_steps, num_seed_steps, num_unsup_steps, num_interact, rounds, eval_frequency, episodes, sac) =
            match self.scale {
                // Table 4 (SAC's lr and Meta-World's 3 × 256 / batch 1024 are the learner's
                // per-task defaults), Table 5's K; B-Pref's 1000 seed steps and 9000
                // unsupervised steps, evaluation every 10k over 10 episodes. M: Table 5 pairs
                // each amount with M = amount / 10 (DMC) or amount / 200 (Meta-World).
                // The SAC baseline's seed steps are B-Pref's `train_SAC.py` (`config/train.yaml`:
                // `num_seed_steps: 5000`); PEBBLE's are `train_PEBBLE.yaml`'s 1000.
                Scale::Paper => (
                    self.paper_steps(),
                    if self.method == Method::Sac { 5000 } else { 1000 },
                    9000,
                    self.paper_interact(),
                    if mw { 200 } else { 10 },
                    10_000,
                    10,
                    SacSection::default(),
                ),
                // 1000 seed and 9000 unsupervised steps as the paper's; ten rounds at 10k, 16k …
                // 64k; evaluation every 5k over 10 episodes.
                Scale::Long => (100_000, 1000, 9000, 6000, 10, 5000, 10, small_sac.clone()),
                // Every number scaled to 30k steps; M = amount / 5 so the budget is spent in
                // five rounds (5k … 25k) and the last 5k steps train on the final reward.
                // The SAC baseline keeps PEBBLE's 1000 seed steps, not `train_SAC.py`'s 5000:
                // those are 1 % of the paper's 500k-step run but would be 17 % of this one,
                // a handicap on the divisor that would inflate every normalised return.
                Scale::Quick => (30_000, 1000, 4000, 5000, 5, 2500, 5, small_sac.clone()),
                // The first round at 2000 steps: by then two actors have each finished an
                // episode (segments come from whole episodes); rounds 2000 … 3200.
                Scale::Tiny => (
                    4000,
                    500,
                    1500,
                    300,
                    5,
                    1000,
                    2,
                    SacSection {
                        hidden_dim: Some(64),
                        hidden_depth: Some(2),
                        batch_size: Some(128),
                        ..Default::default()
                    },
                ),
            };
        let pebble = self.pebble(num_unsup_steps, num_interact, rounds, 3e-4);
        RunConfig {
            name: self.run_name(),
            task: self.task,
            seed: 0,
            reward: if self.feedback.is_some() { RewardSource::Learned } else { RewardSource::True },
            reward_model: None,
            algorithm: Algorithm::Sac,
            num_train_steps,
            num_seed_steps: Some(num_seed_steps),
            eval_frequency,
            num_eval_episodes: episodes,
            replay_capacity: None,
            sac,
            ppo: PpoSection::default(),
            pebble,
            reed: self.reed(),
            // The paper's scale is GPU work where there is a GPU; the smaller ones are sized
            // for a CPU core.
            device: DeviceConfig {
                threads: 1,
                kind: if self.scale == Scale::Paper { DeviceKind::Auto } else { DeviceKind::Cpu },
                ..Default::default()
            },
            transport: Default::default(),
        }
    }

    /// The preference schedule, PEBBLE's and PrefPPO's alike (Table 5; they differ in the
    /// reward learning rate): the budget spread over `rounds` rounds of M = amount / rounds.
    fn pebble(&self, num_unsup_steps: u64, num_interact: u64, rounds: usize, reward_lr: f64) -> Option<PebbleSection> {
        self.feedback.map(|(amount, teacher)| PebbleSection {
            num_unsup_steps,
            num_interact,
            max_feedback: amount,
            reward_batch: amount / rounds,
            segment: self.segment(),
            sampler: Sampler::Disagreement,
            reward_net: self.reward_net(),
            embed: None,
            reset_update: 100,
            reward_update: self.reward_update(),
            reward_train_batch: None,
            reward_lr,
            knn_k: 5,
            teacher: teacher.parse().expect("a preset's teacher is one of TeacherKind::ALL"),
            // The code behind the paper's Table 9: B-Pref's `train_PEBBLE.py` (and ml-reed's
            // `reed/algorithms/pebble.py`) pass ε·margin to setters that multiply by ε again,
            // so rounds after the first use ε²·margin; B-Pref's `train_PrefPPO.py` uses
            // ε·margin every round.
            bpref_eps_squared: self.method.algorithm() == Algorithm::Sac,
            initial_preferences: None,
        })
    }

    /// Reward-training epochs per round at most, as the experiments behind the paper ran them
    /// (not `train_PEBBLE.yaml`'s default 200, which no experiment script uses): B-Pref's
    /// `scripts/*/run_PEBBLE.sh` and ml-reed's task configs set `reward_update` 50 (DMC) and
    /// 10 (Meta-World); B-Pref's `scripts/*/run_PrefPPO.sh` set `--re-update` 100 (DMC) and
    /// 50 (Meta-World). Every round still stops early at 97 % train accuracy. The tiny smoke
    /// scale stops at 20 at most.
    fn reward_update(&self) -> usize {
        let epochs = match (self.method.algorithm(), self.metaworld()) {
            (Algorithm::Sac, false) => 50,
            (Algorithm::Sac, true) => 10,
            (Algorithm::Ppo, false) => 100,
            (Algorithm::Ppo, true) => 50,
        };
        if self.scale == Scale::Tiny { epochs.min(20) } else { epochs }
    }

    fn metaworld(&self) -> bool {
        self.task.is_metaworld()
    }

    /// Table 4's total steps: 1M for quadruped and sweep-into, 500k the others.
    fn paper_steps(&self) -> u64 {
        if matches!(self.task, TaskName::QuadrupedWalk | TaskName::SweepInto) { 1_000_000 } else { 500_000 }
    }

    /// Table 5's K: 30k quadruped, 5k Meta-World, 20k walker and cheetah.
    fn paper_interact(&self) -> u64 {
        match self.task {
            TaskName::QuadrupedWalk => 30_000,
            t if t.is_metaworld() => 5000,
            _ => 20_000,
        }
    }

    /// Table 5's segment length: 50 DMC, 25 Meta-World.
    fn segment(&self) -> usize {
        if self.metaworld() { 25 } else { 50 }
    }

    fn reward_net(&self) -> RewardNet {
        match self.method {
            Method::Pebble | Method::PrefPpo => RewardNet::Base,
            _ => RewardNet::Saf,
        }
    }

    fn reed(&self) -> Option<ReedSection> {
        let objective = match self.method {
            Method::ReedSimsiam | Method::PrefPpoSimsiam => Some(SprObjective::Simsiam),
            Method::ReedContrastive | Method::PrefPpoContrastive => Some(SprObjective::Contrastive),
            _ => None,
        };
        objective.map(|objective| ReedSection {
            objective,
            temperature: None,
            optimizer: None,
            lr: None,
            // Table 6's epochs at the paper and quick scales alike, with no step cap: a cap
            // in steps starves the later rounds (at quick, 5000 steps was 12 epochs in the
            // first round and 2.4 in the fifth) and PEBBLE loses nothing to it. The tiny
            // smoke scale trains 1 epoch a round, the same in every round.
            epochs: if self.scale == Scale::Tiny { Some(1) } else { None },
            batch_size: None,
            comparison_dim: None,
            heads: None,
            k_step: None,
            max_steps_per_update: None,
        })
    }

    /// PPO and PrefPPO: Table 4's PPO (the learner's per-task defaults) and Table 5's schedule
    /// with PrefPPO's reward learning rate (5e-4 DMC); B-Pref's PrefPPO pre-trains on the
    /// state entropy for 32k steps.
    fn ppo_config(&self) -> RunConfig {
        let mw = self.metaworld();
        let (num_train_steps, num_unsup_steps, num_interact, rounds, eval_frequency, episodes, ppo) = match self.scale {
            Scale::Paper => (
                self.paper_steps(),
                32_000,
                self.paper_interact(),
                if mw { 200 } else { 10 },
                10_000,
                10,
                PpoSection::default(),
            ),
            // PPO is cheap here (~4000 steps/s on one core): the paper's schedule (32k
            // unsupervised steps, K = 20k, M = amount / 10) over 300k steps, five evaluation
            // episodes, and REED at Table 6's epochs like the SAC quick preset.
            Scale::Quick => (300_000, 32_000, self.paper_interact().min(20_000), 10, 10_000, 5, PpoSection::default()),
            // PPO's quick scale is already the paper's schedule shape; its long one is the
            // paper's length (500k, 1M) with that schedule.
            Scale::Long => {
                (self.paper_steps(), 32_000, self.paper_interact().min(20_000), 10, 10_000, 5, PpoSection::default())
            }
            // Two envs × 250 steps a round: the first episodes end at 2000 steps, the rounds
            // at 2000 … 3200.
            Scale::Tiny => (
                4000,
                2000,
                300,
                5,
                1000,
                2,
                PpoSection {
                    n_envs: Some(2),
                    rollout: Some(250),
                    batch_size: Some(125),
                    hidden_dim: Some(64),
                    hidden_depth: Some(2),
                    unsup_epochs: Some(4),
                    epochs: Some(4),
                    ..Default::default()
                },
            ),
        };
        // Table 5: PrefPPO's reward learning rate, 5e-4 DMC, 3e-4 Meta-World.
        let pebble = self.pebble(num_unsup_steps, num_interact, rounds, if mw { 3e-4 } else { 5e-4 });
        RunConfig {
            name: self.run_name(),
            task: self.task,
            seed: 0,
            reward: if self.feedback.is_some() { RewardSource::Learned } else { RewardSource::True },
            reward_model: None,
            algorithm: Algorithm::Ppo,
            num_train_steps,
            num_seed_steps: None,
            eval_frequency,
            num_eval_episodes: episodes,
            replay_capacity: None,
            sac: SacSection::default(),
            ppo,
            pebble,
            reed: self.reed(),
            device: DeviceConfig {
                threads: 1,
                kind: if self.scale == Scale::Paper { DeviceKind::Auto } else { DeviceKind::Cpu },
                ..Default::default()
            },
            transport: Default::default(),
        }
    }
}

/// The flags that pick a run: a config file or a preset, and overrides of its name and seed.
#[derive(Debug, Clone, clap::Args)]
pub struct RunSelection {
    /// A run config (TOML); see deploy/configs/.
    #[arg(long, required_unless_present = "preset", conflicts_with = "preset")]
    pub config: Option<std::path::PathBuf>,
    /// A named preset instead of a config, e.g. quick/cheetah-run/reed-contrastive/100/oracle
    /// (`reed-learner presets` lists them).
    #[arg(long)]
    pub preset: Option<Preset>,
    /// Overrides the config's `name`.
    #[arg(long)]
    pub name: Option<String>,
    /// Overrides the config's `seed`.
    #[arg(long)]
    pub seed: Option<u32>,
    /// Overrides one key of the config: `--set reed.heads=paper`, `--set sac.batch_size=128`
    /// (dotted TOML paths; repeatable). Checked like the config file.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl RunSelection {
    /// The config, overrides applied and validated again (a bad `--name` is refused like a
    /// bad config).
    pub fn resolve(&self) -> Result<RunConfig, crate::config::ConfigError> {
        let mut cfg = match (&self.config, &self.preset) {
            (Some(path), _) => RunConfig::from_file(path)?,
            (None, Some(p)) => p.config(),
            (None, None) => {
                return Err(crate::config::ConfigError::Invalid {
                    field: "config",
                    reason: "give --config FILE or --preset NAME".into(),
                });
            }
        };
        if let Some(n) = &self.name {
            cfg.name = n.clone();
        }
        if let Some(s) = self.seed {
            cfg.seed = s;
        }
        let mut cfg = cfg.with_overrides(&self.set)?;
        // A task file named relative to where the command ran is recorded absolute, so the
        // run's config.toml means the same file to a resume, an actor that asks the learner
        // and a report started elsewhere on this host. (One that does not exist is left as
        // given: reading it fails with its own message.)
        if let Some(f) = cfg.task.file()
            && let Ok(abs) = std::fs::canonicalize(f.path())
            && let Some(abs) = abs.to_str()
        {
            cfg.task = format!("{}{abs}", reed_task::TaskFile::PREFIX).parse().unwrap_or(cfg.task);
        }
        RunConfig::from_toml(&cfg.to_toml()).map_err(|e| match (e, &self.name) {
            // The name that was refused is the flag's, not the config's.
            (crate::config::ConfigError::Invalid { field: "name", reason }, Some(n)) => {
                crate::config::ConfigError::Flag { flag: format!("--name {n}"), reason }
            }
            (e, _) => e,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_round_trips_and_validates() {
        let all = Preset::all();
        assert_eq!(all.len(), 4 * (3 * (2 + 7 * 5 * 6) + 2 * (2 + 7 * 4 * 6)));
        for p in all {
            let parsed: Preset = p.to_string().parse().unwrap();
            assert_eq!(parsed, p);
            let cfg = p.config();
            RunConfig::from_toml(&cfg.to_toml()).unwrap_or_else(|e| panic!("{p}: {e}"));
            assert_eq!(Method::of(&cfg), p.method, "{p}");
            // The paper's Meta-World schedule (K = 5k, M = amount / 200) does not spend its budget
            // within the run's steps; every other preset does.
            if let Some(pb) = cfg.pebble.as_ref().filter(|_| !(p.metaworld() && p.scale == Scale::Paper)) {
                let first = cfg.seed_steps() + pb.num_unsup_steps;
                let rounds = pb.max_feedback.div_ceil(pb.reward_batch) as u64;
                let last = first + (rounds - 1) * pb.num_interact;
                assert!(last < cfg.num_train_steps, "{p}: the budget is not spent before the run ends");
            }
        }
    }

    #[test]
    fn paper_preset_carries_table_5() {
        let p: Preset = "paper/quadruped-walk/reed-simsiam/50/mistake".parse().unwrap();
        let cfg = p.config();
        assert_eq!(cfg.num_train_steps, 1_000_000);
        let pb = cfg.pebble.unwrap();
        assert_eq!((pb.num_interact, pb.max_feedback, pb.reward_batch, pb.segment), (30_000, 50, 5, 50));
        assert_eq!(pb.teacher, crate::TeacherKind::Mistake);
        assert_eq!(cfg.reed.unwrap().max_steps_per_update, None);
        let cfg = "paper/cheetah-run/prefppo-contrastive/100/oracle".parse::<Preset>().unwrap().config();
        assert_eq!((cfg.algorithm, cfg.seed_steps(), cfg.num_train_steps), (Algorithm::Ppo, 0, 500_000));
        let pb = cfg.pebble.unwrap();
        assert_eq!((pb.num_unsup_steps, pb.num_interact, pb.reward_batch, pb.reward_lr), (32_000, 20_000, 10, 5e-4));
        assert_eq!(cfg.ppo, PpoSection::default(), "Table 4's PPO comes from the learner's per-task defaults");
        let cfg = "paper/sweep-into/reed-contrastive/2500/oracle".parse::<Preset>().unwrap().config();
        assert_eq!(cfg.num_train_steps, 1_000_000);
        let pb = cfg.pebble.unwrap();
        assert_eq!((pb.num_interact, pb.reward_batch, pb.segment), (5000, 12, 25));
        assert!("quick/button-press/pebble/100/oracle".parse::<Preset>().is_err(), "DMC amounts are not Meta-World's");
        let err = "quick/cheetah-run/ppo/100/oracle".parse::<Preset>().unwrap_err();
        assert!(matches!(err, PresetError::SacWithFeedback(_)));
    }

    #[test]
    fn presets_train_reward_and_reed_as_the_code_behind_the_paper() {
        let cfg = |name: &str| name.parse::<Preset>().unwrap().config();
        for scale in ["paper", "quick"] {
            // REED at Table 6's epochs in every round, no step cap (quick capped 5000 steps).
            let c = cfg(&format!("{scale}/walker-walk/reed-contrastive/100/oracle"));
            let r = c.reed.unwrap();
            assert_eq!((r.epochs, r.max_steps_per_update, r.heads), (None, None, None));
            // Reward training: minibatch M (absent = reward_batch), 50 epochs DMC; thresholds
            // ε²·margin after the first round (B-Pref's and ml-reed's PEBBLE).
            let p = c.pebble.unwrap();
            assert_eq!((p.reward_train_batch, p.reward_update, p.bpref_eps_squared), (None, 50, true));
            let p = cfg(&format!("{scale}/button-press/pebble/5000/oracle")).pebble.unwrap();
            assert_eq!(p.reward_update, 10);
            // PrefPPO: B-Pref's `--re-update` 100 DMC / 50 Meta-World and ε·margin.
            let p = cfg(&format!("{scale}/cheetah-run/prefppo/100/skip")).pebble.unwrap();
            assert_eq!((p.reward_update, p.bpref_eps_squared), (100, false));
            assert_eq!(cfg(&format!("{scale}/sweep-into/prefppo/5000/oracle")).pebble.unwrap().reward_update, 50);
        }
        // The SAC baseline's seed steps: train_SAC.py's 5000 at the paper's scale.
        assert_eq!(cfg("paper/walker-walk/sac").seed_steps(), 5000);
        assert_eq!(cfg("paper/walker-walk/pebble/100/oracle").seed_steps(), 1000);
        assert_eq!(cfg("quick/walker-walk/sac").seed_steps(), 1000);
        // The long scale: the paper's schedule shape over 100k steps, every round before 2/3.
        let c = cfg("long/walker-walk/reed-contrastive/100/oracle");
        let p = c.pebble.as_ref().unwrap();
        assert_eq!((c.num_train_steps, c.seed_steps(), p.num_unsup_steps), (100_000, 1000, 9000));
        assert_eq!(
            (p.num_interact, p.reward_batch, c.sac.hidden_dim, c.sac.batch_size),
            (6000, 10, Some(256), Some(256))
        );
        let last = c.seed_steps() + p.num_unsup_steps + (p.max_feedback / p.reward_batch - 1) as u64 * p.num_interact;
        assert!(last * 3 <= c.num_train_steps * 2, "the last round at {last}");
        // The smoke scale bounds REED in epochs, the same in every round.
        let r = cfg("tiny/walker-walk/reed-simsiam/50/oracle").reed.unwrap();
        assert_eq!((r.epochs, r.max_steps_per_update), (Some(1), None));
    }

    #[test]
    fn bad_names_say_what_is_wrong() {
        let err = "quick/cheetah-run/reed".parse::<Preset>().unwrap_err().to_string();
        assert!(err.contains("unknown method `reed`") && err.contains("reed-contrastive"), "{err}");
        let err = "quick/cheetah-run/sac/100/oracle".parse::<Preset>().unwrap_err();
        assert!(matches!(err, PresetError::SacWithFeedback(_)));
        let err = "quick/cheetah-run/pebble".parse::<Preset>().unwrap_err();
        assert!(matches!(err, PresetError::Shape(_)));
        let err = "quick/cheetah-run/pebble/300/oracle".parse::<Preset>().unwrap_err().to_string();
        assert!(err.contains("feedback amount `300`"), "{err}");
    }

    /// What the flags pick is refused naming the flag: `--name`, `--set` (no line of the TOML
    /// the overrides were merged into).
    #[test]
    fn a_refused_selection_names_its_flag() {
        let pick = |name: Option<&str>, set: &[&str]| RunSelection {
            config: None,
            preset: Some("tiny/walker-walk/reed-contrastive/50/oracle".parse().unwrap()),
            name: name.map(String::from),
            seed: None,
            set: set.iter().map(|s| s.to_string()).collect(),
        };
        let e = pick(Some("a/b"), &[]).resolve().unwrap_err().to_string();
        assert_eq!(e, "--name a/b: 1-64 characters of [A-Za-z0-9_-]");
        let e = pick(None, &["pebble.max_feedbak=30"]).resolve().unwrap_err().to_string();
        assert_eq!(e, "--set pebble.max_feedbak=30: unknown field `max_feedbak`, did you mean `max_feedback`?");
        assert_eq!(pick(None, &["pebble.max_feedback=30"]).resolve().unwrap().pebble.unwrap().max_feedback, 30);
    }
}
