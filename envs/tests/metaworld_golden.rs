//! Replays rollouts generated from metaworld 3.1.1 itself on MuJoCo 3.17.0
//! (`scripts/make_metaworld_golden.py`): every observation, reward, success flag and the time
//! limit, for random actions on two seeds (two consecutive resets each) and a whole episode of
//! the bundled scripted policy.

use reed_envs::{Env, TaskName};
use serde::Deserialize;

/// The contract: metaworld's numbers to 1e-9 (what we reach is printed).
const TOL: f64 = 1e-9;

#[derive(Deserialize)]
struct Fixture {
    task: String,
    random: Vec<Seeded>,
    expert: Episode,
}

#[derive(Deserialize)]
struct Seeded {
    seed: u32,
    episodes: Vec<Episode>,
}

#[derive(Deserialize)]
struct Episode {
    #[serde(default)]
    seed: u32,
    reset_obs: Vec<f64>,
    actions: Vec<Vec<f64>>,
    obs: Vec<Vec<f64>>,
    rewards: Vec<f64>,
    success: Vec<bool>,
    truncated: Vec<bool>,
}

fn max_err(a: &[f64], b: &[f64], what: &str) -> f64 {
    assert_eq!(a.len(), b.len(), "{what}: length");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[derive(Default, Debug)]
struct Errors {
    obs: f64,
    reward: f64,
    steps: usize,
    success_steps: usize,
}

fn play(env: &mut dyn Env, ep: &Episode, first_obs: &[f64], ctx: &str, e: &mut Errors) {
    e.obs = e.obs.max(max_err(first_obs, &ep.reset_obs, &format!("{ctx} reset")));
    for (t, a) in ep.actions.iter().enumerate() {
        let s = env.step(a).unwrap_or_else(|err| panic!("{ctx} step {t}: {err}"));
        let oe = max_err(env.obs(), &ep.obs[t], ctx);
        let re = (s.reward - ep.rewards[t]).abs();
        assert!(oe <= TOL && re <= TOL, "{ctx} step {t}: obs error {oe:e}, reward error {re:e}");
        assert_eq!(s.success, Some(ep.success[t]), "{ctx} step {t}: success");
        assert_eq!(s.truncated, ep.truncated[t], "{ctx} step {t}: truncation");
        e.obs = e.obs.max(oe);
        e.reward = e.reward.max(re);
        e.steps += 1;
        e.success_steps += usize::from(ep.success[t]);
    }
}

fn replay(task: TaskName) -> Errors {
    let path = format!("{}/tests/golden/{}.json", env!("CARGO_MANIFEST_DIR"), task.as_str());
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let fx: Fixture = serde_json::from_str(&text).unwrap();
    assert_eq!(fx.task, task.as_str());
    let mut e = Errors::default();
    for s in &fx.random {
        let mut env = reed_envs::make(task, s.seed).unwrap();
        for (k, ep) in s.episodes.iter().enumerate() {
            // Consecutive resets: the task index comes from the same generator.
            let obs = env.reset(None).unwrap().to_vec();
            play(env.as_mut(), ep, &obs, &format!("{task} seed {} episode {k}", s.seed), &mut e);
        }
    }
    let mut env = reed_envs::make(task, 0).unwrap();
    let obs = env.reset(Some(fx.expert.seed)).unwrap().to_vec();
    play(env.as_mut(), &fx.expert, &obs, &format!("{task} expert"), &mut e);
    assert!(env.step(&[0.0; 4]).is_err(), "past the time limit the episode needs a reset");
    e
}

#[test]
fn button_press_matches_metaworld() {
    let e = replay(TaskName::ButtonPress);
    eprintln!("button-press: {e:?}");
    assert!(e.success_steps > 0, "the scripted policy's episode succeeds");
}

#[test]
fn sweep_into_matches_metaworld() {
    let e = replay(TaskName::SweepInto);
    eprintln!("sweep-into: {e:?}");
    assert!(e.success_steps > 0, "the scripted policy's episode succeeds");
}

#[test]
fn pcg64_matches_numpy() {
    // numpy: Generator(PCG64(0)).choice(50) → 42, 31, 25, 13, 15, 2; seed 1 → 23, 25, 37, 47, 1, 7.
    for (seed, want) in [(0u32, [42u32, 31, 25, 13, 15, 2]), (1, [23, 25, 37, 47, 1, 7])] {
        let mut g = reed_envs::Pcg64::new(seed);
        let got: Vec<u32> = (0..6).map(|_| g.integers_below(50)).collect();
        assert_eq!(got, want, "seed {seed}");
    }
}
