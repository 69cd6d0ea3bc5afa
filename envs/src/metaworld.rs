//! Meta-World's `button-press` and `sweep-into`, ported from metaworld 3.1.1
//! (`sawyer_xyz_env.py`, `envs/sawyer_button_press_v3.py`, `envs/sawyer_sweep_into_goal_v3.py`,
//! `utils/reward_utils.py`) as `gym.make("Meta-World/MT1", env_name=..., seed=...)` runs them.
//! PyPI's metaworld ships only the v3 tasks; the paper used v2 (see the README for what
//! differs).
//!
//! The Sawyer arm is driven by a mocap body: an action `(dx, dy, dz, g)` moves the mocap target
//! by `clip(d, ±1) · 0.01` (computed in f32, as metaworld's float32 actions are) inside the
//! hand's bounds, and `g` drives the two gripper fingers (`ctrl = (g, −g)`); five `mj_step`s
//! per control step, then `mj_rnePostConstraint` and `mj_forward`. The observation (39) is
//! the hand position, the gripper opening, the object's position and quaternion (padded to
//! 14), the previous frame's 18 values and the goal; step observations are clipped to the
//! hand and goal bounds (reset observations are not). 500 steps per episode.
//!
//! Randomness, as MT1 draws it: the 50 tasks of a seed are object positions drawn with NumPy's
//! legacy `RandomState(seed)` (two draws per reset, the second kept; sweep-into rejects objects
//! within 0.15 of the goal), and each reset picks one with `Generator(PCG64(seed)).choice(50)`.
//! Exactness notes: `np.linalg.norm` of a 3-vector is `sqrt(fma(z, z, fma(y, y, x·x)))` here
//! (OpenBLAS's kernel), and the pad positions sweep-into's reward calls "initial" are the
//! current ones (metaworld keeps views of `data.xpos`).

use mujoco_rs::mujoco_c::{self as mj, mjtObj};

use crate::physics::{Physics, PhysicsError};
use crate::rng::{NumpyRandomState, Pcg64};
use crate::{Env, EnvError, EnvSpec, PhysicsState, Step, TaskName, check_action};

const FRAME_SKIP: usize = 5;
const ACTION_SCALE: f32 = 0.01;
pub const EPISODE_LEN: usize = 500;
const N_TASKS: usize = 50;
const HAND_SPACE_LO: [f64; 3] = [-0.525, 0.348, -0.0525];
const HAND_SPACE_HI: [f64; 3] = [0.525, 1.025, 0.7];
const MOCAP_LO: [f64; 3] = [-0.5, 0.40, 0.05];
const MOCAP_HI: [f64; 3] = [0.5, 1.0, 0.5];
/// The hand's orientation target (w, x, y, z).
const MOCAP_QUAT: [f64; 4] = [1.0, 0.0, 1.0, 0.0];

/// `(path as the XMLs name it, bytes)`: the XMLs name every include, mesh and texture
/// `../…` relative to `sawyer_xyz/` (there is no `meshdir`), and MuJoCo's VFS takes the
/// literal strings.
macro_rules! mw_file {
    ($name:literal) => {
        (concat!("../", $name), include_bytes!(concat!(env!("REED_METAWORLD_DIR"), "/", $name)).as_slice())
    };
}

/// The main XML (`button` or `sweep`) and every file it pulls in.
fn model_files(main: &str) -> Vec<(&'static str, &'static [u8])> {
    let first = match main {
        "button" => (
            "sawyer_button_press.xml",
            include_bytes!(concat!(env!("REED_METAWORLD_DIR"), "/sawyer_xyz/sawyer_button_press.xml")).as_slice(),
        ),
        _ => (
            "sawyer_table_with_hole.xml",
            include_bytes!(concat!(env!("REED_METAWORLD_DIR"), "/sawyer_xyz/sawyer_table_with_hole.xml")).as_slice(),
        ),
    };
    vec![
        first,
        mw_file!("objects/assets/block_dependencies.xml"),
        mw_file!("objects/assets/buttonbox.xml"),
        mw_file!("objects/assets/buttonbox_dependencies.xml"),
        mw_file!("objects/assets/xyz_base.xml"),
        mw_file!("objects/assets/xyz_base_dependencies.xml"),
        mw_file!("objects/meshes/block/block.stl"),
        mw_file!("objects/meshes/buttonbox/stopbot.stl"),
        mw_file!("objects/meshes/buttonbox/stopbutton.stl"),
        mw_file!("objects/meshes/buttonbox/stopbuttonrim.stl"),
        mw_file!("objects/meshes/buttonbox/stopbuttonrod.stl"),
        mw_file!("objects/meshes/buttonbox/stoptop.stl"),
        mw_file!("objects/meshes/table/tablebody.stl"),
        mw_file!("objects/meshes/table/tabletop.stl"),
        mw_file!("objects/meshes/xyz_base/base.stl"),
        mw_file!("objects/meshes/xyz_base/eGripperBase.stl"),
        mw_file!("objects/meshes/xyz_base/head.stl"),
        mw_file!("objects/meshes/xyz_base/l0.stl"),
        mw_file!("objects/meshes/xyz_base/l1.stl"),
        mw_file!("objects/meshes/xyz_base/l2.stl"),
        mw_file!("objects/meshes/xyz_base/l3.stl"),
        mw_file!("objects/meshes/xyz_base/l4.stl"),
        mw_file!("objects/meshes/xyz_base/l5.stl"),
        mw_file!("objects/meshes/xyz_base/l6.stl"),
        mw_file!("objects/meshes/xyz_base/pedestal.stl"),
        mw_file!("scene/basic_scene.xml"),
        mw_file!("scene/basic_scene_b.xml"),
        mw_file!("textures/floor2.png"),
        mw_file!("textures/metal.png"),
        mw_file!("textures/metal1.png"),
        mw_file!("textures/wood2.png"),
        mw_file!("textures/wood4.png"),
    ]
}

/// The two Meta-World tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MetaWorldTask {
    ButtonPress,
    SweepInto,
}

impl MetaWorldTask {
    fn name(self) -> TaskName {
        match self {
            MetaWorldTask::ButtonPress => TaskName::ButtonPress,
            MetaWorldTask::SweepInto => TaskName::SweepInto,
        }
    }
    /// `_random_reset_space` (sweep-into's last three are drawn and unused).
    fn rand_space(self) -> (&'static [f64], &'static [f64]) {
        match self {
            MetaWorldTask::ButtonPress => (&[-0.1, 0.85, 0.115], &[0.1, 0.9, 0.115]),
            MetaWorldTask::SweepInto => {
                (&[-0.1, 0.6, 0.02, -0.001, 0.8399, 0.0199], &[0.1, 0.7, 0.02, 0.001, 0.8401, 0.0201])
            }
        }
    }
    /// `hand_init_pos` (button-press's is float32 in metaworld).
    fn hand_init(self) -> [f64; 3] {
        match self {
            MetaWorldTask::ButtonPress => [0.0, 0.4f32 as f64, 0.2f32 as f64],
            MetaWorldTask::SweepInto => [0.0, 0.6, 0.2],
        }
    }
    /// `goal_space`: the observation's goal bounds.
    fn goal_space(self) -> ([f64; 3], [f64; 3]) {
        match self {
            MetaWorldTask::ButtonPress => (MOCAP_LO, MOCAP_HI),
            MetaWorldTask::SweepInto => ([-0.001, 0.8399, 0.0199], [0.001, 0.8401, 0.0201]),
        }
    }
}

const SWEEP_GOAL: [f64; 3] = [0.0, 0.84, 0.02];

/// `np.linalg.norm` of a 3-vector as NumPy computes it on this hardware (fused).
fn norm3(v: [f64; 3]) -> f64 {
    v[2].mul_add(v[2], v[1].mul_add(v[1], v[0] * v[0])).sqrt()
}

fn sub3(a: &[f64], b: &[f64]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `reward_utils.tolerance(x, bounds, margin, sigmoid="long_tail")` (value at margin 0.1).
fn long_tail(x: f64, lower: f64, upper: f64, margin: f64) -> f64 {
    let in_bounds = lower <= x && x <= upper;
    if margin == 0.0 {
        return if in_bounds { 1.0 } else { 0.0 };
    }
    if in_bounds {
        return 1.0;
    }
    let d = if x < lower { lower - x } else { x - upper } / margin;
    // scale = sqrt(1 / 0.1 − 1) = 3 exactly.
    1.0 / ((d * 3.0).powi(2) + 1.0)
}

fn hamacher(a: f64, b: f64) -> f64 {
    let den = a + b - a * b;
    if den > 0.0 { a * b / den } else { 0.0 }
}

/// scipy's `Rotation.from_matrix(m).as_quat()` (x, y, z, w) for an orthogonal row-major `m`.
fn quat_xyzw(m: &[f64]) -> [f64; 4] {
    let at = |i: usize, j: usize| m[3 * i + j];
    let dec = [at(0, 0), at(1, 1), at(2, 2), at(0, 0) + at(1, 1) + at(2, 2)];
    let mut c = 0;
    for k in 1..4 {
        if dec[k] > dec[c] {
            c = k;
        }
    }
    let mut q = [0.0; 4];
    if c != 3 {
        let (i, j, k) = (c, (c + 1) % 3, (c + 2) % 3);
        q[i] = 1.0 - dec[3] + 2.0 * at(i, i);
        q[j] = at(j, i) + at(i, j);
        q[k] = at(k, i) + at(i, k);
        q[3] = at(k, j) - at(j, k);
    } else {
        q = [at(2, 1) - at(1, 2), at(0, 2) - at(2, 0), at(1, 0) - at(0, 1), 1.0 + dec[3]];
    }
    let n = ((q[0] * q[0] + q[1] * q[1] + q[2] * q[2]) + q[3] * q[3]).sqrt();
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

/// The MT1 task list of `seed`: 50 object positions (metaworld's `_make_tasks`).
fn task_vectors(task: MetaWorldTask, seed: u32) -> Vec<Vec<f64>> {
    let (lo, hi) = task.rand_space();
    let mut rs = NumpyRandomState::new(seed);
    let draw = |rs: &mut NumpyRandomState| -> Vec<f64> { lo.iter().zip(hi).map(|(&l, &h)| rs.uniform(l, h)).collect() };
    let reject = |v: &[f64]| {
        let (dx, dy) = (v[0] - 0.0, v[1] - 0.84);
        dy.mul_add(dy, dx * dx).sqrt() < 0.15
    };
    (0..N_TASKS)
        .map(|_| {
            // Each of the generating env's resets runs `reset_model` twice; the second draw stays.
            let mut v = Vec::new();
            for _ in 0..2 {
                v = draw(&mut rs);
                while task == MetaWorldTask::SweepInto && reject(&v) {
                    v = draw(&mut rs);
                }
            }
            v
        })
        .collect()
}

struct Ids {
    hand: usize,
    rclaw: usize,
    lclaw: usize,
    lpad: usize,
    rpad: usize,
    site_r: usize,
    site_l: usize,
    mocap: usize,
    objects: Objects,
}

/// What each task's own code reads and moves.
enum Objects {
    /// The box body (placed per episode), the button body, the `hole` and `buttonStart` sites.
    Button { box_body: usize, button: usize, hole: usize, start: usize },
    /// The object body and its geom, the goal site.
    Sweep { obj: usize, obj_geom: usize, goal: usize },
}

pub struct MetaWorldEnv {
    task: MetaWorldTask,
    pub(crate) physics: Physics,
    spec: EnvSpec,
    ids: Ids,
    tasks: Vec<Vec<f64>>,
    task_rng: Pcg64,
    obs: Vec<f64>,
    prev_obs: [f64; 18],
    target_pos: [f64; 3],
    obj_init_pos: [f64; 3],
    init_tcp: [f64; 3],
    obj_to_target_init: f64,
    steps: usize,
    success: bool,
}

// SAFETY helpers: MuJoCo arrays read and written through the raw model and data. Every index
// used is a valid id resolved at construction.
unsafe fn get3(p: *const f64, i: usize) -> [f64; 3] {
    unsafe { [*p.add(3 * i), *p.add(3 * i + 1), *p.add(3 * i + 2)] }
}
unsafe fn set<const K: usize>(p: *mut f64, i: usize, v: [f64; K]) {
    for (k, x) in v.into_iter().enumerate() {
        unsafe { *p.add(K * i + k) = x };
    }
}

impl MetaWorldEnv {
    pub fn physics(&self) -> &Physics {
        &self.physics
    }

    /// The model after the first reset (its objects where that episode put them).
    pub(crate) fn into_physics(mut self) -> Physics {
        let _ = self.reset(None);
        self.physics
    }

    pub fn new(task: MetaWorldTask, seed: u32) -> Result<MetaWorldEnv, EnvError> {
        let main = match task {
            MetaWorldTask::ButtonPress => "button",
            MetaWorldTask::SweepInto => "sweep",
        };
        let files = model_files(main);
        let mut physics = Physics::from_xml_files(files[0].0, &files)?;
        let id = |p: &Physics, kind: mjtObj, name: &str| {
            p.name_to_id(kind, name).ok_or_else(|| EnvError::Reset(format!("model has no {kind:?} named '{name}'")))
        };
        let (body, site, geom) = (mjtObj::mjOBJ_BODY, mjtObj::mjOBJ_SITE, mjtObj::mjOBJ_GEOM);
        let mocap_body = id(&physics, body, "mocap")?;
        // SAFETY: valid model; `mocap_body` is a body id.
        let mocap = unsafe { *physics.model().body_mocapid.add(mocap_body) } as usize;
        let objects = match task {
            MetaWorldTask::ButtonPress => Objects::Button {
                box_body: id(&physics, body, "box")?,
                button: id(&physics, body, "button")?,
                hole: id(&physics, site, "hole")?,
                start: id(&physics, site, "buttonStart")?,
            },
            MetaWorldTask::SweepInto => Objects::Sweep {
                obj: id(&physics, body, "obj")?,
                obj_geom: id(&physics, geom, "objGeom")?,
                goal: id(&physics, site, "goal")?,
            },
        };
        let ids = Ids {
            hand: id(&physics, body, "hand")?,
            rclaw: id(&physics, body, "rightclaw")?,
            lclaw: id(&physics, body, "leftclaw")?,
            lpad: id(&physics, body, "leftpad")?,
            rpad: id(&physics, body, "rightpad")?,
            site_r: id(&physics, site, "rightEndEffector")?,
            site_l: id(&physics, site, "leftEndEffector")?,
            mocap,
            objects,
        };
        // `reset_mocap_welds`: the first 11 fields of each weld (anchor, relative pose,
        // torque scale); the 12th, unused by welds, keeps its compiled value.
        {
            let (m, d) = physics.raw();
            // SAFETY: eq arrays hold `neq` rows of mjNEQDATA values.
            unsafe {
                for i in 0..(*m).neq as usize {
                    if *(*m).eq_type.add(i) == mj::mjtEq::mjEQ_WELD as i32 {
                        let row = (*m).eq_data.add(i * mj::mjNEQDATA as usize);
                        for (k, v) in [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0].into_iter().enumerate() {
                            *row.add(k) = v;
                        }
                    }
                }
                mj::mj_forward(m, d);
            }
        }
        let spec = EnvSpec {
            task: task.name(),
            obs_dim: 39,
            action_low: vec![-1.0; 4],
            action_high: vec![1.0; 4],
            episode_len: EPISODE_LEN,
            substeps: FRAME_SKIP,
            nq: physics.nq(),
            nv: physics.nv(),
            na: physics.na(),
        };
        Ok(MetaWorldEnv {
            task,
            physics,
            spec,
            ids,
            tasks: task_vectors(task, seed),
            task_rng: Pcg64::new(seed),
            obs: vec![0.0; 39],
            prev_obs: [0.0; 18],
            target_pos: [0.0; 3],
            obj_init_pos: [0.0; 3],
            init_tcp: [0.0; 3],
            obj_to_target_init: 0.0,
            steps: EPISODE_LEN,
            success: false,
        })
    }

    /// Whether the last step met the task's success condition (`info["success"]`).
    pub fn success(&self) -> bool {
        self.success
    }

    fn tcp_center(&mut self) -> [f64; 3] {
        let (_, d) = self.physics.raw();
        // SAFETY: valid site ids.
        let (r, l) = unsafe { (get3((*d).site_xpos, self.ids.site_r), get3((*d).site_xpos, self.ids.site_l)) };
        [(r[0] + l[0]) / 2.0, (r[1] + l[1]) / 2.0, (r[2] + l[2]) / 2.0]
    }

    fn xpos(&mut self, body: usize) -> [f64; 3] {
        *self.physics.xpos(body)
    }

    fn do_simulation(&mut self, ctrl: [f64; 2]) -> Result<(), PhysicsError> {
        self.physics.ctrl_mut().copy_from_slice(&ctrl);
        self.physics.checked(|p| {
            let (m, d) = p.raw();
            // SAFETY: valid model and data.
            unsafe {
                for _ in 0..FRAME_SKIP {
                    mj::mj_step(m, d);
                }
                mj::mj_rnePostConstraint(m, d);
            }
        })
    }

    fn set_mocap(&mut self, pos: [f64; 3]) {
        let (_, d) = self.physics.raw();
        // SAFETY: valid mocap index.
        unsafe {
            set((*d).mocap_pos, self.ids.mocap, pos);
            set((*d).mocap_quat, self.ids.mocap, MOCAP_QUAT);
        }
    }

    fn forward(&mut self) -> Result<(), PhysicsError> {
        self.physics.checked(|p| {
            let (m, d) = p.raw();
            // SAFETY: valid model and data.
            unsafe { mj::mj_forward(m, d) }
        })
    }

    /// This frame's 18 observation values.
    fn frame(&mut self) -> [f64; 18] {
        let hand = self.xpos(self.ids.hand);
        let (rc, lc) = (self.xpos(self.ids.rclaw), self.xpos(self.ids.lclaw));
        let grip = (norm3(sub3(&rc, &lc)) / 0.1).clamp(0.0, 1.0);
        let (_, d) = self.physics.raw();
        let (pos, quat) = match self.ids.objects {
            Objects::Button { button, .. } => {
                let p = self.physics.xpos(button);
                // SAFETY: valid body id.
                let q = unsafe { std::slice::from_raw_parts((*d).xquat.add(4 * button), 4) };
                ([p[0] + 0.0, p[1] + -0.193, p[2] + 0.0], [q[0], q[1], q[2], q[3]])
            }
            Objects::Sweep { obj, obj_geom, .. } => {
                let p = *self.physics.xpos(obj);
                // SAFETY: valid geom id.
                let m = unsafe { std::slice::from_raw_parts((*d).geom_xmat.add(9 * obj_geom), 9) };
                (p, quat_xyzw(m))
            }
        };
        let mut f = [0.0; 18];
        f[..3].copy_from_slice(&hand);
        f[3] = grip;
        f[4..7].copy_from_slice(&pos);
        f[7..11].copy_from_slice(&quat);
        f
    }

    /// `_get_obs`: this frame, the previous one, the goal.
    fn observe(&mut self) {
        let cur = self.frame();
        self.obs[..18].copy_from_slice(&cur);
        self.obs[18..36].copy_from_slice(&self.prev_obs);
        self.obs[36..].copy_from_slice(&self.target_pos);
        self.prev_obs = cur;
    }

    fn reset_hand(&mut self) -> Result<(), PhysicsError> {
        let hand = self.task.hand_init();
        for _ in 0..50 {
            self.set_mocap(hand);
            self.do_simulation([-1.0, 1.0])?;
        }
        self.init_tcp = self.tcp_center();
        Ok(())
    }

    fn reset_model(&mut self, rv: &[f64]) -> Result<(), EnvError> {
        self.reset_hand()?;
        let (m, d) = self.physics.raw();
        match self.ids.objects {
            Objects::Button { box_body, hole, start, .. } => {
                // SAFETY: valid body and site ids; qpos/qvel have ≥ 10 entries (checked below).
                unsafe { set((*m).body_pos, box_body, [rv[0], rv[1], rv[2]]) };
                self.obj_init_pos = [rv[0], rv[1], rv[2]];
                self.physics.qpos_mut()[9] = 0.0;
                self.physics.qvel_mut()[9] = 0.0;
                self.forward()?;
                let (_, d) = self.physics.raw();
                // SAFETY: as above.
                let (hole, start) = unsafe { (get3((*d).site_xpos, hole), get3((*d).site_xpos, start)) };
                self.target_pos = hole;
                self.obj_to_target_init = (hole[1] - start[1]).abs();
            }
            Objects::Sweep { obj, goal, .. } => {
                self.target_pos = SWEEP_GOAL;
                // The object's height as `_reset_hand` left it (not re-read after a forward).
                // SAFETY: valid body id.
                let z = unsafe { get3((*d).xpos, obj)[2] };
                self.obj_init_pos = [rv[0], rv[1], z];
                self.physics.qpos_mut()[9..12].copy_from_slice(&self.obj_init_pos);
                self.physics.qvel_mut()[9..15].fill(0.0);
                self.forward()?;
                let (m, _) = self.physics.raw();
                // SAFETY: valid site id.
                unsafe { set((*m).site_pos, goal, SWEEP_GOAL) };
            }
        }
        self.observe();
        Ok(())
    }

    /// Step observations are clipped to the hand, gripper and goal bounds.
    fn clip_obs(&mut self) {
        let (glo, ghi) = self.task.goal_space();
        for base in [0, 18] {
            for k in 0..3 {
                self.obs[base + k] = self.obs[base + k].clamp(HAND_SPACE_LO[k], HAND_SPACE_HI[k]);
            }
            self.obs[base + 3] = self.obs[base + 3].clamp(-1.0, 1.0);
        }
        for k in 0..3 {
            self.obs[36 + k] = self.obs[36 + k].clamp(glo[k], ghi[k]);
        }
    }

    /// The reward and success of the current observation.
    fn evaluate(&mut self) -> (f64, bool) {
        let obs = self.obs.clone();
        let obj = &obs[4..7];
        let tcp = self.tcp_center();
        match self.task {
            MetaWorldTask::ButtonPress => {
                let tcp_to_obj = norm3(sub3(obj, &tcp));
                let tcp_to_obj_init = norm3(sub3(obj, &self.init_tcp));
                let obj_to_target = (self.target_pos[1] - obj[1]).abs();
                let tcp_closed = obs[3].max(0.0);
                let near_button = long_tail(tcp_to_obj, 0.0, 0.05, tcp_to_obj_init);
                let pressed = long_tail(obj_to_target, 0.0, 0.005, self.obj_to_target_init);
                let mut reward = 2.0 * hamacher(tcp_closed, near_button);
                if tcp_to_obj <= 0.05 {
                    reward += 8.0 * pressed;
                }
                (reward, obj_to_target <= 0.02)
            }
            MetaWorldTask::SweepInto => {
                let target = [self.target_pos[0], self.target_pos[1], obj[2]];
                let obj_to_target = norm3(sub3(obj, &target));
                let in_place_margin = norm3(sub3(&self.obj_init_pos, &target));
                let in_place = long_tail(obj_to_target, 0.0, 0.05, in_place_margin);
                let grasped = self.sweep_caging(obj, 0.02, &tcp);
                let mut reward = 2.0 * grasped + 6.0 * hamacher(grasped, in_place);
                if obj_to_target < 0.05 {
                    reward = 10.0;
                }
                (reward, obj_to_target <= 0.05)
            }
        }
    }

    /// sweep-into's `_gripper_caging_reward`.
    fn sweep_caging(&mut self, obj: &[f64], obj_radius: f64, tcp: &[f64; 3]) -> f64 {
        let pad_success_margin = 0.05;
        let grip_success_margin = obj_radius + 0.005;
        let x_z_success_margin = 0.01;
        let left_pad = self.xpos(self.ids.lpad);
        let right_pad = self.xpos(self.ids.rpad);
        let dy_left = left_pad[1] - obj[1];
        let dy_right = obj[1] - right_pad[1];
        // metaworld's "initial" pads are views of the current ones.
        let right_margin = ((obj[1] - right_pad[1]).abs() - pad_success_margin).abs();
        let left_margin = ((obj[1] - left_pad[1]).abs() - pad_success_margin).abs();
        let right_caging = long_tail(dy_right, obj_radius, pad_success_margin, right_margin);
        let left_caging = long_tail(dy_left, obj_radius, pad_success_margin, left_margin);
        let right_gripping = long_tail(dy_right, obj_radius, grip_success_margin, right_margin);
        let left_gripping = long_tail(dy_left, obj_radius, grip_success_margin, left_margin);
        let y_caging = hamacher(right_caging, left_caging);
        let y_gripping = hamacher(right_gripping, left_gripping);
        // The x-z distances: the y component is v[1] + (−v[1]) = 0.
        let xz = |v: &[f64]| [v[0] + 0.0, v[1] + -v[1], v[2] + 0.0];
        let tcp_obj_norm_x_z = norm3(sub3(&xz(tcp), &xz(obj)));
        let margin = norm3(sub3(&xz(&self.obj_init_pos), &xz(&self.init_tcp))) - x_z_success_margin;
        let x_z_caging = long_tail(tcp_obj_norm_x_z, 0.0, x_z_success_margin, margin);
        let caging = hamacher(y_caging, x_z_caging);
        let gripping = if caging > 0.95 { y_gripping } else { 0.0 };
        (caging + gripping) / 2.0
    }
}

impl Env for MetaWorldEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u32>) -> Result<&[f64], EnvError> {
        if let Some(s) = seed {
            self.tasks = task_vectors(self.task, s);
            self.task_rng = Pcg64::new(s);
        }
        let rv = self.tasks[self.task_rng.integers_below(N_TASKS as u32) as usize].clone();
        self.steps = 0;
        self.success = false;
        let (m, d) = self.physics.raw();
        // SAFETY: valid model and data.
        unsafe { mj::mj_resetData(m, d) };
        self.prev_obs = [0.0; 18];
        self.reset_model(&rv)?;
        let cur: [f64; 18] = self.obs[..18].try_into().expect("18 values");
        self.prev_obs = cur;
        self.obs[18..36].copy_from_slice(&cur);
        Ok(&self.obs)
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, EnvError> {
        check_action(self.spec.task, 4, action)?;
        if self.steps >= EPISODE_LEN {
            return Err(EnvError::NeedsReset(EPISODE_LEN));
        }
        let (_, d) = self.physics.raw();
        // SAFETY: valid mocap index.
        let mocap = unsafe { get3((*d).mocap_pos, self.ids.mocap) };
        let mut target = [0.0; 3];
        for k in 0..3 {
            // metaworld's actions are float32: the scaled delta is a float32 product.
            let delta = ((action[k] as f32).clamp(-1.0, 1.0) * ACTION_SCALE) as f64;
            target[k] = (mocap[k] + delta).clamp(MOCAP_LO[k], MOCAP_HI[k]);
        }
        self.set_mocap(target);
        let g = action[3] as f32 as f64;
        self.do_simulation([g, -g])?;
        self.steps += 1;
        self.forward()?;
        self.observe();
        self.clip_obs();
        let (reward, success) = self.evaluate();
        self.success = success;
        Ok(Step { reward, truncated: self.steps == EPISODE_LEN, success: Some(success) })
    }

    fn obs(&self) -> &[f64] {
        &self.obs
    }

    fn physics_state(&self) -> PhysicsState {
        self.physics.state()
    }

    /// Sets `qpos`/`qvel`/`act` on the current episode's model (its object and goal placement
    /// and the mocap target stay) and recomputes the observation; the step count restarts.
    fn set_physics_state(&mut self, state: &PhysicsState) -> Result<&[f64], EnvError> {
        state.check(&self.spec)?;
        self.physics.write_state(state);
        self.forward()?;
        self.observe();
        self.steps = 0;
        Ok(&self.obs)
    }

    fn steps(&self) -> usize {
        self.steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_from_matrix_matches_scipy_on_known_rotations() {
        let id = quat_xyzw(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        assert_eq!(id, [0.0, 0.0, 0.0, 1.0]);
        // 90° about z: (0, 0, sin 45°, cos 45°).
        let q = quat_xyzw(&[0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let s = std::f64::consts::FRAC_1_SQRT_2;
        assert!((q[2] - s).abs() < 1e-15 && (q[3] - s).abs() < 1e-15, "{q:?}");
    }

    #[test]
    fn long_tail_is_one_in_bounds_and_a_tenth_at_the_margin() {
        assert_eq!(long_tail(0.01, 0.0, 0.05, 1.0), 1.0);
        assert!((long_tail(0.05 + 0.2, 0.0, 0.05, 0.2) - 0.1).abs() < 1e-12);
        assert_eq!(long_tail(0.3, 0.0, 0.05, 0.0), 0.0);
    }
}
