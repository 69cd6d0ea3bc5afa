//! Replays rollouts generated from dm_control 1.0.50 itself (`scripts/make_dmc_golden.py`)
//! and compares every observation and reward.

use std::collections::BTreeMap;

use reed_envs::{NumpyRandomState, PhysicsState, TaskName};
use serde::Deserialize;

/// The contract: dm_control's numbers to 1e-6. (What we reach is printed; see the README.)
const TOL: f64 = 1e-6;

#[derive(Deserialize)]
struct Fixture {
    task: String,
    model: BTreeMap<String, usize>,
    obs_dim: usize,
    action_low: Vec<f64>,
    action_high: Vec<f64>,
    rollouts: Vec<Rollout>,
}

#[derive(Deserialize)]
struct Rollout {
    kind: String,
    seed: u32,
    init: PhysicsState,
    obs0: Vec<f64>,
    #[serde(default)]
    actions: Vec<Vec<f64>>,
    #[serde(default)]
    obs: Vec<Vec<f64>>,
    #[serde(default)]
    rewards: Vec<f64>,
}

fn load(task: &str) -> Fixture {
    let path = format!("{}/tests/golden/{task}.json", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap()
}

fn max_err(a: &[f64], b: &[f64], what: &str) -> f64 {
    assert_eq!(a.len(), b.len(), "{what}: length");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[derive(Default, Debug)]
struct Errors {
    reset_state: f64,
    obs: f64,
    reward: f64,
    steps: usize,
}

fn replay(task: TaskName) -> Errors {
    let fx = load(task.as_str());
    assert_eq!(fx.task, task.as_str());
    let mut env = reed_envs::make(task, 0).unwrap();
    let spec = env.spec().clone();
    assert_eq!(spec.obs_dim, fx.obs_dim, "observation size");
    assert_eq!((spec.nq, spec.nv, spec.na), (fx.model["nq"], fx.model["nv"], fx.model["na"]));
    assert_eq!(spec.action_low, fx.action_low);
    assert_eq!(spec.action_high, fx.action_high);

    let mut e = Errors::default();
    for r in &fx.rollouts {
        let ctx = format!("{task} {} seed {}", r.kind, r.seed);
        let obs0 = match r.kind.as_str() {
            "reset" => env.reset(Some(r.seed)).unwrap().to_vec(),
            "next_reset" => env.reset(None).unwrap().to_vec(),
            "init" => env.set_physics_state(&r.init).unwrap().to_vec(),
            k => panic!("unknown rollout kind {k}"),
        };
        if r.kind != "init" {
            let s = env.physics_state();
            let err = max_err(&s.qpos, &r.init.qpos, &ctx).max(max_err(&s.qvel, &r.init.qvel, &ctx)).max(max_err(
                &s.act,
                &r.init.act,
                &ctx,
            ));
            assert!(err <= TOL, "{ctx}: initial physics state differs by {err:e}");
            e.reset_state = e.reset_state.max(err);
        }
        e.obs = e.obs.max(max_err(&obs0, &r.obs0, &ctx));
        for (t, a) in r.actions.iter().enumerate() {
            let step = env.step(a).unwrap();
            let obs_err = max_err(env.obs(), &r.obs[t], &ctx);
            let rew_err = (step.reward - r.rewards[t]).abs();
            assert!(obs_err <= TOL && rew_err <= TOL, "{ctx} step {t}: obs err {obs_err:e}, reward err {rew_err:e}");
            e.obs = e.obs.max(obs_err);
            e.reward = e.reward.max(rew_err);
            e.steps += 1;
        }
    }
    eprintln!(
        "golden parity {task}: {} steps, max |Δ| reset state {:.1e}, observation {:.1e}, reward {:.1e}",
        e.steps, e.reset_state, e.obs, e.reward
    );
    e
}

#[test]
fn walker_walk_matches_dm_control() {
    replay(TaskName::WalkerWalk);
}

#[test]
fn cheetah_run_matches_dm_control() {
    replay(TaskName::CheetahRun);
}

#[test]
fn quadruped_walk_matches_dm_control() {
    replay(TaskName::QuadrupedWalk);
}

#[test]
fn numpy_random_state_is_bit_exact() {
    #[derive(Deserialize)]
    struct Case {
        seed: u32,
        random_sample: Vec<f64>,
        randn: Vec<f64>,
        uniform: Vec<f64>,
        randn_after: Vec<f64>,
    }
    #[derive(Deserialize)]
    struct Rng {
        cases: Vec<Case>,
    }
    let path = format!("{}/tests/golden/numpy_rng.json", env!("CARGO_MANIFEST_DIR"));
    let fx: Rng = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    for c in fx.cases {
        let mut r = NumpyRandomState::new(c.seed);
        let got: Vec<f64> = (0..c.random_sample.len()).map(|_| r.random_sample()).collect();
        assert_eq!(got, c.random_sample, "seed {} random_sample", c.seed);
        let got: Vec<f64> = (0..c.randn.len()).map(|_| r.randn()).collect();
        assert_eq!(got, c.randn, "seed {} randn", c.seed);
        let got: Vec<f64> = (0..c.uniform.len()).map(|_| r.uniform(-2.0, 3.0)).collect();
        assert_eq!(got, c.uniform, "seed {} uniform", c.seed);
        let got: Vec<f64> = (0..c.randn_after.len()).map(|_| r.randn()).collect();
        assert_eq!(got, c.randn_after, "seed {} randn after uniform (cached gauss)", c.seed);
    }
}
