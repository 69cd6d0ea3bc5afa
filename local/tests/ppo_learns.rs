//! PPO learns: on reed's point-mass-reach (seconds per run), every seed's final evaluation
//! beats a random policy by a wide margin, and each round's update saw exactly its rollout.
//! Timings are not asserted; returns are.

use reed_common::config::RunConfig;

/// Random actions score ≈ 15 per 100-step episode (`reed-actor random`); reaching the origin
/// and staying there scores ≈ 90.
const THRESHOLD: f64 = 75.0;

#[test]
fn ppo_reaches_the_target_on_three_seeds() {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/configs/point-mass-ppo.toml")).unwrap();
    let base = RunConfig::from_toml(&text).unwrap();
    let dir = std::env::temp_dir().join(format!("reed-ppo-learns-{}", std::process::id()));
    let mut finals = Vec::new();
    for seed in 0..3 {
        let cfg = RunConfig { seed, name: format!("pm-ppo-{seed}"), ..base.clone() };
        let s = reed_local::train(&cfg, &dir.join(&cfg.name), false).unwrap();
        assert_eq!(s.steps, 20_000);
        finals.push(s.evals.last().unwrap().1);
        let metrics = std::fs::read_to_string(dir.join(&cfg.name).join("metrics.jsonl")).unwrap();
        let updates: Vec<serde_json::Value> = metrics
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .filter(|v: &serde_json::Value| v["kind"] == "ppo_update")
            .collect();
        // 8 envs × 100 steps a round: 25 rounds, each update on its 800 steps of 8 streams.
        assert_eq!(updates.len(), 25);
        for u in &updates {
            assert_eq!((u["samples"].as_u64(), u["streams"].as_u64()), (Some(800), Some(8)), "{u}");
            assert_eq!(u["reward"], "true");
            assert!(u["approx_kl"].as_f64().unwrap().is_finite());
        }
        // The value function learns the returns it is trained on.
        assert!(updates.last().unwrap()["explained_variance"].as_f64().unwrap() > 0.5);
    }
    std::fs::remove_dir_all(&dir).ok();
    eprintln!("point-mass-reach PPO final eval returns: {finals:?}");
    assert!(finals.iter().all(|&r| r >= THRESHOLD), "final returns {finals:?}, threshold {THRESHOLD}");
}
