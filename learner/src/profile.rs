//! Where a run's wall time goes, by phase: what `reed-local` prints at the end of a run and
//! writes to `metrics.jsonl` (`"kind": "profile"`), so a speed change is aimed at what costs.

use std::time::{Duration, Instant};

use reed_common::runlog::MetricsLine;

/// A phase of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Phase {
    /// Stepping the training env (and resetting it).
    Env,
    /// The policy choosing the training env's action.
    Act,
    /// SAC updates on the true or the learned reward (the post-reset updates included).
    Sac,
    /// SAC updates of the unsupervised phase, with their k-NN state entropy.
    StateEntropy,
    /// REED's SPR training, with its copies of the shared layers.
    Spr,
    /// Picking a round's segment pairs (the sampler's ensemble forward passes).
    Query,
    /// The teacher answering (in process: the scripted teacher).
    Teacher,
    /// Reward-model training on the preference dataset.
    RewardTraining,
    /// Relabelling the replay buffer with the new reward, and the diagnostics on it.
    Relabel,
    /// Evaluation episodes.
    Evaluation,
    /// Writing checkpoints.
    Checkpoint,
}

pub const PHASES: [Phase; 11] = [
    Phase::Env,
    Phase::Act,
    Phase::Sac,
    Phase::StateEntropy,
    Phase::Spr,
    Phase::Query,
    Phase::Teacher,
    Phase::RewardTraining,
    Phase::Relabel,
    Phase::Evaluation,
    Phase::Checkpoint,
];

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Phase::Env => "env",
            Phase::Act => "act",
            Phase::Sac => "sac",
            Phase::StateEntropy => "state_entropy",
            Phase::Spr => "spr",
            Phase::Query => "query",
            Phase::Teacher => "teacher",
            Phase::RewardTraining => "reward_training",
            Phase::Relabel => "relabel",
            Phase::Evaluation => "evaluation",
            Phase::Checkpoint => "checkpoint",
        }
    }
}

/// Time spent per phase since the run (or its resume) began.
#[derive(Debug, Clone)]
pub struct Profile {
    start: Instant,
    spent: [Duration; PHASES.len()],
    /// Of the step loop's time (within the phases above or not), what a run spends once and
    /// no step costs: the SAC updates after the critic's reset at the first answer, the copies
    /// that begin REED's task beside SAC. The ETA leaves it out of its per-step rates.
    once: Duration,
}

impl Default for Profile {
    fn default() -> Profile {
        Profile { start: Instant::now(), spent: [Duration::ZERO; PHASES.len()], once: Duration::ZERO }
    }
}

impl Profile {
    /// Adds `d` of the step loop's time to what no step costs ([`Profile::once`]).
    pub fn add_once(&mut self, d: Duration) {
        self.once += d;
    }

    pub fn once(&self) -> Duration {
        self.once
    }

    pub fn add(&mut self, phase: Phase, d: Duration) {
        self.spent[phase as usize] += d;
    }

    /// Runs `f`, counting its time to `phase`.
    pub fn time<T>(&mut self, phase: Phase, f: impl FnOnce() -> T) -> T {
        let t0 = Instant::now();
        let out = f();
        self.add(phase, t0.elapsed());
        out
    }

    pub fn spent(&self, phase: Phase) -> Duration {
        self.spent[phase as usize]
    }

    /// Wall time since the start, and what no phase accounts for.
    pub fn wall(&self) -> Duration {
        self.start.elapsed()
    }

    fn other(&self) -> Duration {
        self.wall().saturating_sub(self.spent.iter().sum())
    }

    /// The `profile` line of `metrics.jsonl`: seconds per phase, and the rest as `other`.
    pub fn metrics_line(&self) -> MetricsLine {
        let mut phase_s: std::collections::BTreeMap<String, f64> =
            PHASES.iter().map(|p| (p.name().to_string(), self.spent(*p).as_secs_f64())).collect();
        phase_s.insert("other".into(), self.other().as_secs_f64());
        MetricsLine::Profile { wall_s: self.wall().as_secs_f64(), phase_s }
    }

    /// A markdown table: seconds and share of the wall time per phase, largest first.
    pub fn table(&self) -> String {
        let wall = self.wall().as_secs_f64().max(1e-9);
        let mut rows: Vec<(&str, f64)> = PHASES.iter().map(|p| (p.name(), self.spent(*p).as_secs_f64())).collect();
        rows.push(("other", self.other().as_secs_f64()));
        rows.sort_by(|a, b| b.1.total_cmp(&a.1));
        let mut out = String::from("| phase | seconds | share |\n|---|---:|---:|\n");
        for (name, s) in rows.into_iter().filter(|r| r.1 > 0.0) {
            out += &format!("| {name} | {s:.1} | {:.1} % |\n", 100.0 * s / wall);
        }
        out += &format!("| wall | {wall:.1} | 100 % |\n");
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_add_up_and_the_rest_is_other() {
        let mut p = Profile::default();
        p.add(Phase::Sac, Duration::from_millis(30));
        p.add(Phase::Sac, Duration::from_millis(20));
        let x = p.time(Phase::Spr, || 7);
        assert_eq!(x, 7);
        assert_eq!(p.spent(Phase::Sac), Duration::from_millis(50));
        let MetricsLine::Profile { phase_s, .. } = p.metrics_line() else { panic!("not a profile line") };
        assert_eq!(phase_s["sac"], 0.05);
        assert!(phase_s["other"] >= 0.0);
        let t = p.table();
        assert!(t.starts_with("| phase | seconds | share |") && t.contains("| sac | 0.1 |"), "{t}");
    }
}
