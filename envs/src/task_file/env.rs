//! A task file's environment: dm_control's `control.Environment` loop (reset inside
//! `reset_context`, legacy stepping, truncation after `episode_len`) over the spec's model,
//! observation and reward.
//!
//! Actions: the policy acts in [-1, 1] per actuator, scaled to the actuator's `ctrlrange`, as
//! B-Pref's dmc2gym wrapper scales every suite task's actions (`dmc2gym/wrappers.py`,
//! `_convert_action`): one policy head fits any model.

use super::spec::{Combine, ObsSource, Point, Quantity, Reward, TaskSpec};
use crate::physics::{Physics, PhysicsError};
use crate::rewards::tolerance;
use crate::rng::NumpyRandomState;
use crate::{Env, EnvError, EnvSpec, PhysicsState, Step, TaskName};

pub struct FileEnv {
    task: TaskSpec,
    physics: Physics,
    rng: NumpyRandomState,
    spec: EnvSpec,
    /// Each actuator's `ctrlrange`.
    ctrl_low: Vec<f64>,
    ctrl_high: Vec<f64>,
    obs: Vec<f64>,
    steps: usize,
    running: bool,
}

impl FileEnv {
    pub fn load(task: TaskName, seed: u32) -> Result<FileEnv, EnvError> {
        let file = task.file().ok_or(EnvError::NotATaskFile(task))?;
        let (spec_file, physics) = TaskSpec::load(std::path::Path::new(file.path()))?;
        match (&spec_file.external, physics) {
            (None, Some(physics)) => Ok(FileEnv::new(task, spec_file, physics, seed)),
            (external, _) => {
                Err(EnvError::External { task, env: external.as_ref().map_or_else(String::new, |e| e.env.clone()) })
            }
        }
    }

    pub(crate) fn new(task: TaskName, spec_file: TaskSpec, physics: Physics, seed: u32) -> FileEnv {
        let (ctrl_low, ctrl_high) = physics.ctrl_range();
        let nu = physics.nu();
        let spec = EnvSpec {
            task,
            obs_dim: spec_file.obs_dim,
            action_low: vec![-1.0; nu],
            action_high: vec![1.0; nu],
            episode_len: spec_file.episode_len,
            substeps: spec_file.substeps,
            nq: physics.nq(),
            nv: physics.nv(),
            na: physics.na(),
        };
        let mut env = FileEnv {
            task: spec_file,
            physics,
            rng: NumpyRandomState::new(seed),
            spec,
            ctrl_low,
            ctrl_high,
            obs: Vec::new(),
            steps: 0,
            running: false,
        };
        env.refresh_obs();
        env
    }

    pub fn task_spec(&self) -> &TaskSpec {
        &self.task
    }

    fn refresh_obs(&mut self) {
        self.obs.clear();
        let p = &self.physics;
        for piece in &self.task.observation {
            match piece {
                ObsSource::Qpos(r) => self.obs.extend_from_slice(&p.qpos()[r.clone()]),
                ObsSource::Qvel(r) => self.obs.extend_from_slice(&p.qvel()[r.clone()]),
                ObsSource::Sensor(r) => self.obs.extend_from_slice(&p.sensordata()[r.clone()]),
                ObsSource::BodyPos(b) => self.obs.extend_from_slice(p.xpos(*b)),
                ObsSource::SitePos(s) => self.obs.extend_from_slice(p.site_xpos(*s)),
            }
        }
    }

    /// The spec's reward now; 0 for a task without one (only people label it).
    fn reward(&self) -> f64 {
        let Some(Reward { combine, terms }) = &self.task.reward else { return 0.0 };
        let p = &self.physics;
        let point = |pt: &Point| match pt {
            Point::Site(s) => *p.site_xpos(*s),
            Point::Body(b) => *p.xpos(*b),
        };
        let values = terms.iter().map(|t| {
            let x = match &t.quantity {
                Quantity::Sensor(i) => p.sensordata()[*i],
                Quantity::SensorNorm(r) => p.sensordata()[r.clone()].iter().map(|v| v * v).sum::<f64>().sqrt(),
                Quantity::Distance(a, b) => {
                    let (a, b) = (point(a), point(b));
                    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
                }
                Quantity::Qpos(i) => p.qpos()[*i],
                Quantity::Qvel(i) => p.qvel()[*i],
                Quantity::Position(pt, axis) => point(pt)[*axis],
            };
            (t.weight, tolerance(x, t.bounds, t.margin, t.sigmoid, t.value_at_margin))
        });
        match combine {
            Combine::Product => values.map(|(_, v)| v).product(),
            Combine::Sum => values.map(|(w, v)| w * v).sum(),
        }
    }

    /// The spec's start state: the keyframe (or `qpos0`), the randomised joints, the noise.
    fn initialize_episode(p: &mut Physics, task: &TaskSpec, rng: &mut NumpyRandomState) {
        if let Some(k) = task.reset.keyframe {
            let q = p.key_qpos(k).to_vec();
            p.qpos_mut().copy_from_slice(&q);
        }
        crate::dmc::randomize_joints(p, rng, Some(&task.reset.randomize));
        if task.reset.qpos_noise > 0.0 {
            let s = task.reset.qpos_noise;
            p.qpos_mut().iter_mut().for_each(|q| *q += rng.uniform(-s, s));
        }
        if task.reset.qvel_noise > 0.0 {
            let s = task.reset.qvel_noise;
            p.qvel_mut().iter_mut().for_each(|v| *v += rng.uniform(-s, s));
        }
    }
}

impl Env for FileEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u32>) -> Result<&[f64], EnvError> {
        if let Some(seed) = seed {
            self.rng = NumpyRandomState::new(seed);
        }
        self.running = false;
        let (task, rng) = (&self.task, &mut self.rng);
        self.physics.reset_context(|p| -> Result<(), PhysicsError> {
            FileEnv::initialize_episode(p, task, rng);
            Ok(())
        })?;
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
        let (lo, hi) = (&self.ctrl_low, &self.ctrl_high);
        for (i, c) in self.physics.ctrl_mut().iter_mut().enumerate() {
            let a = action[i].clamp(-1.0, 1.0);
            *c = lo[i] + (a + 1.0) * 0.5 * (hi[i] - lo[i]);
        }
        if let Err(e) = self.physics.step(self.spec.substeps) {
            self.running = false;
            return Err(e.into());
        }
        let reward = self.reward();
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

impl crate::PhysicsEnv for FileEnv {
    fn raw_step(&mut self, action: &[f64]) {
        let n = self.spec.substeps;
        let (lo, hi) = (&self.ctrl_low, &self.ctrl_high);
        for (i, c) in self.physics.ctrl_mut().iter_mut().enumerate() {
            *c = lo[i] + (action[i] + 1.0) * 0.5 * (hi[i] - lo[i]);
        }
        self.physics.raw_steps(n);
    }
}
