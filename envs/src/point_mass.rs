//! `point-mass-reach`: reed's own small task for learning tests that must finish in seconds.
//! A 2-D point mass, pushed by a force in [−1, 1]², must reach and stay at the origin.
//! Pure Rust (no MuJoCo); rewards in [0, 1] per step like the suite's.

use crate::rng::NumpyRandomState;
use crate::{Env, EnvError, EnvSpec, PhysicsState, Step, TaskName};

const DT: f64 = 0.05;
const FORCE: f64 = 4.0;
const DAMPING: f64 = 1.0;
const BOUND: f64 = 1.5;
const EPISODE_LEN: usize = 100;

#[derive(Debug, Clone)]
pub struct PointMassReach {
    spec: EnvSpec,
    rng: NumpyRandomState,
    pos: [f64; 2],
    vel: [f64; 2],
    obs: Vec<f64>,
    steps: usize,
    running: bool,
}

impl PointMassReach {
    pub fn new(seed: u32) -> PointMassReach {
        PointMassReach {
            spec: EnvSpec {
                task: TaskName::PointMassReach,
                obs_dim: 4,
                action_low: vec![-1.0; 2],
                action_high: vec![1.0; 2],
                episode_len: EPISODE_LEN,
                substeps: 1,
                nq: 2,
                nv: 2,
                na: 0,
            },
            rng: NumpyRandomState::new(seed),
            pos: [0.0; 2],
            vel: [0.0; 2],
            obs: vec![0.0; 4],
            steps: 0,
            running: false,
        }
    }

    fn refresh(&mut self) {
        self.obs.copy_from_slice(&[self.pos[0], self.pos[1], self.vel[0], self.vel[1]]);
    }

    /// 1 at the origin, falling linearly to 0 at distance 1.
    fn reward(&self) -> f64 {
        let d = (self.pos[0].powi(2) + self.pos[1].powi(2)).sqrt();
        (1.0 - d).max(0.0)
    }
}

impl Env for PointMassReach {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u32>) -> Result<&[f64], EnvError> {
        if let Some(s) = seed {
            self.rng = NumpyRandomState::new(s);
        }
        self.pos = [self.rng.uniform(-1.0, 1.0), self.rng.uniform(-1.0, 1.0)];
        self.vel = [0.0; 2];
        self.steps = 0;
        self.running = true;
        self.refresh();
        Ok(&self.obs)
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, EnvError> {
        if !self.running {
            return Err(EnvError::NeedsReset(self.steps));
        }
        crate::check_action(TaskName::PointMassReach, 2, action)?;
        for (i, a) in action.iter().enumerate() {
            let f = a.clamp(-1.0, 1.0) * FORCE;
            self.vel[i] += DT * (f - DAMPING * self.vel[i]);
            self.pos[i] = (self.pos[i] + DT * self.vel[i]).clamp(-BOUND, BOUND);
        }
        self.steps += 1;
        self.refresh();
        let truncated = self.steps >= EPISODE_LEN;
        self.running = !truncated;
        Ok(Step { reward: self.reward(), truncated, success: None })
    }

    fn obs(&self) -> &[f64] {
        &self.obs
    }

    fn physics_state(&self) -> PhysicsState {
        PhysicsState { qpos: self.pos.to_vec(), qvel: self.vel.to_vec(), act: vec![] }
    }

    fn set_physics_state(&mut self, s: &PhysicsState) -> Result<&[f64], EnvError> {
        for (field, got) in [("qpos", s.qpos.len()), ("qvel", s.qvel.len())] {
            if got != 2 {
                return Err(EnvError::StateDim { task: TaskName::PointMassReach, field, want: 2, got });
            }
        }
        self.pos = [s.qpos[0], s.qpos[1]];
        self.vel = [s.qvel[0], s.qvel[1]];
        self.steps = 0;
        self.running = true;
        self.refresh();
        Ok(&self.obs)
    }

    fn steps(&self) -> usize {
        self.steps
    }
}
