//! `reed-actor rollout` as a user runs it: a real process, files in, JSON lines out.

use std::process::Command;

use serde_json::Value;

fn golden(task: &str) -> Value {
    let path = format!("{}/../envs/tests/golden/{task}.json", env!("CARGO_MANIFEST_DIR"));
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn actor(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_reed-actor")).args(args).output().unwrap()
}

fn lines(out: &std::process::Output) -> Vec<Value> {
    assert!(out.status.success(), "reed-actor failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout.clone()).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

/// Given a dm_control trajectory's initial physics state and actions, `--init` reproduces it.
#[test]
fn init_reproduces_a_dm_control_trajectory() {
    let dir = std::env::temp_dir().join(format!("reed-rollout-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for task in ["walker-walk", "cheetah-run", "quadruped-walk"] {
        let fx = golden(task);
        let r = fx["rollouts"].as_array().unwrap().iter().find(|r| r["kind"] == "init").unwrap();
        let init = dir.join(format!("{task}-init.json"));
        let acts = dir.join(format!("{task}-actions.json"));
        std::fs::write(&init, r["init"].to_string()).unwrap();
        std::fs::write(&acts, r["actions"].to_string()).unwrap();
        let out = lines(&actor(&[
            "rollout",
            "--task",
            task,
            "--init",
            init.to_str().unwrap(),
            "--actions",
            acts.to_str().unwrap(),
        ]));
        let want_obs = r["obs"].as_array().unwrap();
        assert_eq!(out.len(), want_obs.len() + 1, "{task}: one line after reset, one per step");
        assert!(out[0].get("reward").is_none());
        let mut worst: f64 = 0.0;
        for (t, line) in out.iter().enumerate() {
            let want = if t == 0 { floats(&r["obs0"]) } else { floats(&want_obs[t - 1]) };
            let got = floats(&line["obs"]);
            assert_eq!(got.len(), want.len());
            worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(worst, f64::max);
            if t > 0 {
                let dr = (line["reward"].as_f64().unwrap() - r["rewards"][t - 1].as_f64().unwrap()).abs();
                worst = worst.max(dr);
            }
        }
        assert!(worst <= 1e-6, "{task}: max error {worst:e}");
        eprintln!("rollout --init {task}: {} steps, max |Δ| {worst:.1e}", want_obs.len());
    }
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn seed_reset_matches_dm_control_and_random_actions_run_an_episode() {
    let fx = golden("cheetah-run");
    let r = &fx["rollouts"][0];
    assert_eq!(r["seed"], 0);
    let out = lines(&actor(&["rollout", "--task", "cheetah-run", "--seed", "0", "--steps", "1005"]));
    assert_eq!(floats(&out[0]["obs"]), floats(&r["obs0"]));
    // 1000 steps, a reset line, 5 more steps.
    assert_eq!(out.len(), 1 + 1000 + 1 + 5);
    assert!(out[1001].get("reward").is_none());
}

#[test]
fn bad_input_fails_with_a_message_naming_it() {
    let out = actor(&["rollout", "--task", "walker-run", "--seed", "0"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown task 'walker-run'"));

    let dir = std::env::temp_dir().join(format!("reed-rollout-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let acts = dir.join("a.json");
    std::fs::write(&acts, "[[0,0,0]]").unwrap();
    let out = actor(&["rollout", "--task", "walker-walk", "--seed", "0", "--actions", acts.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("action 0 has 3 values, walker-walk takes 6"));

    let init = dir.join("i.json");
    std::fs::write(&init, r#"{"qpos":[0,0],"qvel":[]}"#).unwrap();
    let out = actor(&["rollout", "--task", "walker-walk", "--init", init.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("qpos has 2 values, walker-walk has 9"));

    let out = actor(&["rollout", "--task", "walker-walk"]);
    assert!(!out.status.success(), "--seed or --init is required");
    std::fs::remove_dir_all(dir).ok();
}
