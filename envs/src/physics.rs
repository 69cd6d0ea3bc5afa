//! A thin owner of one MuJoCo model and its data, with dm_control's stepping and reset rules.
//!
//! We call MuJoCo's C API directly (through mujoco-rs's bindings) for the hot path: one
//! control step is a handful of FFI calls and no allocation.

use std::sync::Once;

use mujoco_rs::mujoco_c::{self as mj, mjData, mjModel, mjtDisableBit, mjtNum, mjtWarning};
use mujoco_rs::prelude::MjModel;
use mujoco_rs::wrappers::mj_auxiliary::MjVfs;

/// MuJoCo's warning kinds, in `mjtWarning` order.
const WARNING_NAMES: [&str; mjtWarning::mjNWARNING as usize] = [
    "mjWARN_INERTIA",
    "mjWARN_CONTACTFULL",
    "mjWARN_CNSTRFULL",
    "mjWARN_BADQPOS",
    "mjWARN_BADQVEL",
    "mjWARN_BADQACC",
    "mjWARN_BADCTRL",
];

#[derive(Debug, Clone, thiserror::Error)]
pub enum PhysicsError {
    /// dm_control raises `PhysicsError` for any new MuJoCo warning during a step; so do we.
    #[error("physics state is invalid: MuJoCo warned {0} (time {1:.4}s)")]
    Warning(String, f64),
    #[error("could not load MuJoCo model '{name}': {reason}")]
    Load { name: String, reason: String },
}

static LOG_HOOK: Once = Once::new();

fn route_mujoco_log_to_tracing() {
    fn handler(msg: &mujoco_rs::prelude::MjLogMessage) {
        use mujoco_rs::mujoco_c::mjtLogLevel as L;
        let (subject, body) = (msg.subject(), msg.body().unwrap_or(""));
        match msg.level() {
            L::mjLOG_DEBUG => tracing::debug!(target: "mujoco", "{subject} {body}"),
            L::mjLOG_INFO => tracing::info!(target: "mujoco", "{subject} {body}"),
            L::mjLOG_WARNING => tracing::warn!(target: "mujoco", "{subject} {body}"),
            L::mjLOG_ERROR => tracing::error!(target: "mujoco", "{subject} {body}"),
        }
    }
    // SAFETY: `Once` makes this the only call; it runs before this process's first model exists.
    LOG_HOOK.call_once(|| unsafe { mujoco_rs::logging::set_log_handler(handler) });
}

pub struct Physics {
    model: MjModel,
    data: *mut mjData,
}

// SAFETY: `Physics` owns its model and data exclusively; MuJoCo has no thread affinity.
unsafe impl Send for Physics {}

impl Drop for Physics {
    fn drop(&mut self) {
        // SAFETY: `data` came from `mj_makeData` and is freed once, here.
        unsafe { mj::mj_deleteData(self.data) }
    }
}

impl Physics {
    /// Compiles `main` with every other file of `files` available to it by name, all from
    /// memory, so the working directory never matters.
    pub fn from_xml_files(main: &str, files: &[(&str, &[u8])]) -> Result<Physics, PhysicsError> {
        route_mujoco_log_to_tracing();
        let load_err = |reason: String| PhysicsError::Load { name: main.to_string(), reason };
        let mut vfs = MjVfs::new();
        for (name, bytes) in files {
            vfs.add_from_buffer(name, bytes).map_err(|e| load_err(format!("{name}: {e}")))?;
        }
        let model = MjModel::from_xml_vfs(main, &vfs).map_err(|e| load_err(e.to_string()))?;
        // SAFETY: the model is valid; a null return is checked.
        let data = unsafe { mj::mj_makeData(model.ffi()) };
        if data.is_null() {
            return Err(load_err("mj_makeData failed".into()));
        }
        Ok(Physics { model, data })
    }

    /// Compiles the MJCF file at `path`, whose includes, meshes and textures MuJoCo resolves
    /// against the file's own directory (a task file's model).
    pub fn from_xml_path(path: &std::path::Path) -> Result<Physics, PhysicsError> {
        route_mujoco_log_to_tracing();
        let load_err = |reason: String| PhysicsError::Load { name: path.display().to_string(), reason };
        let model = MjModel::from_xml(path).map_err(|e| load_err(e.to_string()))?;
        // SAFETY: the model is valid; a null return is checked.
        let data = unsafe { mj::mj_makeData(model.ffi()) };
        if data.is_null() {
            return Err(load_err("mj_makeData failed".into()));
        }
        Ok(Physics { model, data })
    }

    pub fn model(&self) -> &mjModel {
        self.model.ffi()
    }

    pub fn data(&self) -> &mjData {
        // SAFETY: non-null and owned by self.
        unsafe { &*self.data }
    }

    fn m(&self) -> *const mjModel {
        self.model.ffi()
    }

    /// The raw model and data, for tasks that edit the model per episode (Meta-World moves
    /// bodies and sites) or use arrays this type has no accessor for.
    pub(crate) fn raw(&mut self) -> (*mut mjModel, *mut mjData) {
        // SAFETY: the pointers are valid while `self` lives; `&mut self` makes their use
        // exclusive for the borrow.
        (unsafe { self.model.ffi_mut() } as *mut mjModel, self.data)
    }

    fn warning_counts(&self) -> [i32; WARNING_NAMES.len()] {
        std::array::from_fn(|i| self.data().warning[i].number)
    }

    /// Runs `f` and fails if MuJoCo raised any warning meanwhile (dm_control's
    /// `check_invalid_state`).
    pub fn checked(&mut self, f: impl FnOnce(&mut Physics)) -> Result<(), PhysicsError> {
        let before = self.warning_counts();
        f(self);
        let after = self.warning_counts();
        let new: Vec<&str> = (0..before.len()).filter(|&i| after[i] > before[i]).map(|i| WARNING_NAMES[i]).collect();
        if new.is_empty() { Ok(()) } else { Err(PhysicsError::Warning(new.join(", "), self.data().time)) }
    }

    /// `mj_forward` with actuation disabled, as dm_control's `reset`/`after_reset` do
    /// ("we don't yet have meaningful control inputs").
    pub fn forward_without_actuation(&mut self) -> Result<(), PhysicsError> {
        let flag = mjtDisableBit::mjDSBL_ACTUATION as i32;
        // SAFETY: we own the model; the flag is restored before anyone else reads it.
        let opt = unsafe { &mut self.model.ffi_mut().opt };
        let saved = opt.disableflags;
        opt.disableflags |= flag;
        let result = self.checked(|p| unsafe { mj::mj_forward(p.m(), p.data) });
        // SAFETY: as above.
        unsafe { self.model.ffi_mut().opt.disableflags = saved };
        result
    }

    /// dm_control's `Physics.reset_context`: `mj_resetData` and a forward pass (whose warnings
    /// dm_control ignores), then `body` sets the state, then a checked forward pass.
    pub fn reset_context<E: From<PhysicsError>>(
        &mut self,
        body: impl FnOnce(&mut Physics) -> Result<(), E>,
    ) -> Result<(), E> {
        // SAFETY: valid model and data.
        unsafe { mj::mj_resetData(self.m(), self.data) };
        let _ = self.forward_without_actuation();
        body(self)?;
        self.forward_without_actuation()?;
        Ok(())
    }

    /// dm_control's legacy `Physics.step(n)`: finish the pending step with `mj_step2`, take
    /// `n - 1` full steps, then `mj_step1` so positions and velocities are up to date for the
    /// observation. Any MuJoCo warning is an error.
    pub fn step(&mut self, n: usize) -> Result<(), PhysicsError> {
        debug_assert!(n >= 1);
        self.checked(|p| unsafe {
            mj::mj_step2(p.m(), p.data);
            for _ in 1..n {
                mj::mj_step(p.m(), p.data);
            }
            mj::mj_step1(p.m(), p.data);
        })
    }

    /// Plain `mj_step` × n: the raw limit the benchmark compares against.
    pub fn raw_steps(&mut self, n: usize) {
        for _ in 0..n {
            // SAFETY: valid model and data.
            unsafe { mj::mj_step(self.m(), self.data) };
        }
    }

    pub fn nq(&self) -> usize {
        self.model().nq as usize
    }
    pub fn nv(&self) -> usize {
        self.model().nv as usize
    }
    pub fn na(&self) -> usize {
        self.model().na as usize
    }
    pub fn nu(&self) -> usize {
        self.model().nu as usize
    }
    pub fn nbody(&self) -> usize {
        self.model().nbody as usize
    }

    pub fn qpos(&self) -> &[f64] {
        self.slice(self.data().qpos, self.nq())
    }
    pub fn qpos_mut(&mut self) -> &mut [f64] {
        let n = self.nq();
        self.slice_mut(self.data().qpos, n)
    }
    pub fn qvel(&self) -> &[f64] {
        self.slice(self.data().qvel, self.nv())
    }
    pub fn qvel_mut(&mut self) -> &mut [f64] {
        let n = self.nv();
        self.slice_mut(self.data().qvel, n)
    }
    pub fn act(&self) -> &[f64] {
        self.slice(self.data().act, self.na())
    }
    pub fn act_mut(&mut self) -> &mut [f64] {
        let n = self.na();
        self.slice_mut(self.data().act, n)
    }
    /// `qpos`, `qvel`, `act` as they are now.
    pub fn state(&self) -> crate::PhysicsState {
        crate::PhysicsState { qpos: self.qpos().to_vec(), qvel: self.qvel().to_vec(), act: self.act().to_vec() }
    }

    /// Writes `qpos`, `qvel`, `act` (sizes checked by [`crate::PhysicsState::check`]).
    pub fn write_state(&mut self, s: &crate::PhysicsState) {
        self.qpos_mut().copy_from_slice(&s.qpos);
        self.qvel_mut().copy_from_slice(&s.qvel);
        self.act_mut().copy_from_slice(&s.act);
    }

    pub fn ctrl_mut(&mut self) -> &mut [f64] {
        let n = self.nu();
        self.slice_mut(self.data().ctrl, n)
    }
    pub fn sensordata(&self) -> &[f64] {
        self.slice(self.data().sensordata, self.model().nsensordata as usize)
    }
    /// Body frame positions, `nbody × 3`.
    pub fn xpos(&self, body: usize) -> &[f64; 3] {
        self.row(self.data().xpos, body)
    }
    /// Body frame orientations, `nbody × 9`, row-major (xx, xy, xz, yx, ...).
    pub fn xmat(&self, body: usize) -> &[f64; 9] {
        self.row(self.data().xmat, body)
    }
    pub fn ngeom(&self) -> usize {
        self.model().ngeom as usize
    }
    /// Geom positions as last posed (`mj_kinematics`, also run by every step), `ngeom × 3`.
    pub fn geom_xpos(&self, geom: usize) -> &[f64; 3] {
        self.row_of(self.data().geom_xpos, geom, self.ngeom())
    }
    /// Geom orientations, `ngeom × 9`, row-major.
    pub fn geom_xmat(&self, geom: usize) -> &[f64; 9] {
        self.row_of(self.data().geom_xmat, geom, self.ngeom())
    }
    pub fn ncon(&self) -> usize {
        self.data().ncon as usize
    }
    pub fn set_time(&mut self, t: f64) {
        // SAFETY: plain field write on owned data.
        unsafe { (*self.data).time = t };
    }

    /// Actuator control bounds, `(low, high)` per actuator.
    pub fn ctrl_range(&self) -> (Vec<f64>, Vec<f64>) {
        let r = self.slice(self.model().actuator_ctrlrange, 2 * self.nu());
        (r.iter().step_by(2).copied().collect(), r.iter().skip(1).step_by(2).copied().collect())
    }

    pub fn njnt(&self) -> usize {
        self.model().njnt as usize
    }
    /// `mjtJoint` per joint (free 0, ball 1, slide 2, hinge 3).
    pub fn jnt_type(&self) -> &[i32] {
        self.slice(self.model().jnt_type, self.njnt())
    }
    pub fn jnt_qposadr(&self) -> &[i32] {
        self.slice(self.model().jnt_qposadr, self.njnt())
    }
    pub fn jnt_dofadr(&self) -> &[i32] {
        self.slice(self.model().jnt_dofadr, self.njnt())
    }
    pub fn jnt_limited(&self) -> &[bool] {
        self.slice(self.model().jnt_limited, self.njnt())
    }
    /// `(low, high)` per joint.
    pub fn jnt_range(&self, joint: usize) -> (f64, f64) {
        let r = self.slice(self.model().jnt_range, 2 * self.njnt());
        (r[2 * joint], r[2 * joint + 1])
    }
    pub fn nsensor(&self) -> usize {
        self.model().nsensor as usize
    }
    /// `mjtSensor` per sensor.
    pub fn sensor_type(&self) -> &[i32] {
        self.slice(self.model().sensor_type, self.nsensor())
    }
    /// Where each sensor's values start in `sensordata`, and how many there are.
    pub fn sensor_span(&self, sensor: usize) -> std::ops::Range<usize> {
        let adr = self.slice(self.model().sensor_adr, self.nsensor())[sensor] as usize;
        let dim = self.slice(self.model().sensor_dim, self.nsensor())[sensor] as usize;
        adr..adr + dim
    }

    pub fn nsite(&self) -> usize {
        self.model().nsite as usize
    }
    /// Site positions, `nsite × 3`.
    pub fn site_xpos(&self, site: usize) -> &[f64; 3] {
        self.row_of(self.data().site_xpos, site, self.nsite())
    }
    pub fn nkey(&self) -> usize {
        self.model().nkey as usize
    }
    /// Keyframe `key`'s `qpos` (`nkey × nq`).
    pub fn key_qpos(&self, key: usize) -> &[f64] {
        assert!(key < self.nkey());
        &self.slice(self.model().key_qpos, self.nkey() * self.nq())[key * self.nq()..(key + 1) * self.nq()]
    }
    /// The model's timestep, in seconds.
    pub fn timestep(&self) -> f64 {
        self.model().opt.timestep
    }
    /// Whether each actuator's control is clamped to its `ctrlrange`.
    pub fn ctrl_limited(&self) -> &[bool] {
        self.slice(self.model().actuator_ctrllimited, self.nu())
    }

    /// The names of every object of `kind` that has one, in id order (for a message that says
    /// what a model does have).
    pub fn names(&self, kind: mj::mjtObj) -> Vec<String> {
        let count = match kind {
            mj::mjtObj::mjOBJ_BODY => self.nbody(),
            mj::mjtObj::mjOBJ_JOINT => self.njnt(),
            mj::mjtObj::mjOBJ_SENSOR => self.nsensor(),
            mj::mjtObj::mjOBJ_SITE => self.nsite(),
            mj::mjtObj::mjOBJ_GEOM => self.ngeom(),
            mj::mjtObj::mjOBJ_ACTUATOR => self.nu(),
            mj::mjtObj::mjOBJ_KEY => self.nkey(),
            _ => 0,
        };
        (0..count)
            .filter_map(|i| {
                // SAFETY: valid model; `i` is below the kind's count; the name is NUL-terminated.
                let p = unsafe { mj::mj_id2name(self.m(), kind as i32, i as i32) };
                (!p.is_null()).then(|| unsafe { std::ffi::CStr::from_ptr(p) }.to_string_lossy().into_owned())
            })
            .filter(|n| !n.is_empty())
            .collect()
    }

    pub fn name_to_id(&self, kind: mj::mjtObj, name: &str) -> Option<usize> {
        let c = std::ffi::CString::new(name).ok()?;
        // SAFETY: valid model and NUL-terminated name.
        let id = unsafe { mj::mj_name2id(self.m(), kind as i32, c.as_ptr()) };
        (id >= 0).then_some(id as usize)
    }

    fn slice<T>(&self, p: *const T, n: usize) -> &[T] {
        if n == 0 {
            return &[];
        }
        // SAFETY: MuJoCo allocates `n` values at `p` for the lifetime of the data/model.
        unsafe { std::slice::from_raw_parts(p, n) }
    }
    fn slice_mut(&mut self, p: *mut mjtNum, n: usize) -> &mut [f64] {
        if n == 0 {
            return &mut [];
        }
        // SAFETY: as `slice`, and `&mut self` makes the borrow exclusive.
        unsafe { std::slice::from_raw_parts_mut(p, n) }
    }
    fn row<const K: usize>(&self, p: *const mjtNum, i: usize) -> &[f64; K] {
        self.row_of(p, i, self.nbody())
    }

    fn row_of<const K: usize>(&self, p: *const mjtNum, i: usize, rows: usize) -> &[f64; K] {
        assert!(i < rows);
        // SAFETY: `p` holds `rows` rows of K values.
        unsafe { &*(p.add(i * K) as *const [f64; K]) }
    }
}
