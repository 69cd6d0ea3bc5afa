//! The geom poses the labelling page draws equal MuJoCo's own for the same `qpos`: after
//! every env step (whose last call, `mj_step1`, poses the geoms for the new state) the
//! kinematics of that step's `qpos` give the env's `geom_xpos`/`geom_xmat`, exactly from
//! the f64 state and to f32 rounding from the f32 `qpos` a segment carries.

use reed_envs::{
    Cheetah, DmcEnv, DmcTask, Env, Kinematics, MetaWorldEnv, MetaWorldTask, Physics, Quadruped, Shape, TaskName, Walker,
};

/// Steps `env` with a fixed wavy action and checks every frame against its physics.
fn check<E: Env>(
    task: TaskName,
    env: &mut E,
    physics: impl Fn(&E) -> &Physics,
    reset: Option<u32>,
    steps: usize,
) -> Kinematics {
    let mut kin = Kinematics::new(task).unwrap();
    let scene = kin.scene().clone();
    assert!(scene.geoms.len() >= 5, "{task}: {} visible geoms", scene.geoms.len());
    assert!(scene.fps > 10.0 && scene.fps < 200.0, "{task}: {} fps", scene.fps);
    env.reset(reset).unwrap();
    let dim = env.spec().action_dim();
    let mut worst_f32 = 0.0f64;
    for t in 0..steps {
        let action: Vec<f64> = (0..dim).map(|i| (0.3 * t as f64 + i as f64).sin()).collect();
        env.step(&action).unwrap();
        let p = physics(env);
        let qpos = p.qpos().to_vec();
        let frame = kin.frame(&qpos).unwrap();
        assert_eq!(frame.poses.len(), 12 * scene.geoms.len());
        for (i, g) in scene.geoms.iter().enumerate() {
            let id = g.id;
            if !g.name.is_empty() {
                assert_eq!(p.name_to_id(mujoco_rs::mujoco_c::mjtObj::mjOBJ_GEOM, &g.name), Some(id));
            }
            let want: Vec<f64> = p.geom_xpos(id).iter().chain(p.geom_xmat(id)).copied().collect();
            assert_eq!(&frame.poses[12 * i..12 * i + 12], want.as_slice(), "{task} step {t} geom {id} {}", g.name);
        }
        // The f32 qpos a segment carries poses the same geoms to f32 precision.
        let q32: Vec<f64> = qpos.iter().map(|&v| v as f32 as f64).collect();
        let f32_frame = kin.frame(&q32).unwrap();
        for (a, b) in f32_frame.poses.iter().zip(&frame.poses) {
            worst_f32 = worst_f32.max((a - b).abs());
        }
    }
    assert!(worst_f32 < 1e-5, "{task}: f32 qpos moves a pose by {worst_f32}");
    kin
}

fn dmc<T: DmcTask>(task: T) -> DmcEnv<T> {
    DmcEnv::new(task, 0).unwrap()
}

#[test]
fn walker_geoms_match_mujoco_and_the_torso_is_the_observed_height() {
    let mut env = dmc(Walker::walk());
    let mut kin = check(TaskName::WalkerWalk, &mut env, DmcEnv::physics, Some(3), 60);
    let scene = kin.scene().clone();
    assert_eq!(scene.geoms.iter().filter(|g| g.shape == Shape::Plane).count(), 1, "one floor");
    assert!(scene.geoms.iter().any(|g| g.name == "torso" && g.shape == Shape::Capsule));
    // Independently of geom ids: the camera's follow point is the torso, whose height is
    // the walker's `height` observation (after its 14 orientations).
    let qpos = env.physics().qpos().to_vec();
    let f = kin.frame(&qpos).unwrap();
    assert_eq!(f.follow[2], env.obs()[14]);
}

#[test]
fn quadruped_and_cheetah_geoms_match_mujoco() {
    let mut q = dmc(Quadruped::walk());
    let kin = check(TaskName::QuadrupedWalk, &mut q, DmcEnv::physics, Some(3), 40);
    assert!(kin.scene().geoms.iter().any(|g| g.name == "torso" && g.shape == Shape::Ellipsoid));
    assert!(!kin.scene().camera.planar);
    let mut c = dmc(Cheetah::run());
    check(TaskName::CheetahRun, &mut c, DmcEnv::physics, Some(3), 40);
}

#[test]
fn button_press_geoms_match_mujoco_in_the_first_episode_with_meshes_as_boxes() {
    let mut env = MetaWorldEnv::new(MetaWorldTask::ButtonPress, 0).unwrap();
    // Meta-World places its objects per episode by editing the model, which `qpos` does
    // not carry: the page shows them where the first episode of seed 0 put them, so the
    // check uses that episode (the arm and every joint are posed exactly in any episode).
    let kin = check(TaskName::ButtonPress, &mut env, MetaWorldEnv::physics, None, 30);
    assert!(kin.scene().geoms.iter().any(|g| g.shape == Shape::Box), "the arm's meshes, as boxes");
    assert!(kin.scene().camera.fixed_target.is_some());
}

#[test]
fn a_wrong_sized_qpos_is_refused_naming_the_sizes() {
    let mut kin = Kinematics::new(TaskName::WalkerWalk).unwrap();
    let e = kin.frame(&[0.0; 3]).unwrap_err().to_string();
    assert!(e.contains("qpos") && e.contains('3') && e.contains('9'), "{e}");
    assert!(Kinematics::new(TaskName::PointMassReach).is_err());
}
