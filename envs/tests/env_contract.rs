//! The `Env` contract beyond parity: episode length, bad input, physics errors.

use reed_envs::{EnvError, PhysicsError, PhysicsState, TaskName};

#[test]
fn episodes_truncate_after_1000_control_steps() {
    for task in TaskName::DMC {
        let mut env = reed_envs::make(task, 3).unwrap();
        env.reset(None).unwrap();
        let zero = vec![0.0; env.spec().action_dim()];
        for t in 1..=1000 {
            let s = env.step(&zero).unwrap();
            assert_eq!(s.truncated, t == 1000, "{task} step {t}");
            assert!(s.reward.is_finite() && (0.0..=1.0).contains(&s.reward), "{task}: reward {}", s.reward);
        }
        assert!(matches!(env.step(&zero), Err(EnvError::NeedsReset(1000))));
        env.reset(None).unwrap();
        assert_eq!(env.steps(), 0);
    }
}

#[test]
fn observation_sizes_are_dm_controls() {
    let want = [(TaskName::WalkerWalk, 24, 6), (TaskName::CheetahRun, 17, 6), (TaskName::QuadrupedWalk, 78, 12)];
    for (task, obs, act) in want {
        let mut env = reed_envs::make(task, 0).unwrap();
        assert_eq!(env.reset(None).unwrap().len(), obs);
        assert_eq!(env.spec().obs_dim, obs);
        assert_eq!(env.spec().action_dim(), act);
    }
}

#[test]
fn bad_actions_are_refused_with_the_reason() {
    let mut env = reed_envs::make(TaskName::WalkerWalk, 0).unwrap();
    assert!(matches!(env.step(&[0.0; 6]), Err(EnvError::NeedsReset(0))));
    env.reset(None).unwrap();
    let err = env.step(&[0.0; 5]).unwrap_err();
    assert_eq!(err.to_string(), "action has 5 dimensions, walker-walk takes 6");
    let err = env.step(&[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0]).unwrap_err();
    assert!(matches!(err, EnvError::ActionNotFinite { index: 2, .. }), "{err}");
    // Refused actions leave the episode running.
    assert!(env.step(&[0.0; 6]).is_ok());
}

#[test]
fn out_of_range_actions_act_as_clipped() {
    let mut a = reed_envs::make(TaskName::CheetahRun, 0).unwrap();
    let mut b = reed_envs::make(TaskName::CheetahRun, 0).unwrap();
    a.reset(Some(5)).unwrap();
    b.reset(Some(5)).unwrap();
    for _ in 0..20 {
        a.step(&[5.0, -7.0, 1.0, -1.0, 100.0, -0.5]).unwrap();
        b.step(&[1.0, -1.0, 1.0, -1.0, 1.0, -0.5]).unwrap();
    }
    assert_eq!(a.obs(), b.obs());
}

#[test]
fn wrong_state_sizes_are_refused() {
    let mut env = reed_envs::make(TaskName::QuadrupedWalk, 0).unwrap();
    let mut s = env.physics_state();
    s.qvel.pop();
    let err = env.set_physics_state(&s).unwrap_err();
    assert_eq!(err.to_string(), "qvel has 21 values, quadruped-walk has 22");
}

#[test]
fn a_mujoco_warning_is_an_error_not_silence() {
    let mut env = reed_envs::make(TaskName::WalkerWalk, 0).unwrap();
    let s = env.physics_state();
    let bad = PhysicsState { qvel: vec![1e12; s.qvel.len()], ..s };
    env.set_physics_state(&bad).unwrap();
    match env.step(&[0.0; 6]) {
        Err(EnvError::Physics(PhysicsError::Warning(names, _))) => assert!(names.starts_with("mjWARN_BADQ"), "{names}"),
        other => panic!("expected a physics warning, got {other:?}"),
    }
    // The state is not trusted after that: the episode must start again.
    assert!(matches!(env.step(&[0.0; 6]), Err(EnvError::NeedsReset(_))));
}

#[test]
fn a_seed_gives_the_same_start_every_time() {
    for task in TaskName::ALL {
        let mut env = reed_envs::make(task, 0).unwrap();
        let first = env.reset(Some(11)).unwrap().to_vec();
        // (Meta-World picks each reset's start among a seed's 50 tasks: two in a row may
        // coincide, five may not.)
        let next: Vec<Vec<f64>> = (0..5).map(|_| env.reset(None).unwrap().to_vec()).collect();
        assert!(next.iter().any(|n| *n != first), "{task}: consecutive resets continue the random stream");
        assert_eq!(env.reset(Some(11)).unwrap(), first.as_slice());
    }
}
