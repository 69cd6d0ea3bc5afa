//! Task files (`file:spec.toml`): the example reacher loads and steps as its spec says, and
//! every kind of mistake in a spec is refused with the spec's line and the names the model
//! does have.

use std::path::{Path, PathBuf};

use reed_envs::{Env, FileEnv, Kinematics, TaskInfo, TaskName};

fn example_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/tasks/reacher")
}

fn example() -> TaskName {
    format!("file:{}", example_dir().join("reacher.toml").display()).parse().unwrap()
}

/// The example's spec with `edit` applied, written beside a copy of its model; the task.
fn variant(tag: &str, edit: impl FnOnce(String) -> String) -> TaskName {
    let dir = std::env::temp_dir().join(format!("reed-task-file-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(example_dir().join("reacher.xml"), dir.join("reacher.xml")).unwrap();
    let spec = std::fs::read_to_string(example_dir().join("reacher.toml")).unwrap();
    std::fs::write(dir.join("spec.toml"), edit(spec)).unwrap();
    format!("file:{}", dir.join("spec.toml").display()).parse().unwrap()
}

/// The error a variant is refused with, as a person reads it.
fn refused(tag: &str, edit: impl FnOnce(String) -> String) -> String {
    match TaskInfo::of(variant(tag, edit)) {
        Ok(info) => panic!("{tag}: accepted as {info:?}"),
        Err(e) => e.to_string(),
    }
}

/// The 1-based line of the first line of the example's spec that starts with `prefix`.
fn line_of(prefix: &str) -> usize {
    let spec = std::fs::read_to_string(example_dir().join("reacher.toml")).unwrap();
    spec.lines().position(|l| l.starts_with(prefix)).unwrap() + 1
}

#[test]
fn the_example_reacher_is_what_its_spec_says() {
    let task = example();
    let info = TaskInfo::of(task).unwrap();
    // qpos of 2 hinges, a 3-vector sensor, qvel of 2 hinges; 2 motors; 2 hinges + 2 slides.
    assert_eq!((info.sizes.obs_dim, info.sizes.act_dim, info.sizes.nq, info.sizes.episode_len), (7, 2, 4, 200));
    assert_eq!(info.bounds.reward, (0.0, 1.0), "a product of tolerances");
    assert!(info.has_reward);
    assert!(info.instruction.starts_with("Which arm"), "{}", info.instruction);
    assert!(info.identity.starts_with("two-link-reacher@") && info.identity.len() == "two-link-reacher@".len() + 16);

    let mut env = FileEnv::load(task, 3).unwrap();
    let obs0 = env.reset(None).unwrap().to_vec();
    let s0 = env.physics_state();
    // The target's slides are randomised in range and never move (nothing pushes them).
    assert!(s0.qpos[2].abs() <= 0.15 && s0.qpos[3].abs() <= 0.15 && (s0.qpos[2], s0.qpos[3]) != (0.0, 0.0));
    let (mut total, mut steps) = (0.0, 0);
    loop {
        let st = env.step(&[1.0, -0.5]).unwrap();
        assert!((0.0..=1.0).contains(&st.reward));
        total += st.reward;
        steps += 1;
        if st.truncated {
            break;
        }
    }
    assert_eq!(steps, 200);
    let s1 = env.physics_state();
    assert_eq!((s1.qpos[2], s1.qpos[3]), (s0.qpos[2], s0.qpos[3]), "the target stays put");
    assert_ne!(s1.qpos[0], s0.qpos[0], "the arm moved");
    // The observation's pieces, in order: qpos of the joints, then the offset, then speeds.
    assert_eq!(&obs0[..2], &s0.qpos[..2]);
    assert_eq!(&env.obs()[5..7], &s1.qvel[..2]);
    // to_target is the fingertip in the target's frame: its norm is the reward's distance.
    let d = env.obs()[2..5].iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!(d > 0.0 && d < 0.5, "{d}");
    assert!(total > 0.0);

    // The same seed gives the same episode; another seed another start.
    let mut again = FileEnv::load(task, 3).unwrap();
    assert_eq!(again.reset(None).unwrap(), &obs0[..]);
    let mut other = FileEnv::load(task, 4).unwrap();
    assert_ne!(other.reset(None).unwrap(), &obs0[..]);

    // The page's scene: the spec's name, instruction and camera; the geoms of the model.
    let kin = Kinematics::new(task).unwrap();
    let scene = kin.scene();
    assert_eq!((scene.name.as_str(), scene.instruction.as_str()), ("two-link-reacher", info.instruction.as_str()));
    assert_eq!(scene.camera.fixed_target, Some([0.0; 3]));
    assert!((scene.fps - 50.0).abs() < 1e-9, "{}", scene.fps);
    let names: Vec<&str> = scene.geoms.iter().map(|g| g.name.as_str()).collect();
    for g in ["ground", "upper_arm", "forearm", "finger", "target"] {
        assert!(names.contains(&g), "{g} in {names:?}");
    }
}

#[test]
fn actions_in_minus_one_to_one_are_scaled_to_each_actuators_ctrlrange() {
    // Make the elbow's motor range [0, 2]: an action of -1 is no torque at all, so the elbow
    // stays where the reset put it (no gravity; damping only slows it).
    let task = variant("ctrlrange", |s| {
        s.replace("[reset]\nrandomize = [\"shoulder\", \"elbow\", \"target_x\", \"target_y\"]", "[reset]")
    });
    let dir = Path::new(task.file().unwrap().path()).parent().unwrap().to_path_buf();
    let xml = std::fs::read_to_string(dir.join("reacher.xml")).unwrap();
    let xml = xml.replace(
        r#"<motor name="elbow" joint="elbow" gear="0.05" ctrlrange="-1 1""#,
        r#"<motor name="elbow" joint="elbow" gear="0.05" ctrlrange="0 2""#,
    );
    std::fs::write(dir.join("reacher.xml"), xml).unwrap();
    let mut env = FileEnv::load(task, 0).unwrap();
    env.reset(None).unwrap();
    for _ in 0..20 {
        env.step(&[0.0, -1.0]).unwrap();
    }
    let s = env.physics_state();
    assert_eq!((s.qpos[0], s.qpos[1]), (0.0, 0.0), "action 0 on [-1, 1] and -1 on [0, 2] are both no torque");
    env.step(&[0.0, 1.0]).unwrap();
    assert!(env.physics_state().qvel[1] > 0.0, "+1 on [0, 2] is the full torque");
}

#[test]
fn each_kind_of_mistake_is_refused_with_its_line_and_what_the_model_has() {
    let spec_line = |e: &str| e.split(':').nth(1).and_then(|l| l.parse::<usize>().ok());
    // A name the model lacks: the line, and the joints it has.
    let e = refused("joint", |s| s.replace(r#"qpos = ["shoulder", "elbow"]"#, r#"qpos = ["shoulder", "knee"]"#));
    assert!(e.contains("no joint named 'knee'") && e.contains("'shoulder', 'elbow', 'target_x', 'target_y'"), "{e}");
    assert_eq!(spec_line(&e), Some(line_of("qpos = ")), "{e}");
    let e = refused("sensor", |s| s.replace(r#"sensor = ["to_target"]"#, r#"sensor = ["touch"]"#));
    assert!(e.contains("no sensor named 'touch'") && e.contains("'to_target'"), "{e}");
    let e =
        refused("site", |s| s.replace(r#"distance = ["fingertip", "target"]"#, r#"distance = ["fingertip", "goal"]"#));
    assert!(e.contains("no site or body named 'goal'") && e.contains("'fingertip'"), "{e}");
    assert_eq!(spec_line(&e), Some(line_of("distance = [")), "{e}");
    let e = refused("keyframe", |s| s.replace("[reset]\n", "[reset]\nkeyframe = \"home\"\n"));
    assert!(e.contains("no keyframe named 'home'") && e.contains("none"), "{e}");
    // A bad range, a NaN, a negative margin, a bad sigmoid parameter.
    let e = refused("bounds", |s| s.replace("bounds = [0.0, 0.02]", "bounds = [0.02, 0.0]"));
    assert!(e.contains("bounds [0.02, 0]") && e.contains("lower ≤ upper"), "{e}");
    assert_eq!(spec_line(&e), Some(line_of("bounds = ")), "{e}");
    let e = refused("nan", |s| s.replace("margin = 0.2", "margin = nan"));
    assert!(e.contains("margin is NaN, not a finite number"), "{e}");
    let e = refused("margin", |s| s.replace("margin = 0.2", "margin = -1.0"));
    assert!(e.contains("margin is -1: it is at least 0"), "{e}");
    let e = refused("vam", |s| s.replace("sigmoid = \"gaussian\"", "sigmoid = \"gaussian\"\nvalue_at_margin = 1.5"));
    assert!(e.contains("value_at_margin is 1.5"), "{e}");
    let e = refused("sigmoid", |s| s.replace("sigmoid = \"gaussian\"", "sigmoid = \"logistic\""));
    assert!(e.contains("unknown sigmoid 'logistic'") && e.contains("tanh_squared"), "{e}");
    let e = refused("episode", |s| s.replace("episode_len = 200", "episode_len = 0"));
    assert!(e.contains("episode_len is 0"), "{e}");
    assert_eq!(spec_line(&e), Some(line_of("episode_len")), "{e}");
    let e = refused("camera", |s| s.replace("distance = 0.7", "distance = -0.7"));
    assert!(e.contains("camera distance is -0.7"), "{e}");
    // A vector sensor read as one number; a weight in a product; a piece naming two things.
    let e = refused("vector", |s| s.replace(r#"distance = ["fingertip", "target"]"#, r#"sensor = "to_target""#));
    assert!(e.contains("sensor 'to_target' has 3 values: give index = i, or norm = true"), "{e}");
    let e = refused("weight", |s| s.replace("margin = 0.2", "margin = 0.2\nweight = 2.0"));
    assert!(e.contains("a weight needs combine = \"sum\""), "{e}");
    let e =
        refused("two", |s| s.replace(r#"sensor = ["to_target"]"#, "sensor = [\"to_target\"]\nsite_pos = [\"target\"]"));
    assert!(e.contains("exactly one of qpos, qvel, sensor, body_pos, site_pos (this one names 2)"), "{e}");
    // TOML the spec does not know, or lacks: toml's own message, with the line.
    let e = refused("unknown-key", |s| s.replace("substeps = 2", "substeps = 2\nframe_skip = 2"));
    assert!(e.contains("unknown field `frame_skip`"), "{e}");
    assert!(spec_line(&e).is_some(), "{e}");
    let e = refused("missing", |s| s.replace("instruction = ", "# instruction = "));
    assert!(e.contains("missing field `instruction`"), "{e}");
    let e = refused("model-file", |s| s.replace("model = \"reacher.xml\"", "model = \"arm.xml\""));
    assert!(e.contains("model: cannot read") && e.contains("arm.xml"), "{e}");
    assert_eq!(spec_line(&e), Some(line_of("model = ")), "{e}");
    // A model whose actuator has no ctrlrange (there is nothing to scale actions to).
    let task = variant("no-ctrlrange", |s| s);
    let dir = Path::new(task.file().unwrap().path()).parent().unwrap().to_path_buf();
    let xml = std::fs::read_to_string(dir.join("reacher.xml")).unwrap();
    std::fs::write(
        dir.join("reacher.xml"),
        xml.replace(
            r#" ctrlrange="-1 1" ctrllimited="true"/>
    <motor name="elbow""#,
            r#"/>
    <motor name="elbow""#,
        ),
    )
    .unwrap();
    let e = TaskInfo::of(task).unwrap_err().to_string();
    assert!(e.contains("actuator 'shoulder' has no ctrlrange"), "{e}");
}

#[test]
fn a_task_without_a_reward_is_for_people_and_says_so() {
    let task = variant("no-reward", |s| s[..s.find("# For scripted teachers").unwrap()].to_string());
    let info = TaskInfo::of(task).unwrap();
    assert!(!info.has_reward);
    let mut env = FileEnv::load(task, 0).unwrap();
    env.reset(None).unwrap();
    assert_eq!(env.step(&[0.3, 0.3]).unwrap().reward, 0.0);
    // Sums: the range is the weights' (for the learner's bounds on rewards).
    let task = variant("sum", |s| {
        s.replace("combine = \"product\"", "combine = \"sum\"").replace("margin = 0.2", "margin = 0.2\nweight = 2.5")
            + "[[reward.terms]]\nqvel = \"elbow\"\nbounds = [0.0, 0.0]\nmargin = 1.0\nweight = -0.5\n"
    });
    assert_eq!(TaskInfo::of(task).unwrap().bounds.reward, (-0.5, 2.5));
}

#[test]
fn an_external_task_declares_its_sizes_and_reed_actor_will_not_step_it() {
    let dir = std::env::temp_dir().join(format!("reed-task-file-{}-external", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let spec = "name = \"pendulum\"\ninstruction = \"Which pendulum swings up and stays up?\"\nepisode_len = 200\n\n\
                [external]\nenv = \"Pendulum-v1\"\nobs_dim = 3\nact_dim = 1\nreward = [-16.3, 0.0]\n";
    std::fs::write(dir.join("pendulum.toml"), spec).unwrap();
    let task: TaskName = format!("file:{}", dir.join("pendulum.toml").display()).parse().unwrap();
    let info = TaskInfo::of(task).unwrap();
    assert_eq!((info.sizes.obs_dim, info.sizes.act_dim, info.sizes.nq, info.sizes.episode_len), (3, 1, 0, 200));
    assert_eq!(info.bounds.reward, (-16.3, 0.0));
    assert!(info.has_reward && !info.renderable);
    assert_eq!(info.external.as_deref(), Some("Pendulum-v1"));
    // The identity is the name and the spec's sha256 (no model): what the outside actor joins with.
    assert!(info.identity.starts_with("pendulum@"), "{}", info.identity);
    let e = reed_envs::make(task, 0).err().expect("refused").to_string();
    assert!(e.contains("stepped by another program (Pendulum-v1") && e.contains("gym_actor.py"), "{e}");
    assert!(Kinematics::new(task).err().expect("nothing to draw").to_string().contains("no model to draw"));

    for (edit, want) in [
        ("[[observation]]\nqpos = [\"x\"]\n", "leave out [[observation]]"),
        ("[reward]\nterms = []\n", "leave out [reward]"),
    ] {
        std::fs::write(dir.join("bad.toml"), spec.replace("[external]", &format!("{edit}[external]"))).unwrap();
        let bad: TaskName = format!("file:{}", dir.join("bad.toml").display()).parse().unwrap();
        let e = TaskInfo::of(bad).unwrap_err().to_string();
        assert!(e.contains(want), "{e}");
    }
    std::fs::write(dir.join("bad.toml"), spec.replace("reward = [-16.3, 0.0]", "reward = [0.0, -16.3]")).unwrap();
    let bad: TaskName = format!("file:{}", dir.join("bad.toml").display()).parse().unwrap();
    assert!(TaskInfo::of(bad).unwrap_err().to_string().contains(":9: reward [0, -16.3]"));
}
