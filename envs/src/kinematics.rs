//! What a person needs to see a segment: the poses of a task's visible geoms for any `qpos`,
//! from MuJoCo's own forward kinematics (`mj_kinematics`), with no renderer and no GPU.
//!
//! [`Kinematics::scene`] describes the geoms once (shape, size, colour) and a camera the
//! task suits; [`Kinematics::frame`] gives every visible geom's world position and
//! orientation for one `qpos`. A client draws them however it likes (the labelling page
//! draws them on a 2D canvas).

/// The canvas renderer of what [`Kinematics`] poses (JavaScript, for pages that draw
/// segments or episodes: the labelling page and the policy player).
pub const RENDER_JS: &str = include_str!("render.js");

use mujoco_rs::mujoco_c::{self as mj, mjtGeom, mjtObj};
use serde::Serialize;

use crate::dmc::{Cheetah, DmcEnv, Quadruped, Walker};
use crate::metaworld::{MetaWorldEnv, MetaWorldTask};
use crate::{Env, EnvError, Physics, TaskName, TaskSpec};

/// A geom's shape, as the page draws it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Shape {
    /// The floor (drawn as a grid under the camera; its pose is the floor's).
    Plane,
    Sphere,
    Capsule,
    Ellipsoid,
    Cylinder,
    Box,
}

/// One visible geom. `size` is in MuJoCo's convention for the shape (radius; radius and half
/// length; three semi-axes; three half-extents). A mesh is drawn as its bounding box, whose
/// centre is `offset` in the geom's frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneGeom {
    /// MuJoCo's geom id and name (Meta-World's are mostly unnamed).
    pub id: usize,
    pub name: String,
    pub shape: Shape,
    pub size: [f64; 3],
    pub offset: [f64; 3],
    pub rgba: [f32; 4],
}

/// How to look at a task: a camera `distance` from its target, at `azimuth` (degrees about
/// +z, 90 looks along +y) and `elevation` (degrees, negative looks down). The target is the
/// frame's `follow` point (the torso), or `fixed_target` for a scene that does not move.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Camera {
    pub distance: f64,
    pub azimuth: f64,
    pub elevation: f64,
    pub fovy: f64,
    /// Planar tasks move in x–z only: the page keeps the camera height fixed.
    pub planar: bool,
    pub fixed_target: Option<[f64; 3]>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scene {
    pub task: String,
    /// What a person sees the task called: a built-in task's name, a task file's `name`.
    pub name: String,
    /// What a person labelling it is asked to prefer (shown above every pair).
    pub instruction: String,
    /// Frames per second of a segment (one frame per control step).
    pub fps: f64,
    pub geoms: Vec<SceneGeom>,
    pub camera: Camera,
}

/// One frame: per visible geom (scene order) its world position (3) then its rotation
/// matrix (9, row-major), flattened; and the point the camera follows.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Frame {
    pub poses: Vec<f64>,
    pub follow: [f64; 3],
}

/// A task's model, posed from `qpos` alone.
pub struct Kinematics {
    physics: Physics,
    /// Geom ids drawn, in scene order.
    visible: Vec<usize>,
    follow_body: usize,
    scene: Scene,
}

/// MuJoCo's default geom colour: a geom still showing it takes its material's colour.
const DEFAULT_RGBA: [f32; 4] = [0.5, 0.5, 0.5, 1.0];

impl Kinematics {
    pub fn new(task: TaskName) -> Result<Kinematics, EnvError> {
        fn parts<E: Env>(env: E, into: impl FnOnce(E) -> Physics) -> (Physics, usize) {
            let substeps = env.spec().substeps;
            (into(env), substeps)
        }
        let mut follow = None;
        let (mut name, mut instruction) =
            (task.as_str().to_string(), task.instruction().unwrap_or_default().to_string());
        let ((physics, substeps), camera) = match task {
            TaskName::WalkerWalk => (parts(DmcEnv::new(Walker::walk(), 0)?, DmcEnv::into_physics), side_camera(3.0)),
            TaskName::CheetahRun => (parts(DmcEnv::new(Cheetah::run(), 0)?, DmcEnv::into_physics), side_camera(3.5)),
            TaskName::QuadrupedWalk => (
                parts(DmcEnv::new(Quadruped::walk(), 0)?, DmcEnv::into_physics),
                Camera {
                    distance: 4.0,
                    azimuth: 120.0,
                    elevation: -22.0,
                    fovy: 45.0,
                    planar: false,
                    fixed_target: None,
                },
            ),
            TaskName::ButtonPress | TaskName::SweepInto => {
                let t =
                    if task == TaskName::ButtonPress { MetaWorldTask::ButtonPress } else { MetaWorldTask::SweepInto };
                let camera = Camera {
                    distance: 1.5,
                    azimuth: 135.0,
                    elevation: -30.0,
                    fovy: 45.0,
                    planar: false,
                    fixed_target: Some([0.0, 0.7, 0.1]),
                };
                (parts(MetaWorldEnv::new(t, 0)?, MetaWorldEnv::into_physics), camera)
            }
            TaskName::File(f) => {
                // The spec's camera, following its body (or looking at its fixed target).
                let (spec, physics) = TaskSpec::load(std::path::Path::new(f.path()))?;
                let physics = physics.ok_or_else(|| {
                    EnvError::Reset(format!("{task} has no model to draw (its [external] section names none)"))
                })?;
                follow = Some(spec.follow_body.unwrap_or(0));
                (name, instruction) = (spec.name, spec.instruction);
                ((physics, spec.substeps), spec.camera)
            }
            TaskName::PointMassReach => {
                return Err(EnvError::Reset("point-mass-reach has no MuJoCo model to render".into()));
            }
        };
        let fps = 1.0 / (physics.model().opt.timestep * substeps as f64);
        let follow_body = follow.unwrap_or_else(|| physics.name_to_id(mjtObj::mjOBJ_BODY, "torso").unwrap_or(0));
        let m = physics.model();
        let ngeom = m.ngeom as usize;
        // SAFETY: every array below has `ngeom` rows of the stated width (MuJoCo's layout).
        let row =
            |p: *const f64, w: usize, i: usize| -> Vec<f64> { unsafe { (0..w).map(|k| *p.add(w * i + k)).collect() } };
        let mut visible = Vec::new();
        let mut geoms = Vec::new();
        for g in 0..ngeom {
            let (gtype, group, matid) = unsafe { (*m.geom_type.add(g), *m.geom_group.add(g), *m.geom_matid.add(g)) };
            let mut rgba: [f32; 4] = unsafe { std::array::from_fn(|k| *m.geom_rgba.add(4 * g + k)) };
            if rgba == DEFAULT_RGBA && matid >= 0 {
                rgba = unsafe { std::array::from_fn(|k| *m.mat_rgba.add(4 * matid as usize + k)) };
            }
            // MuJoCo's viewer shows groups 0–2 by default; Meta-World keeps collision
            // geoms in group 3 and up.
            if group > 2 || rgba[3] == 0.0 {
                continue;
            }
            let size = row(m.geom_size, 3, g);
            let (shape, size, offset) = match gtype {
                t if t == mjtGeom::mjGEOM_PLANE as i32 || t == mjtGeom::mjGEOM_HFIELD as i32 => {
                    (Shape::Plane, size, vec![0.0; 3])
                }
                t if t == mjtGeom::mjGEOM_SPHERE as i32 => (Shape::Sphere, size, vec![0.0; 3]),
                t if t == mjtGeom::mjGEOM_CAPSULE as i32 => (Shape::Capsule, size, vec![0.0; 3]),
                t if t == mjtGeom::mjGEOM_ELLIPSOID as i32 => (Shape::Ellipsoid, size, vec![0.0; 3]),
                t if t == mjtGeom::mjGEOM_CYLINDER as i32 => (Shape::Cylinder, size, vec![0.0; 3]),
                t if t == mjtGeom::mjGEOM_BOX as i32 => (Shape::Box, size, vec![0.0; 3]),
                t if t == mjtGeom::mjGEOM_MESH as i32 => {
                    let aabb = row(m.geom_aabb, 6, g);
                    (Shape::Box, aabb[3..].to_vec(), aabb[..3].to_vec())
                }
                _ => continue,
            };
            visible.push(g);
            geoms.push(SceneGeom {
                id: g,
                name: geom_name(&physics, g),
                shape,
                size: [size[0], size[1], size[2]],
                offset: [offset[0], offset[1], offset[2]],
                rgba,
            });
        }
        let scene = Scene { task: task.as_str().to_string(), name, instruction, fps, geoms, camera };
        Ok(Kinematics { physics, visible, follow_body, scene })
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    pub fn nq(&self) -> usize {
        self.physics.nq()
    }

    /// Poses every visible geom for `qpos` (`mj_kinematics`: positions only, no dynamics).
    pub fn frame(&mut self, qpos: &[f64]) -> Result<Frame, EnvError> {
        if qpos.len() != self.nq() {
            return Err(EnvError::StateDim { task: self.task(), field: "qpos", want: self.nq(), got: qpos.len() });
        }
        self.physics.qpos_mut().copy_from_slice(qpos);
        let (m, d) = self.physics.raw();
        // SAFETY: valid model and data, exclusively borrowed.
        unsafe { mj::mj_kinematics(m, d) };
        let mut poses = Vec::with_capacity(12 * self.visible.len());
        for &g in &self.visible {
            poses.extend_from_slice(self.physics.geom_xpos(g));
            poses.extend_from_slice(self.physics.geom_xmat(g));
        }
        Ok(Frame { poses, follow: *self.physics.xpos(self.follow_body) })
    }

    fn task(&self) -> TaskName {
        self.scene.task.parse().expect("the scene's task is a task name")
    }
}

/// dm_control's `side` cameras: looking along +y at the torso, slightly from above.
fn side_camera(distance: f64) -> Camera {
    Camera { distance, azimuth: 90.0, elevation: -8.0, fovy: 45.0, planar: true, fixed_target: None }
}

fn geom_name(p: &Physics, g: usize) -> String {
    let m = p.model();
    // SAFETY: `name_geomadr[g]` indexes the NUL-terminated names buffer.
    unsafe {
        let adr = *m.name_geomadr.add(g) as usize;
        std::ffi::CStr::from_ptr(m.names.add(adr)).to_string_lossy().into_owned()
    }
}
