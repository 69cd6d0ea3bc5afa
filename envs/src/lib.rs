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
mod task_file;

use serde::{Deserialize, Serialize};

pub use reed_task::{TaskBounds, TaskName, TaskSizes, UnknownTask};

pub use dmc::{Cheetah, DmcEnv, DmcTask, Quadruped, Walker};
pub use kinematics::{Camera, Frame, Kinematics, RENDER_JS, Scene, SceneGeom, Shape};
pub use metaworld::{MetaWorldEnv, MetaWorldTask};
pub use physics::{Physics, PhysicsError};
pub use point_mass::PointMassReach;
pub use rng::{NumpyRandomState, Pcg64};
pub use task_file::{FileEnv, FileTask, TaskFileError, TaskInfo, TaskSpec};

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
    #[error(transparent)]
    UnknownTask(#[from] UnknownTask),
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
    #[error(transparent)]
    TaskFile(#[from] TaskFileError),
    #[error("{0} is not a task file")]
    NotATaskFile(TaskName),
    #[error(
        "{task} is stepped by another program ({env}, its [external] section): reed-actor cannot step it; \
         run its own actor (examples/gym_actor.py for a Gymnasium env)"
    )]
    External { task: TaskName, env: String },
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
        TaskName::File(_) => Box::new(FileEnv::load(task, seed)?),
    })
}
