//! DeepMind Control Suite tasks, ported from dm_control 1.0.50 (`suite/walker.py`,
//! `suite/cheetah.py`, `suite/quadruped.py`, `rl/control.py`).

use mujoco_rs::mujoco_c::{self as mj, mjtObj, mjtSensor};

use crate::assets;
use crate::physics::{Physics, PhysicsError};
use crate::rewards::{DEFAULT_VALUE_AT_MARGIN, Sigmoid, tolerance};
use crate::rng::NumpyRandomState;
use crate::{Env, EnvError, EnvSpec, PhysicsState, Step, TaskName};

const JNT_FREE: i32 = 0;
const JNT_BALL: i32 = 1;
const JNT_SLIDE: i32 = 2;
const JNT_HINGE: i32 = 3;

/// What differs between suite tasks (and task files, `task_file/env.rs`); [`DmcEnv`] supplies
/// `control.Environment`'s loop.
pub trait DmcTask: Send {
    fn task(&self) -> TaskName;
    /// Physics substeps per control step (`control_timestep / timestep`).
    fn substeps(&self) -> usize;
    /// Control steps per episode (`time_limit / control_timestep`).
    fn episode_len(&self) -> usize {
        1000
    }

    fn load(&self) -> Result<Physics, PhysicsError>;
    /// Resolves names to ids once the model exists.
    fn bind(&mut self, physics: &Physics) -> Result<(), EnvError>;
    /// The task's `initialize_episode`, run inside `reset_context`.
    fn initialize_episode(&mut self, physics: &mut Physics, rng: &mut NumpyRandomState) -> Result<(), EnvError>;
    /// The flattened observation dict, in dm_control's key order.
    fn observation(&self, physics: &Physics, out: &mut Vec<f64>);
    fn reward(&self, physics: &Physics) -> f64;

    /// The bounds a policy's actions lie in: the suite's are the actuators' `ctrlrange`.
    fn action_bounds(&self, physics: &Physics) -> (Vec<f64>, Vec<f64>) {
        physics.ctrl_range()
    }
    /// An action as the actuators' controls: the suite clips it to the bounds.
    fn write_ctrl(&self, action: &[f64], spec: &EnvSpec, ctrl: &mut [f64]) {
        for (i, c) in ctrl.iter_mut().enumerate() {
            *c = action[i].clamp(spec.action_low[i], spec.action_high[i]);
        }
    }
}

fn suite_files<'a>(main: (&'a str, &'a [u8])) -> Vec<(&'a str, &'a [u8])> {
    let mut files = vec![main];
    files.extend_from_slice(&assets::COMMON);
    files
}

fn id(physics: &Physics, kind: mjtObj, name: &str) -> Result<usize, EnvError> {
    physics.name_to_id(kind, name).ok_or_else(|| EnvError::Reset(format!("model has no {kind:?} named '{name}'")))
}

/// `x / np.linalg.norm(x)`.
fn normalize<const K: usize>(mut x: [f64; K]) -> [f64; K] {
    let n = x.iter().map(|v| v * v).sum::<f64>().sqrt();
    x.iter_mut().for_each(|v| *v /= n);
    x
}

/// `randomizers.randomize_limited_and_rotational_joints`: limited hinges and slides uniform in
/// range, unlimited hinges uniform in [-π, π], balls uniform on the (limited) sphere, free joints'
/// orientation from `rand(4)` normalised (dm_control's own, deliberate, non-uniform choice).
fn randomize_limited_and_rotational_joints(physics: &mut Physics, rng: &mut NumpyRandomState) {
    randomize_joints(physics, rng, None)
}

/// [`randomize_limited_and_rotational_joints`] over `only` the given joints (all when `None`),
/// in joint-id order either way (the order draws are taken in).
pub(crate) fn randomize_joints(physics: &mut Physics, rng: &mut NumpyRandomState, only: Option<&[usize]>) {
    use std::f64::consts::PI;
    for j in (0..physics.njnt()).filter(|j| only.is_none_or(|o| o.contains(j))) {
        let kind = physics.jnt_type()[j];
        let limited = physics.jnt_limited()[j];
        let (lo, hi) = physics.jnt_range(j);
        let adr = physics.jnt_qposadr()[j] as usize;
        let qpos = physics.qpos_mut();
        match (limited, kind) {
            (true, JNT_HINGE | JNT_SLIDE) => qpos[adr] = rng.uniform(lo, hi),
            (true, JNT_BALL) => {
                let axis = normalize([rng.randn(), rng.randn(), rng.randn()]);
                let angle = rng.random_sample() * hi;
                let mut quat = [0.0; 4];
                // SAFETY: plain math on stack arrays.
                unsafe { mj::mju_axisAngle2Quat(&mut quat, &axis, angle) };
                qpos[adr..adr + 4].copy_from_slice(&quat);
            }
            (false, JNT_HINGE) => qpos[adr] = rng.uniform(-PI, PI),
            (false, JNT_BALL) => {
                let q = normalize([rng.randn(), rng.randn(), rng.randn(), rng.randn()]);
                qpos[adr..adr + 4].copy_from_slice(&q);
            }
            (false, JNT_FREE) => {
                let q = normalize([rng.random_sample(), rng.random_sample(), rng.random_sample(), rng.random_sample()]);
                qpos[adr + 3..adr + 7].copy_from_slice(&q);
            }
            _ => {}
        }
    }
}

// ---------------------------------------------------------------------------------------------
// walker-walk

/// Planar walker; `walk` rewards standing tall and moving forward at 1 m/s.
#[derive(Debug, Clone)]
pub struct Walker {
    move_speed: f64,
    torso: usize,
    subtreelinvel: usize,
}

impl Walker {
    const STAND_HEIGHT: f64 = 1.2;
    pub fn walk() -> Walker {
        Walker { move_speed: 1.0, torso: 0, subtreelinvel: 0 }
    }
}

impl DmcTask for Walker {
    fn task(&self) -> TaskName {
        TaskName::WalkerWalk
    }
    fn substeps(&self) -> usize {
        10 // .025 / .0025
    }

    fn load(&self) -> Result<Physics, PhysicsError> {
        Physics::from_xml_files("walker.xml", &suite_files(("walker.xml", assets::WALKER_XML)))
    }

    fn bind(&mut self, p: &Physics) -> Result<(), EnvError> {
        self.torso = id(p, mjtObj::mjOBJ_BODY, "torso")?;
        let s = id(p, mjtObj::mjOBJ_SENSOR, "torso_subtreelinvel")?;
        self.subtreelinvel = p.sensor_span(s).start;
        Ok(())
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut NumpyRandomState) -> Result<(), EnvError> {
        randomize_limited_and_rotational_joints(p, rng);
        Ok(())
    }

    fn observation(&self, p: &Physics, out: &mut Vec<f64>) {
        // orientations: xmat[1:, ['xx', 'xz']]; height: torso z; velocity: qvel.
        for b in 1..p.nbody() {
            let m = p.xmat(b);
            out.extend_from_slice(&[m[0], m[2]]);
        }
        out.push(p.xpos(self.torso)[2]);
        out.extend_from_slice(p.qvel());
    }

    fn reward(&self, p: &Physics) -> f64 {
        let height = p.xpos(self.torso)[2];
        let standing = tolerance(
            height,
            (Self::STAND_HEIGHT, f64::INFINITY),
            Self::STAND_HEIGHT / 2.0,
            Sigmoid::Gaussian,
            DEFAULT_VALUE_AT_MARGIN,
        );
        let upright = (1.0 + p.xmat(self.torso)[8]) / 2.0;
        let stand_reward = (3.0 * standing + upright) / 4.0;
        let move_reward = tolerance(
            p.sensordata()[self.subtreelinvel],
            (self.move_speed, f64::INFINITY),
            self.move_speed / 2.0,
            Sigmoid::Linear,
            0.5,
        );
        stand_reward * (5.0 * move_reward + 1.0) / 6.0
    }
}

// ---------------------------------------------------------------------------------------------
// cheetah-run

/// Planar half-cheetah; `run` rewards forward speed up to 10 m/s, linearly.
#[derive(Debug, Clone)]
pub struct Cheetah {
    subtreelinvel: usize,
}

impl Cheetah {
    const RUN_SPEED: f64 = 10.0;
    /// Steps the reset lets the model settle before the episode starts.
    const SETTLE_STEPS: usize = 200;
    pub fn run() -> Cheetah {
        Cheetah { subtreelinvel: 0 }
    }
}

impl DmcTask for Cheetah {
    fn task(&self) -> TaskName {
        TaskName::CheetahRun
    }
    fn substeps(&self) -> usize {
        1 // control_timestep defaults to timestep (.01)
    }

    fn load(&self) -> Result<Physics, PhysicsError> {
        Physics::from_xml_files("cheetah.xml", &suite_files(("cheetah.xml", assets::CHEETAH_XML)))
    }

    fn bind(&mut self, p: &Physics) -> Result<(), EnvError> {
        if p.nq() != p.njnt() {
            return Err(EnvError::Reset("cheetah: expected one qpos per joint".into()));
        }
        let s = id(p, mjtObj::mjOBJ_SENSOR, "torso_subtreelinvel")?;
        self.subtreelinvel = p.sensor_span(s).start;
        Ok(())
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut NumpyRandomState) -> Result<(), EnvError> {
        for j in 0..p.njnt() {
            if p.jnt_limited()[j] {
                let (lo, hi) = p.jnt_range(j);
                p.qpos_mut()[j] = rng.uniform(lo, hi);
            }
        }
        p.step(Self::SETTLE_STEPS)?;
        p.set_time(0.0);
        Ok(())
    }

    fn observation(&self, p: &Physics, out: &mut Vec<f64>) {
        // position: qpos[1:] (horizontal position dropped); velocity: qvel.
        out.extend_from_slice(&p.qpos()[1..]);
        out.extend_from_slice(p.qvel());
    }

    fn reward(&self, p: &Physics) -> f64 {
        tolerance(
            p.sensordata()[self.subtreelinvel],
            (Self::RUN_SPEED, f64::INFINITY),
            Self::RUN_SPEED,
            Sigmoid::Linear,
            0.0,
        )
    }
}

// ---------------------------------------------------------------------------------------------
// quadruped-walk

/// Four-legged ant-like body on a 10 × 10 m floor; `walk` rewards moving at 0.5 m/s upright.
#[derive(Debug, Clone)]
pub struct Quadruped {
    desired_speed: f64,
    torso: usize,
    root_qpos: usize,
    hinge_qpos: Vec<usize>,
    hinge_dof: Vec<usize>,
    velocimeter: std::ops::Range<usize>,
    imu: Vec<usize>,
    force_torque: Vec<usize>,
}

impl Quadruped {
    const WALK_SPEED: f64 = 0.5;
    /// `_DEFAULT_TIME_LIMIT * _WALK_SPEED`.
    const FLOOR_SIZE: f64 = 20.0 * 0.5;
    pub fn walk() -> Quadruped {
        Quadruped {
            desired_speed: Self::WALK_SPEED,
            torso: 0,
            root_qpos: 0,
            hinge_qpos: vec![],
            hinge_dof: vec![],
            velocimeter: 0..0,
            imu: vec![],
            force_torque: vec![],
        }
    }

    /// The `sensordata` indices of every sensor of the given types, in sensor id order
    /// (dm_control's `_get_sensor_names` then named indexing).
    fn sensor_indices(p: &Physics, types: &[mjtSensor]) -> Vec<usize> {
        (0..p.nsensor())
            .filter(|&s| types.iter().any(|t| *t as i32 == p.sensor_type()[s]))
            .flat_map(|s| p.sensor_span(s))
            .collect()
    }

    /// `_find_non_contacting_height`: from z = 0, rise 1 cm at a time until nothing touches.
    fn find_non_contacting_height(&self, p: &mut Physics, orientation: [f64; 4]) -> Result<(), EnvError> {
        let mut z = 0.0f64;
        let mut attempts = 0;
        loop {
            let root = self.root_qpos;
            // A full contact buffer warns; dm_control catches that and moves up, so do we.
            let _ = p.reset_context(|p| -> Result<(), PhysicsError> {
                let q = p.qpos_mut();
                q[root..root + 3].copy_from_slice(&[0.0, 0.0, z]);
                q[root + 3..root + 7].copy_from_slice(&orientation);
                Ok(())
            });
            let contacts = p.ncon();
            z += 0.01;
            attempts += 1;
            if contacts == 0 {
                return Ok(());
            }
            if attempts > 10_000 {
                return Err(EnvError::Reset("failed to find a non-contacting configuration".into()));
            }
        }
    }
}

impl DmcTask for Quadruped {
    fn task(&self) -> TaskName {
        TaskName::QuadrupedWalk
    }
    fn substeps(&self) -> usize {
        4 // .02 / .005
    }

    fn load(&self) -> Result<Physics, PhysicsError> {
        let xml = assets::quadruped_model(Self::FLOOR_SIZE)
            .map_err(|reason| PhysicsError::Load { name: "quadruped.xml".into(), reason: reason.to_string() })?;
        Physics::from_xml_files("quadruped.xml", &suite_files(("quadruped.xml", xml.as_bytes())))
    }

    fn bind(&mut self, p: &Physics) -> Result<(), EnvError> {
        self.torso = id(p, mjtObj::mjOBJ_BODY, "torso")?;
        let root = id(p, mjtObj::mjOBJ_JOINT, "root")?;
        self.root_qpos = p.jnt_qposadr()[root] as usize;
        let hinges: Vec<usize> = (0..p.njnt()).filter(|&j| p.jnt_type()[j] == JNT_HINGE).collect();
        self.hinge_qpos = hinges.iter().map(|&j| p.jnt_qposadr()[j] as usize).collect();
        self.hinge_dof = hinges.iter().map(|&j| p.jnt_dofadr()[j] as usize).collect();
        self.velocimeter = p.sensor_span(id(p, mjtObj::mjOBJ_SENSOR, "velocimeter")?);
        self.imu = Self::sensor_indices(p, &[mjtSensor::mjSENS_GYRO, mjtSensor::mjSENS_ACCELEROMETER]);
        self.force_torque = Self::sensor_indices(p, &[mjtSensor::mjSENS_FORCE, mjtSensor::mjSENS_TORQUE]);
        Ok(())
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut NumpyRandomState) -> Result<(), EnvError> {
        let orientation = normalize([rng.randn(), rng.randn(), rng.randn(), rng.randn()]);
        self.find_non_contacting_height(p, orientation)
    }

    fn observation(&self, p: &Physics, out: &mut Vec<f64>) {
        // egocentric_state: hinge qpos, hinge qvel, act.
        out.extend(self.hinge_qpos.iter().map(|&i| p.qpos()[i]));
        out.extend(self.hinge_dof.iter().map(|&i| p.qvel()[i]));
        out.extend_from_slice(p.act());
        let s = p.sensordata();
        out.extend_from_slice(&s[self.velocimeter.clone()]);
        out.push(p.xmat(self.torso)[8]);
        out.extend(self.imu.iter().map(|&i| s[i]));
        out.extend(self.force_torque.iter().map(|&i| s[i].asinh()));
    }

    fn reward(&self, p: &Physics) -> f64 {
        // _upright_reward(deviation_angle=0): cos(0) = 1.
        let deviation = 1.0;
        let upright =
            tolerance(p.xmat(self.torso)[8], (deviation, f64::INFINITY), 1.0 + deviation, Sigmoid::Linear, 0.0);
        let move_reward = tolerance(
            p.sensordata()[self.velocimeter.start],
            (self.desired_speed, f64::INFINITY),
            self.desired_speed,
            Sigmoid::Linear,
            0.5,
        );
        upright * move_reward
    }
}

// ---------------------------------------------------------------------------------------------
// control.Environment

/// A suite task with dm_control's `control.Environment` around it.
pub struct DmcEnv<T: DmcTask> {
    task: T,
    physics: Physics,
    rng: NumpyRandomState,
    spec: EnvSpec,
    obs: Vec<f64>,
    steps: usize,
    /// False until the first reset, and after a truncation or a physics error.
    running: bool,
}

impl<T: DmcTask> DmcEnv<T> {
    pub fn new(mut task: T, seed: u32) -> Result<Self, EnvError> {
        let physics = task.load()?;
        task.bind(&physics)?;
        let (action_low, action_high) = task.action_bounds(&physics);
        let mut obs = Vec::new();
        task.observation(&physics, &mut obs);
        let spec = EnvSpec {
            task: task.task(),
            obs_dim: obs.len(),
            action_low,
            action_high,
            episode_len: task.episode_len(),
            substeps: task.substeps(),
            nq: physics.nq(),
            nv: physics.nv(),
            na: physics.na(),
        };
        Ok(DmcEnv { task, physics, rng: NumpyRandomState::new(seed), spec, obs, steps: 0, running: false })
    }

    pub fn physics(&self) -> &Physics {
        &self.physics
    }

    pub fn physics_mut(&mut self) -> &mut Physics {
        &mut self.physics
    }

    pub(crate) fn into_physics(self) -> Physics {
        self.physics
    }

    /// The task the loop runs.
    pub fn task(&self) -> &T {
        &self.task
    }

    fn refresh_obs(&mut self) {
        self.obs.clear();
        self.task.observation(&self.physics, &mut self.obs);
    }
}

impl<T: DmcTask> Env for DmcEnv<T> {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u32>) -> Result<&[f64], EnvError> {
        if let Some(seed) = seed {
            self.rng = NumpyRandomState::new(seed);
        }
        self.running = false;
        let (task, rng) = (&mut self.task, &mut self.rng);
        self.physics.reset_context(|p| task.initialize_episode(p, rng))?;
        self.steps = 0;
        self.running = true;
        self.refresh_obs();
        Ok(&self.obs)
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, EnvError> {
        if !self.running {
            return Err(EnvError::NeedsReset(self.steps));
        }
        crate::check_action(self.spec.task, self.spec.action_dim(), action)?;
        self.task.write_ctrl(action, &self.spec, self.physics.ctrl_mut());
        if let Err(e) = self.physics.step(self.spec.substeps) {
            self.running = false;
            return Err(e.into());
        }
        let reward = self.task.reward(&self.physics);
        self.refresh_obs();
        self.steps += 1;
        let truncated = self.steps >= self.spec.episode_len;
        if truncated {
            self.running = false;
        }
        Ok(Step { reward, truncated, success: None })
    }

    fn obs(&self) -> &[f64] {
        &self.obs
    }

    fn physics_state(&self) -> PhysicsState {
        self.physics.state()
    }

    fn set_physics_state(&mut self, s: &PhysicsState) -> Result<&[f64], EnvError> {
        s.check(&self.spec)?;
        self.running = false;
        self.physics.reset_context(|p| -> Result<(), PhysicsError> {
            p.write_state(s);
            Ok(())
        })?;
        self.steps = 0;
        self.running = true;
        self.refresh_obs();
        Ok(&self.obs)
    }

    fn steps(&self) -> usize {
        self.steps
    }
}
