//! MuJoCo environments for reed, exact to the reference implementations.
//!
//! The DeepMind Control tasks `walker-walk`, `cheetah-run` and `quadruped-walk` reproduce
//! dm_control 1.0.50: the same flattened observation, reward, reset distribution (driven by a
//! NumPy-compatible [`NumpyRandomState`], so a seed gives dm_control's own initial state) and
//! legacy stepping. Meta-World's `button-press` and `sweep-into` reproduce metaworld 3.1.1's v3
//! tasks under MT1 seeding. Golden rollouts generated from dm_control and metaworld pin this
//! down in `tests/`.
//!
//! This crate knows nothing of transport or learning: it steps physics and nothing else.

mod assets;
mod dmc;
mod kinematics;
mod metaworld;
mod physics;
mod point_mass;
pub mod rewards;
mod rng;

use serde::{Deserialize, Serialize};

pub use dmc::{Cheetah, DmcEnv, DmcTask, Quadruped, Walker};
pub use kinematics::{Camera, Frame, Kinematics, RENDER_JS, Scene, SceneGeom, Shape};
pub use metaworld::{MetaWorldEnv, MetaWorldTask};
pub use physics::{Physics, PhysicsError};
pub use point_mass::PointMassReach;
pub use rng::{NumpyRandomState, Pcg64};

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

impl std::str::FromStr for TaskName {
    type Err = EnvError;
    fn from_str(s: &str) -> Result<Self, EnvError> {
        TaskName::ALL.into_iter().find(|t| t.as_str() == s).ok_or_else(|| EnvError::UnknownTask(s.to_string()))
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

/// Shapes and bounds of a task, fixed for its lifetime.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvSpec {
    pub task: TaskName,
    pub obs_dim: usize,
    /// Per-dimension action bounds (the actuators' `ctrlrange`).
    pub action_low: Vec<f64>,
    pub action_high: Vec<f64>,
    /// Control steps per episode; the episode is truncated (not terminated) after this many.
    pub episode_len: usize,
    /// Physics substeps per control step.
    pub substeps: usize,
    /// Sizes of the physics state: `qpos`, `qvel`, `act`.
    pub nq: usize,
    pub nv: usize,
    pub na: usize,
}

impl EnvSpec {
    pub fn action_dim(&self) -> usize {
        self.action_low.len()
    }
}

/// The physics state that determines the future: enough to render a frame (`qpos`) or to
/// restart a trajectory from where it was (`qpos`, `qvel`, `act`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhysicsState {
    pub qpos: Vec<f64>,
    pub qvel: Vec<f64>,
    #[serde(default)]
    pub act: Vec<f64>,
}

impl PhysicsState {
    /// Refuses a state whose sizes are not `spec`'s, naming the field.
    pub fn check(&self, spec: &EnvSpec) -> Result<(), EnvError> {
        for (field, want, got) in
            [("qpos", spec.nq, self.qpos.len()), ("qvel", spec.nv, self.qvel.len()), ("act", spec.na, self.act.len())]
        {
            if want != got {
                return Err(EnvError::StateDim { task: spec.task, field, want, got });
            }
        }
        Ok(())
    }
}

/// What one control step returns besides the observation (read it with [`Env::obs`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    pub reward: f64,
    /// The time limit was reached: the episode ends, but not because of the state.
    pub truncated: bool,
    /// Whether the task's success condition holds (Meta-World's `info["success"]`); `None`
    /// for tasks without one.
    pub success: Option<bool>,
}

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error(
        "unknown task '{0}' (known: walker-walk, cheetah-run, quadruped-walk, point-mass-reach, button-press, sweep-into)"
    )]
    UnknownTask(String),
    #[error("action has {got} dimensions, {task} takes {want}")]
    ActionDim { task: TaskName, want: usize, got: usize },
    #[error("action[{index}] is {value}, not a finite number")]
    ActionNotFinite { index: usize, value: f64 },
    #[error("{field} has {got} values, {task} has {want}")]
    StateDim { task: TaskName, field: &'static str, want: usize, got: usize },
    #[error("the episode is over (truncated at {0} steps): call reset first")]
    NeedsReset(usize),
    #[error(transparent)]
    Physics(#[from] PhysicsError),
    #[error("{0}")]
    Reset(String),
}

/// Refuses an action of the wrong size or with a non-finite value, naming what is wrong.
pub fn check_action(task: TaskName, want: usize, action: &[f64]) -> Result<(), EnvError> {
    if action.len() != want {
        return Err(EnvError::ActionDim { task, want, got: action.len() });
    }
    match action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
        Some((index, &value)) => Err(EnvError::ActionNotFinite { index, value }),
        None => Ok(()),
    }
}

/// A control environment: reset to a seeded start state, then step with actions.
pub trait Env {
    fn spec(&self) -> &EnvSpec;

    /// Starts an episode. `Some(seed)` reseeds the task's random stream first (like
    /// `suite.load(..., task_kwargs={"random": seed})` followed by `reset()`); `None` continues
    /// the stream, as dm_control's consecutive resets do.
    fn reset(&mut self, seed: Option<u32>) -> Result<&[f64], EnvError>;

    /// One control step. Actions are clipped to the spec's bounds.
    fn step(&mut self, action: &[f64]) -> Result<Step, EnvError>;

    /// The current observation (after `reset` or `step`).
    fn obs(&self) -> &[f64];

    /// The current physics state.
    fn physics_state(&self) -> PhysicsState;

    /// Starts an episode from a given physics state instead of a random one: sets the state
    /// the way dm_control's `reset_context` does (reset, set, then `mj_forward`).
    fn set_physics_state(&mut self, state: &PhysicsState) -> Result<&[f64], EnvError>;

    /// Control steps taken in the current episode.
    fn steps(&self) -> usize;
}

/// An environment on MuJoCo physics: benchmarks measure its raw `mj_step` as the limit.
pub trait PhysicsEnv: Env {
    /// The action's actuator controls, then plain `mj_step` × substeps: no observation, no
    /// reward, no checks — the most any wrapper of this MuJoCo build can do.
    fn raw_step(&mut self, action: &[f64]);
}

impl<T: DmcTask> PhysicsEnv for DmcEnv<T> {
    fn raw_step(&mut self, action: &[f64]) {
        let n = self.spec().substeps;
        let p = self.physics_mut();
        p.ctrl_mut().copy_from_slice(action);
        p.raw_steps(n);
    }
}

impl PhysicsEnv for MetaWorldEnv {
    fn raw_step(&mut self, action: &[f64]) {
        // The gripper's two actuators (the arm follows the mocap body, which this leaves).
        self.physics.ctrl_mut().copy_from_slice(&[action[3], -action[3]]);
        self.physics.raw_steps(self.spec().substeps);
    }
}

/// Builds a task's environment with the given initial seed (the first `reset(None)` uses it).
pub fn make(task: TaskName, seed: u32) -> Result<Box<dyn Env + Send>, EnvError> {
    Ok(match task {
        TaskName::WalkerWalk => Box::new(DmcEnv::new(Walker::walk(), seed)?),
        TaskName::CheetahRun => Box::new(DmcEnv::new(Cheetah::run(), seed)?),
        TaskName::QuadrupedWalk => Box::new(DmcEnv::new(Quadruped::walk(), seed)?),
        TaskName::PointMassReach => Box::new(PointMassReach::new(seed)),
        TaskName::ButtonPress => Box::new(MetaWorldEnv::new(MetaWorldTask::ButtonPress, seed)?),
        TaskName::SweepInto => Box::new(MetaWorldEnv::new(MetaWorldTask::SweepInto, seed)?),
    })
}
