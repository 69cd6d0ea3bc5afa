//! The tasks reed knows, as names and static facts: their sizes (what a learner reads instead
//! of loading a model) and the bounds their transitions keep. The vocabulary both the
//! environments (`reed-envs`) and the run configs (`reed-common`) speak; no physics here.

#![forbid(unsafe_code)]

use serde::{Deserialize, Serialize};

/// The tasks reed knows, by their command-line names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum TaskName {
    #[serde(rename = "walker-walk")]
    WalkerWalk,
    #[serde(rename = "cheetah-run")]
    CheetahRun,
    #[serde(rename = "quadruped-walk")]
    QuadrupedWalk,
    /// reed's own 2-D reaching task, for learning tests that must run in seconds.
    #[serde(rename = "point-mass-reach")]
    PointMassReach,
    /// Meta-World's button-press (v3, metaworld 3.1.1).
    #[serde(rename = "button-press")]
    ButtonPress,
    /// Meta-World's sweep-into (v3, metaworld 3.1.1).
    #[serde(rename = "sweep-into")]
    SweepInto,
}

impl TaskName {
    /// The DeepMind Control tasks, exact to dm_control.
    pub const DMC: [TaskName; 3] = [TaskName::WalkerWalk, TaskName::CheetahRun, TaskName::QuadrupedWalk];
    /// The Meta-World tasks, exact to metaworld 3.1.1.
    pub const METAWORLD: [TaskName; 2] = [TaskName::ButtonPress, TaskName::SweepInto];
    pub const ALL: [TaskName; 6] = [
        TaskName::WalkerWalk,
        TaskName::CheetahRun,
        TaskName::QuadrupedWalk,
        TaskName::PointMassReach,
        TaskName::ButtonPress,
        TaskName::SweepInto,
    ];

    pub fn is_metaworld(self) -> bool {
        Self::METAWORLD.contains(&self)
    }

    /// The task's sizes without loading its model: what a learner needs to build its
    /// networks and replay (it never steps an env). `tests/task_sizes.rs` holds every entry to
    /// the loaded model's [`EnvSpec`].
    pub const fn sizes(self) -> TaskSizes {
        let (obs_dim, act_dim, nq, episode_len) = match self {
            TaskName::WalkerWalk => (24, 6, 9, 1000),
            TaskName::CheetahRun => (17, 6, 9, 1000),
            TaskName::QuadrupedWalk => (78, 12, 23, 1000),
            TaskName::PointMassReach => (4, 2, 2, 100),
            TaskName::ButtonPress => (39, 4, 10, 500),
            TaskName::SweepInto => (39, 4, 16, 500),
        };
        TaskSizes { obs_dim, act_dim, nq, episode_len }
    }

    /// What the task's physics can produce, with margin: a transition outside these came
    /// from no honest actor (a learner refuses it; `tests/task_bounds.rs` holds the most
    /// violent episodes to a tenth of each).
    pub const fn bounds(self) -> TaskBounds {
        // Rewards: dm_control's are products of `rewards.tolerance` terms, in [0, 1]
        // (suite/walker.py, cheetah.py, quadruped.py `get_reward`); Meta-World v3 scales every
        // reward to [0, 10] (metaworld/envs/sawyer_*_v3.py `compute_reward`); point-mass-reach
        // is ours, in [0, 1] like the suite.
        let (obs_abs, qpos_abs, reward) = match self {
            // Observations: dm_control's are orientations, heights and velocities (and
            // quadruped's IMU and contact forces); violent episodes reach 63 (walker), 29
            // (cheetah) and 321 (quadruped), a trained runner some more. Positions: the root
            // travels, at most a few m/s over an episode's 10–25 s.
            TaskName::WalkerWalk | TaskName::CheetahRun => (1e4, 1e4, (0.0, 1.0)),
            TaskName::QuadrupedWalk => (1e5, 1e4, (0.0, 1.0)),
            // A bounded arena (|obs| reaches 4).
            TaskName::PointMassReach => (1e2, 1e2, (0.0, 1.0)),
            // Positions in metres and quaternions inside the robot's workspace (|obs| ≤ 1).
            TaskName::ButtonPress | TaskName::SweepInto => (1e2, 1e3, (0.0, 10.0)),
        };
        TaskBounds { obs_abs, qpos_abs, reward }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            TaskName::WalkerWalk => "walker-walk",
            TaskName::CheetahRun => "cheetah-run",
            TaskName::QuadrupedWalk => "quadruped-walk",
            TaskName::PointMassReach => "point-mass-reach",
            TaskName::ButtonPress => "button-press",
            TaskName::SweepInto => "sweep-into",
        }
    }
}

impl std::fmt::Display for TaskName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A name that is no task's.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown task '{0}' (known: walker-walk, cheetah-run, quadruped-walk, point-mass-reach, button-press, sweep-into)"
)]
pub struct UnknownTask(pub String);

impl std::str::FromStr for TaskName {
    type Err = UnknownTask;
    fn from_str(s: &str) -> Result<Self, UnknownTask> {
        TaskName::ALL.into_iter().find(|t| t.as_str() == s).ok_or_else(|| UnknownTask(s.to_string()))
    }
}

/// A task's sizes: observation, action, `qpos`, and control steps per episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TaskSizes {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub nq: usize,
    pub episode_len: usize,
}

/// The values a task's transitions can hold ([`TaskName::bounds`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskBounds {
    /// Every observation component's magnitude is at most this.
    pub obs_abs: f32,
    /// Every physics position's magnitude (what a page renders) is at most this.
    pub qpos_abs: f32,
    /// A step's reward lies in `[reward.0, reward.1]`.
    pub reward: (f32, f32),
}
