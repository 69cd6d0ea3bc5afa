//! A seed is a run. The report divides each seed's learned-reward run by the true-reward run
//! of the same seed (eq. 3), and a matrix is run over several sessions and commits, so the
//! same config and seed must give the same run step for step: every episode return,
//! evaluation, query, label, reward diagnostic and the final weights. And the seed-0
//! random-action stream is pinned, so a change that makes older runs incomparable with new
//! ones fails here instead of passing unnoticed into a results table.

use reed_common::config::RunConfig;
use reed_common::presets::Preset;
use serde_json::Value;

/// libtorch's random generator is one per process, seeded when a run begins: two runs in
/// one process at once draw from each other's stream. The tests here take turns.
static ONE_RUN_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn config(preset: &str, seed: u32) -> RunConfig {
    let cfg = preset.parse::<Preset>().unwrap().config();
    RunConfig { seed, name: format!("{}-s{seed}", cfg.name), ..cfg }
}

/// `metrics.jsonl` without what measures the machine rather than the run (wall times, rates,
/// the profile's seconds per phase).
fn metrics_without_timings(dir: &std::path::Path) -> Vec<Value> {
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    text.lines()
        .map(|l| {
            let mut v: Value = serde_json::from_str(l).unwrap();
            // (`phase_s`: the run's profile, seconds per phase, is a timing too.)
            v.as_object_mut()
                .unwrap()
                .retain(|k, _| !(k == "wall_s" || k == "steps_per_s" || k == "phase_s" || k.ends_with("_ms")));
            v
        })
        .collect()
}

fn episode_returns(metrics: &[Value]) -> Vec<f64> {
    metrics.iter().filter(|v| v["kind"] == "train_episode").map(|v| v["episode_return"].as_f64().unwrap()).collect()
}

#[test]
fn the_same_seed_gives_the_same_run_and_another_seed_another() {
    let _turn = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let root = std::env::temp_dir().join(format!("reed-seeded-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    // PEBBLE + contrastive REED on walker: SAC, state entropy, the SPR task, disagreement
    // sampling and the oracle all draw from the seed.
    let preset = "tiny/walker-walk/reed-contrastive/50/oracle";
    let cfg = config(preset, 3);
    let (a, b) = (root.join("a"), root.join("b"));
    let sa = reed_local::train(&cfg, &a, false).unwrap();
    let sb = reed_local::train(&cfg, &b, false).unwrap();
    assert_eq!(sa.labels, 50);
    assert_eq!(sa.evals, sb.evals, "evaluations");
    let (ma, mb) = (metrics_without_timings(&a), metrics_without_timings(&b));
    assert!(ma.iter().filter(|v| v["kind"] == "feedback_round").count() >= 2, "the run had feedback rounds");
    assert_eq!(ma.len(), mb.len());
    for (x, y) in ma.iter().zip(&mb) {
        assert_eq!(x, y, "metrics line");
    }
    let read = |d: &std::path::Path, f: &str| std::fs::read(d.join(f)).unwrap();
    assert_eq!(read(&a, "labels.log"), read(&b, "labels.log"), "the same pairs asked and labelled");
    assert!(read(&a, "actor.safetensors") == read(&b, "actor.safetensors"), "the same final policy, bit for bit");

    let c = root.join("c");
    reed_local::train(&config(preset, 4), &c, false).unwrap();
    let mc = metrics_without_timings(&c);
    assert_ne!(episode_returns(&ma)[0], episode_returns(&mc)[0], "seed 4's random-action episode is seed 3's");
    assert_ne!(read(&a, "labels.log"), read(&c, "labels.log"));
    std::fs::remove_dir_all(&root).ok();
}

/// The return of seed 0's first episode (uniform random actions from the seed's own stream,
/// on dm_control's seeded initial state). `runs/low_feedback` and `docs/results.md` were
/// made on exactly these streams. If this fails, seed s no longer means the run it meant:
/// older runs cannot be matched by seed with newer ones, and results must be regenerated
/// (or say so) before the numbers change here.
#[test]
fn seed_zero_random_action_episodes_are_pinned() {
    let _turn = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let root = std::env::temp_dir().join(format!("reed-seed-pin-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    for (task, want) in [("walker-walk", 30.04860271792859), ("cheetah-run", 3.4036940829100786)] {
        // Just the seed steps (the final evaluation of an untrained policy is cheap).
        let cfg = RunConfig { num_train_steps: 1000, ..config(&format!("quick/{task}/sac"), 0) };
        let dir = root.join(task);
        reed_local::train(&cfg, &dir, false).unwrap();
        let returns = episode_returns(&metrics_without_timings(&dir));
        assert_eq!(returns, [want], "{task}: seed 0's random-action episode");
    }
    std::fs::remove_dir_all(&root).ok();
}
