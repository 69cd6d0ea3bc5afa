//! A task file's environment: the suite's own loop ([`DmcEnv`]: reset inside `reset_context`,
//! legacy stepping, truncation after `episode_len`) over the spec's model, observation, reset
//! and reward ([`FileTask`]).
//!
//! Actions: the policy acts in [-1, 1] per actuator, scaled to the actuator's `ctrlrange`, as
//! B-Pref's dmc2gym wrapper scales every suite task's actions (`dmc2gym/wrappers.py`,
//! `_convert_action`): one policy head fits any model.

use super::spec::{Combine, ObsSource, Point, Quantity, Reward, TaskSpec};
use crate::dmc::{DmcEnv, DmcTask};
use crate::physics::{Physics, PhysicsError};
use crate::rewards::tolerance;
use crate::rng::NumpyRandomState;
use crate::{EnvError, EnvSpec, TaskName};

/// A task file as a suite task.
pub struct FileTask {
    task: TaskName,
    spec: TaskSpec,
    /// Each actuator's `ctrlrange`, read when the model is bound.
    ctrl_low: Vec<f64>,
    ctrl_high: Vec<f64>,
}

/// A task file's environment.
pub type FileEnv = DmcEnv<FileTask>;

impl DmcEnv<FileTask> {
    /// Reads and checks the task file `task` names, and builds its environment.
    pub fn load(task: TaskName, seed: u32) -> Result<FileEnv, EnvError> {
        let file = task.file().ok_or(EnvError::NotATaskFile(task))?;
        let (spec, _) = TaskSpec::load(std::path::Path::new(file.path()))?;
        if let Some(e) = &spec.external {
            return Err(EnvError::External { task, env: e.env.clone() });
        }
        DmcEnv::new(FileTask { task, spec, ctrl_low: Vec::new(), ctrl_high: Vec::new() }, seed)
    }

    pub fn task_spec(&self) -> &TaskSpec {
        &self.task().spec
    }
}

impl FileTask {
    fn point(p: &Physics, pt: &Point) -> [f64; 3] {
        match pt {
            Point::Site(s) => *p.site_xpos(*s),
            Point::Body(b) => *p.xpos(*b),
        }
    }
}

impl DmcTask for FileTask {
    fn task(&self) -> TaskName {
        self.task
    }

    fn substeps(&self) -> usize {
        self.spec.substeps
    }

    fn episode_len(&self) -> usize {
        self.spec.episode_len
    }

    /// The model again (the spec's check compiled it once; compiling is milliseconds).
    fn load(&self) -> Result<Physics, PhysicsError> {
        let path = self.spec.model_path.as_deref().ok_or_else(|| PhysicsError::Load {
            name: self.spec.path.display().to_string(),
            reason: "no model".into(),
        })?;
        Physics::from_xml_path(path)
    }

    fn bind(&mut self, physics: &Physics) -> Result<(), EnvError> {
        (self.ctrl_low, self.ctrl_high) = physics.ctrl_range();
        Ok(())
    }

    /// The spec's start state: the keyframe (or `qpos0`), the randomised joints, the noise.
    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut NumpyRandomState) -> Result<(), EnvError> {
        let reset = &self.spec.reset;
        if let Some(k) = reset.keyframe {
            let q = p.key_qpos(k).to_vec();
            p.qpos_mut().copy_from_slice(&q);
        }
        crate::dmc::randomize_joints(p, rng, Some(&reset.randomize));
        let (qs, vs) = (reset.qpos_noise, reset.qvel_noise);
        if qs > 0.0 {
            p.qpos_mut().iter_mut().for_each(|q| *q += rng.uniform(-qs, qs));
        }
        if vs > 0.0 {
            p.qvel_mut().iter_mut().for_each(|v| *v += rng.uniform(-vs, vs));
        }
        Ok(())
    }

    fn observation(&self, p: &Physics, out: &mut Vec<f64>) {
        for piece in &self.spec.observation {
            match piece {
                ObsSource::Qpos(r) => out.extend_from_slice(&p.qpos()[r.clone()]),
                ObsSource::Qvel(r) => out.extend_from_slice(&p.qvel()[r.clone()]),
                ObsSource::Sensor(r) => out.extend_from_slice(&p.sensordata()[r.clone()]),
                ObsSource::BodyPos(b) => out.extend_from_slice(p.xpos(*b)),
                ObsSource::SitePos(s) => out.extend_from_slice(p.site_xpos(*s)),
            }
        }
    }

    /// The spec's reward now; 0 for a task without one (only people label it).
    fn reward(&self, p: &Physics) -> f64 {
        let Some(Reward { combine, terms }) = &self.spec.reward else { return 0.0 };
        let values = terms.iter().map(|t| {
            let x = match &t.quantity {
                Quantity::Sensor(i) => p.sensordata()[*i],
                Quantity::SensorNorm(r) => p.sensordata()[r.clone()].iter().map(|v| v * v).sum::<f64>().sqrt(),
                Quantity::Distance(a, b) => {
                    let (a, b) = (Self::point(p, a), Self::point(p, b));
                    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
                }
                Quantity::Qpos(i) => p.qpos()[*i],
                Quantity::Qvel(i) => p.qvel()[*i],
                Quantity::Position(pt, axis) => Self::point(p, pt)[*axis],
            };
            (t.weight, tolerance(x, t.bounds, t.margin, t.sigmoid, t.value_at_margin))
        });
        match combine {
            Combine::Product => values.map(|(_, v)| v).product(),
            Combine::Sum => values.map(|(w, v)| w * v).sum(),
        }
    }

    fn action_bounds(&self, physics: &Physics) -> (Vec<f64>, Vec<f64>) {
        (vec![-1.0; physics.nu()], vec![1.0; physics.nu()])
    }

    /// `a ∈ [-1, 1]` (clipped) to `lo + (a + 1)/2 · (hi − lo)` of each actuator's range.
    fn write_ctrl(&self, action: &[f64], _spec: &EnvSpec, ctrl: &mut [f64]) {
        for (i, c) in ctrl.iter_mut().enumerate() {
            let a = action[i].clamp(-1.0, 1.0);
            *c = self.ctrl_low[i] + (a + 1.0) * 0.5 * (self.ctrl_high[i] - self.ctrl_low[i]);
        }
    }
}
