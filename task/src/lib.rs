//! The tasks reed knows, as names and static facts: their sizes (what a learner reads instead
//! of loading a model) and the bounds their transitions keep. The vocabulary both the
//! environments (`reed-envs`) and the run configs (`reed-common`) speak; no physics here.
//!
//! A task is built in (`walker-walk`, …) or a **task file** (`file:path/to/spec.toml`: an MJCF
//! model and a TOML spec of its observation, reward and camera, `docs/your-own-task.md`). A
//! task file's name is only a reference here: reading it (sizes, bounds) needs MuJoCo and is
//! `reed_envs::TaskInfo::of`'s, so a config naming one parses on a host without the file (a
//! report of an archived run).

#![forbid(unsafe_code)]

use std::sync::Mutex;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The tasks reed knows, by their command-line names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TaskName {
    WalkerWalk,
    CheetahRun,
    QuadrupedWalk,
    /// reed's own 2-D reaching task, for learning tests that must run in seconds.
    PointMassReach,
    /// Meta-World's button-press (v3, metaworld 3.1.1).
    ButtonPress,
    /// Meta-World's sweep-into (v3, metaworld 3.1.1).
    SweepInto,
    /// A task file: `file:PATH` (a TOML spec naming its MJCF model).
    File(TaskFile),
}

/// The path of a task file, as the config gives it (relative paths resolve against the
/// working directory of the process that reads it). Interned, so a [`TaskName`] stays `Copy`:
/// a process names a handful of task files in its life, each is kept once.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TaskFile {
    /// `file:PATH`, the whole name.
    name: &'static str,
}

/// Every task-file name this process has seen, each leaked once (see [`TaskFile`]).
static TASK_FILES: Mutex<Vec<&'static str>> = Mutex::new(Vec::new());

/// The longest task-file path a name may carry (a config value is hostile until checked).
const MAX_PATH: usize = 4096;
/// The most task-file names a process interns: a run names one, a report a few dozen; names
/// past this (ever new ones from a peer's messages) are refused rather than kept forever.
const MAX_TASK_FILES: usize = 256;

impl TaskFile {
    pub const PREFIX: &'static str = "file:";

    /// The interned name; `None` past [`MAX_TASK_FILES`] distinct ones.
    fn intern(path: &str) -> Option<TaskFile> {
        let name = format!("{}{path}", Self::PREFIX);
        let mut seen = TASK_FILES.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(&n) = seen.iter().find(|n| **n == name) {
            return Some(TaskFile { name: n });
        }
        if seen.len() >= MAX_TASK_FILES {
            return None;
        }
        let n: &'static str = Box::leak(name.into_boxed_str());
        seen.push(n);
        Some(TaskFile { name: n })
    }

    /// The spec's path, as given.
    pub fn path(self) -> &'static str {
        &self.name[Self::PREFIX.len()..]
    }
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

    /// A task file's path; `None` for a built-in task.
    pub fn file(self) -> Option<TaskFile> {
        match self {
            TaskName::File(f) => Some(f),
            _ => None,
        }
    }

    /// A built-in task's sizes without loading its model: what a learner needs to build its
    /// networks and replay (it never steps an env). `tests/task_sizes.rs` holds every entry to
    /// the loaded model's `EnvSpec`. `None` for a task file, whose sizes come from reading it
    /// (`reed_envs::TaskInfo::of`).
    pub const fn sizes(self) -> Option<TaskSizes> {
        let (obs_dim, act_dim, nq, episode_len) = match self {
            TaskName::WalkerWalk => (24, 6, 9, 1000),
            TaskName::CheetahRun => (17, 6, 9, 1000),
            TaskName::QuadrupedWalk => (78, 12, 23, 1000),
            TaskName::PointMassReach => (4, 2, 2, 100),
            TaskName::ButtonPress => (39, 4, 10, 500),
            TaskName::SweepInto => (39, 4, 16, 500),
            TaskName::File(_) => return None,
        };
        Some(TaskSizes { obs_dim, act_dim, nq, episode_len })
    }

    /// What the task's physics can produce, with margin: a transition outside these came
    /// from no honest actor (a learner refuses it; `tests/task_bounds.rs` holds the most
    /// violent episodes to a tenth of each). `None` for a task file (its spec states them).
    pub const fn bounds(self) -> Option<TaskBounds> {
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
            TaskName::File(_) => return None,
        };
        Some(TaskBounds { obs_abs, qpos_abs, reward })
    }

    /// What a person labelling a built-in task is asked to prefer (the labelling page shows
    /// it above every pair). The words follow each task's reward in dm_control
    /// (suite/walker.py, cheetah.py, quadruped.py) and metaworld (sawyer_*_v3.py): what the
    /// scripted teacher prefers is what the person is told to. `None` for a task file (its
    /// spec's `instruction`).
    pub const fn instruction(self) -> Option<&'static str> {
        Some(match self {
            TaskName::WalkerWalk => "Which walker moves forward (to the right) faster while staying upright?",
            TaskName::CheetahRun => "Which cheetah runs forward (to the right) faster?",
            TaskName::QuadrupedWalk => "Which quadruped walks forward faster while staying upright?",
            TaskName::PointMassReach => "Which point gets to the centre sooner and stays there?",
            TaskName::ButtonPress => "Which arm presses the button in further, sooner?",
            TaskName::SweepInto => "Which arm sweeps the puck closer to the hole, sooner?",
            TaskName::File(_) => return None,
        })
    }

    pub fn as_str(self) -> &'static str {
        match self {
            TaskName::WalkerWalk => "walker-walk",
            TaskName::CheetahRun => "cheetah-run",
            TaskName::QuadrupedWalk => "quadruped-walk",
            TaskName::PointMassReach => "point-mass-reach",
            TaskName::ButtonPress => "button-press",
            TaskName::SweepInto => "sweep-into",
            TaskName::File(f) => f.name,
        }
    }
}

impl Serialize for TaskName {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for TaskName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<TaskName, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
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
    "unknown task '{0}' (known: walker-walk, cheetah-run, quadruped-walk, point-mass-reach, button-press, \
     sweep-into, or file:PATH for a task file)"
)]
pub struct UnknownTask(pub String);

impl std::str::FromStr for TaskName {
    type Err = UnknownTask;
    fn from_str(s: &str) -> Result<Self, UnknownTask> {
        if let Some(path) = s.strip_prefix(TaskFile::PREFIX) {
            // A path a file system could hold: not empty, bounded, one line.
            if path.is_empty() || path.len() > MAX_PATH || path.chars().any(char::is_control) {
                return Err(UnknownTask(s.chars().take(80).collect()));
            }
            return TaskFile::intern(path).map(TaskName::File).ok_or_else(|| UnknownTask(s.chars().take(80).collect()));
        }
        TaskName::ALL.into_iter().find(|t| t.as_str() == s).ok_or_else(|| UnknownTask(s.chars().take(80).collect()))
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_text() {
        for t in TaskName::ALL {
            assert_eq!(t.as_str().parse::<TaskName>(), Ok(t));
            assert!(t.sizes().is_some() && t.bounds().is_some() && t.instruction().is_some());
        }
        let f: TaskName = "file:tasks/reacher.toml".parse().unwrap();
        assert_eq!(f.as_str(), "file:tasks/reacher.toml");
        assert_eq!(f.file().unwrap().path(), "tasks/reacher.toml");
        assert_eq!(f, "file:tasks/reacher.toml".parse().unwrap(), "interned once, equal by name");
        assert_eq!((f.sizes(), f.bounds(), f.instruction()), (None, None, None));
        for bad in ["file:", "file:a\nb", "walker", "File:x.toml"] {
            assert!(bad.parse::<TaskName>().is_err(), "{bad:?}");
        }
        // Ever new task-file names (a peer's messages) are refused past a bound, and a name
        // seen before still parses. (In this one test: the table is the process's.)
        let kept: TaskName = "file:kept.toml".parse().unwrap();
        let refused = (0..2 * MAX_TASK_FILES).position(|i| format!("file:peer-{i}.toml").parse::<TaskName>().is_err());
        assert!(refused.is_some_and(|i| i < MAX_TASK_FILES), "{refused:?}");
        assert_eq!("file:kept.toml".parse::<TaskName>(), Ok(kept), "a name seen before still parses");
    }
}
