//! Tasks from files (`task = "file:path/spec.toml"`): a person's own MJCF model with a TOML
//! spec of its observation, reward, reset and camera ([`spec`]), stepped like a suite task
//! ([`env`]). [`TaskInfo`] is what the rest of a run needs to know of any task, built in or
//! from a file: its sizes, bounds, the instruction people label by, and whether a scripted
//! teacher can label it.

mod env;
pub(crate) mod spec;

pub use env::{FileEnv, FileTask};
pub use spec::{TaskFileError, TaskSpec};

use crate::{EnvError, TaskBounds, TaskName, TaskSizes};

/// What a learner, a teacher or a page needs of a task, without stepping it.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskInfo {
    pub task: TaskName,
    pub sizes: TaskSizes,
    pub bounds: TaskBounds,
    /// What a person labelling it is asked to prefer (shown above every pair).
    pub instruction: String,
    /// Whether steps carry a reward a scripted teacher can label by (a task file without
    /// `[reward]` is for people only; its steps' rewards are 0).
    pub has_reward: bool,
    /// Whether the labelling page can draw it (a model to pose from `qpos`): every task but
    /// point-mass-reach and an external task without a `model`.
    pub renderable: bool,
    /// A task another program steps (`[external]`): its env, as that program names it.
    pub external: Option<String>,
    /// What two hosts compare to know they step the same task: a built-in task's name, or a
    /// task file's `name@` and the first 16 hex digits of its spec-and-model digest.
    pub identity: String,
    /// A task file's spec and model paths (what its identity digests); none for a built-in
    /// task.
    pub files: Vec<std::path::PathBuf>,
}

impl TaskInfo {
    /// A built-in task's facts (static), or a task file's (read and checked, its model
    /// compiled: milliseconds).
    pub fn of(task: TaskName) -> Result<TaskInfo, EnvError> {
        if let (Some(sizes), Some(bounds), Some(instruction)) = (task.sizes(), task.bounds(), task.instruction()) {
            return Ok(TaskInfo {
                task,
                sizes,
                bounds,
                instruction: instruction.to_string(),
                has_reward: true,
                renderable: task != TaskName::PointMassReach,
                external: None,
                identity: task.as_str().to_string(),
                files: Vec::new(),
            });
        }
        let file = task.file().ok_or(EnvError::NotATaskFile(task))?;
        let (spec, physics) = TaskSpec::load(std::path::Path::new(file.path()))?;
        let (act_dim, reward) = match &spec.external {
            Some(e) => (e.act_dim, e.reward),
            None => (physics.as_ref().map_or(0, |p| p.nu()), spec.reward.as_ref().map_or((0.0, 0.0), |r| r.range())),
        };
        Ok(TaskInfo {
            task,
            sizes: TaskSizes {
                obs_dim: spec.obs_dim,
                act_dim,
                nq: physics.as_ref().map_or(0, |p| p.nq()),
                episode_len: spec.episode_len,
            },
            bounds: TaskBounds {
                obs_abs: spec.obs_abs as f32,
                qpos_abs: spec.qpos_abs as f32,
                reward: (reward.0 as f32, reward.1 as f32),
            },
            has_reward: spec.reward.is_some() || spec.external.is_some(),
            renderable: physics.is_some(),
            external: spec.external.as_ref().map(|e| e.env.clone()),
            identity: format!("{}@{}", spec.name, &spec.digest[..16]),
            files: std::iter::once(spec.path.clone()).chain(spec.model_path.clone()).collect(),
            instruction: spec.instruction,
        })
    }
}
