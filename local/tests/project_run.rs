//! `scripts/project_run.py` (docs/benchmarks.md's paper-scale projection) on a finished tiny
//! REED run: projected to its own length it gives back the run's own profile, phase by
//! phase; projected further, the updates grow with the steps, and what ends with the
//! unsupervised phase or the label budget does not.

use std::path::Path;
use std::process::Command;

use reed_common::presets::Preset;

fn project(run: &Path, steps: u64) -> String {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let o = Command::new("python3")
        .arg(root.join("scripts/project_run.py"))
        .arg(run)
        .arg(steps.to_string())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8(o.stdout).unwrap()
}

/// The table's `projected s` column by phase, in seconds.
fn projected(table: &str) -> std::collections::BTreeMap<String, f64> {
    table
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| phase"))
        .map(|l| {
            let c: Vec<&str> = l.trim_matches('|').split('|').map(str::trim).collect();
            (c[0].to_string(), c[6].split(" s").next().unwrap().parse::<f64>().unwrap())
        })
        .collect()
}

#[test]
fn a_run_projected_to_its_own_length_is_itself_and_further_grows_by_phase() {
    let out = std::env::temp_dir().join(format!("reed-project-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let cfg = "tiny/cheetah-run/reed-contrastive/50/oracle".parse::<Preset>().unwrap().config();
    let steps = cfg.num_train_steps;
    reed_local::train(&cfg, &out, false).unwrap();
    let own = project(&out, steps);
    let wall: f64 = own
        .lines()
        .find_map(|l| l.strip_prefix("projected wall: "))
        .and_then(|r| r.split(" s").next())
        .unwrap_or_else(|| panic!("{own}"))
        .parse()
        .unwrap();
    // The run's own profile: its phases' seconds, summed.
    let metrics = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
    let profile: serde_json::Value = metrics
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["kind"] == "profile")
        .unwrap();
    let measured: f64 = profile["phase_s"].as_object().unwrap().values().map(|v| v.as_f64().unwrap()).sum();
    assert!((wall - measured).abs() <= 0.2 + 0.01 * measured, "{wall} s projected, {measured} s measured:\n{own}");
    let (a, b) = (projected(&own), projected(&project(&out, 4 * steps)));
    assert!(a.contains_key("sac") && a.contains_key("spr"), "{own}");
    // Four times the steps: four times the updates; the unsupervised phase ends where it did,
    // and the label budget's rounds all fall in the tiny run's steps, so its SPR training and
    // reward training stay as they were.
    assert!(b["sac"] > 3.0 * a["sac"], "{a:?} {b:?}");
    for same in ["state_entropy", "spr", "reward_training"] {
        assert!((b[same] - a[same]).abs() < 0.15, "{same}: {a:?} {b:?}");
    }
    std::fs::remove_dir_all(&out).ok();
}
