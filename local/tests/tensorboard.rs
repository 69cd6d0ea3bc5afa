//! A tiny run's TensorBoard events read back by TensorBoard's own reader (the `tensorboard`
//! package in `third_party/tb-venv`, made by `deploy/setup.sh --tensorboard`): every number
//! of `metrics.jsonl` is a scalar, at its step, with its value.

use std::path::Path;

use reed_common::presets::Preset;

#[test]
fn tensorboards_reader_loads_every_scalar_of_a_run_back() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let python = root.join("third_party/tb-venv/bin/python");
    assert!(
        python.exists(),
        "{} is missing: run deploy/setup.sh --tensorboard (deploy/test.sh does)",
        python.display()
    );
    let out = std::env::temp_dir().join(format!("reed-tb-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let cfg = "tiny/cheetah-run/reed-contrastive/50/oracle".parse::<Preset>().unwrap().config();
    reed_local::train(&cfg, &out, false).unwrap();

    // Every finite number of every metrics line with a kind and a step, as TensorBoard would show it.
    let mut want = std::collections::BTreeMap::<String, Vec<(i64, f64)>>::new();
    for line in std::fs::read_to_string(out.join("metrics.jsonl")).unwrap().lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let (Some(kind), Some(step)) = (v["kind"].as_str(), v["step"].as_i64()) else { continue };
        for (k, x) in v.as_object().unwrap() {
            if let Some(f) = x.as_f64().filter(|f| f.is_finite() && k != "step" && k != "kind") {
                want.entry(format!("{kind}/{k}")).or_default().push((step, f));
            }
        }
    }
    let script = r#"
import json, sys
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
acc = EventAccumulator(sys.argv[1], size_guidance={"scalars": 0})
acc.Reload()
print(json.dumps({t: [[e.step, e.value] for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}))
"#;
    let read = std::process::Command::new(&python).args(["-c", script]).arg(out.join("tb")).output().unwrap();
    assert!(read.status.success(), "{}", String::from_utf8_lossy(&read.stderr));
    let got: std::collections::BTreeMap<String, Vec<(i64, f64)>> = serde_json::from_slice(&read.stdout).unwrap();
    assert_eq!(got.keys().collect::<Vec<_>>(), want.keys().collect::<Vec<_>>(), "the same tags");
    for (tag, points) in &want {
        let read = &got[tag];
        assert_eq!(read.len(), points.len(), "{tag}");
        for ((s1, v1), (s2, v2)) in points.iter().zip(read) {
            assert_eq!(s1, s2, "{tag}");
            assert!((v1 - v2).abs() <= 1e-6 * v1.abs().max(1.0), "{tag} at {s1}: {v1} vs {v2}");
        }
    }
    for tag in ["train_episode/episode_return", "eval/eval_return", "train_episode/critic_loss", "train_episode/alpha"]
    {
        assert!(got.contains_key(tag), "{tag} in {:?}", got.keys());
    }
    eprintln!(
        "TensorBoard read {} scalars in {} tags: {:?}",
        got.values().map(Vec::len).sum::<usize>(),
        got.len(),
        got.keys().collect::<Vec<_>>()
    );
    std::fs::remove_dir_all(&out).ok();
}
