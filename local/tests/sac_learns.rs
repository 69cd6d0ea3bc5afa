//! SAC learns: on reed's point-mass-reach (seconds per run), every seed's final evaluation
//! beats a random policy by a wide margin. Timings are not asserted; returns are.

use reed_common::config::RunConfig;

/// Random actions score ≈ 15 per 100-step episode on this task (`reed-actor random`); a
/// policy that reaches the origin and stays scores ≈ 90.
const THRESHOLD: f64 = 75.0;

#[test]
fn sac_reaches_the_target_on_three_seeds() {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/configs/point-mass-sac.toml")).unwrap();
    let base = RunConfig::from_toml(&text).unwrap();
    let dir = std::env::temp_dir().join(format!("reed-sac-learns-{}", std::process::id()));
    let mut finals = Vec::new();
    for seed in 0..3 {
        let cfg = RunConfig { seed, num_train_steps: 5000, name: format!("pm-{seed}"), ..base.clone() };
        let s = reed_local::train(&cfg, &dir.join(&cfg.name), false).unwrap();
        let (_, last) = *s.evals.last().unwrap();
        finals.push(last);
        // What the run leaves behind.
        let metrics = std::fs::read_to_string(dir.join(&cfg.name).join("metrics.jsonl")).unwrap();
        let episodes = metrics.lines().filter(|l| l.contains("\"train_episode\"")).count();
        assert_eq!(episodes, 50, "one line per 100-step episode");
        assert!(dir.join(&cfg.name).join("actor.safetensors").exists());
    }
    std::fs::remove_dir_all(&dir).ok();
    eprintln!("point-mass-reach final eval returns: {finals:?}");
    assert!(finals.iter().all(|&r| r >= THRESHOLD), "final returns {finals:?}, threshold {THRESHOLD}");
}

#[test]
fn a_learned_reward_needs_its_pebble_section() {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/configs/point-mass-sac.toml")).unwrap();
    let err = RunConfig::from_toml(&text.replace("reward = \"true\"", "reward = \"learned\"")).unwrap_err();
    assert!(err.to_string().contains("`pebble`"), "{err}");
}
