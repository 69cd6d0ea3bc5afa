//! A tiny PEBBLE run's labelled pairs exported whole (`reed-learner export-prefs`) and read
//! back in Python with nothing of this project (torch and a 15-line safetensors reader,
//! `examples/reward_model.py`'s): every pair of the budget, in the label log's order, each
//! with both segments and who labelled it — and the oracle's labels agree with the exported
//! true rewards, so the segments are the ones that were judged.

use std::path::Path;

use reed_common::presets::Preset;

#[test]
fn every_labelled_pair_is_exported_whole_and_python_reads_it() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let python = root.join("third_party/torch/bin/python");
    let out = std::env::temp_dir().join(format!("reed-prefs-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let cfg = "tiny/cheetah-run/pebble/50/oracle".parse::<Preset>().unwrap().config();
    reed_local::train(&cfg, &out, false).unwrap();
    let file = out.join("prefs.safetensors");
    assert_eq!(reed_learner::pebble::prefs::export(&out, &file).unwrap(), 50);
    let script = r#"
import json, sys
sys.path.insert(0, sys.argv[1])
from reward_model import read_safetensors
t, meta = read_safetensors(sys.argv[2])
pairs = json.loads(meta["pairs"])
print(json.dumps({
    "shapes": {k: list(v.shape) for k, v in t.items()},
    "labels": t["labels"].tolist(),
    "returns": t["true_rewards"].sum(-1).tolist(),
    "keys": [[p["query"], p["pair"]] for p in pairs],
    "teachers": sorted({p["teacher"] for p in pairs}),
}))
"#;
    let read = std::process::Command::new(&python)
        .args(["-c", script])
        .arg(root.join("examples"))
        .arg(&file)
        .output()
        .unwrap();
    assert!(read.status.success(), "{}", String::from_utf8_lossy(&read.stderr));
    let v: serde_json::Value = serde_json::from_slice(&read.stdout).unwrap();
    let seg = cfg.pebble.as_ref().unwrap().segment as u64;
    assert_eq!(v["shapes"]["obs"], serde_json::json!([50, 2, seg, 17]));
    assert_eq!(v["shapes"]["actions"], serde_json::json!([50, 2, seg, 6]));
    assert_eq!(v["shapes"]["qpos"], serde_json::json!([50, 2, seg, 9]));
    assert_eq!(v["shapes"]["true_rewards"], serde_json::json!([50, 2, seg]));
    assert_eq!(v["teachers"], serde_json::json!(["oracle"]));
    // The label log's pairs, in its order, with its labels.
    let log: Vec<serde_json::Value> = std::fs::read_to_string(out.join("labels.log"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let keys: Vec<serde_json::Value> = log.iter().map(|l| serde_json::json!([l["query"], l["pair"]])).collect();
    assert_eq!(v["keys"], serde_json::Value::from(keys));
    let code = |l: &str| match l {
        "PreferFirst" => 0,
        "PreferSecond" => 1,
        "Equal" => 2,
        _ => 3,
    };
    let labels: Vec<u64> = log.iter().map(|l| code(l["label"].as_str().unwrap())).collect();
    assert_eq!(v["labels"], serde_json::Value::from(labels.clone()));
    // B-Pref's oracle prefers the segment of the larger true return.
    for (i, (&l, r)) in labels.iter().zip(v["returns"].as_array().unwrap()).enumerate() {
        let (a, b) = (r[0].as_f64().unwrap(), r[1].as_f64().unwrap());
        match l {
            0 => assert!(a >= b, "pair {i}: first preferred, returns {a} {b}"),
            1 => assert!(b > a, "pair {i}: second preferred, returns {a} {b}"),
            _ => {}
        }
    }
    // A second run starts its dataset from the first's pairs: its first round trains on
    // those (the skipped ones left out) and its own 10.
    let kept = labels.iter().filter(|&&l| l != 3).count();
    let second = std::env::temp_dir().join(format!("reed-prefs-import-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&second);
    let cfg2 = cfg.with_overrides(&[format!("pebble.initial_preferences={:?}", file.display().to_string())]).unwrap();
    reed_local::train(&cfg2, &second, false).unwrap();
    let rounds: Vec<serde_json::Value> = std::fs::read_to_string(second.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["kind"] == "feedback_round")
        .collect();
    let first = &rounds[0];
    assert_eq!(
        first["dataset"].as_u64().unwrap() as usize,
        kept + first["labelled"].as_u64().unwrap() as usize,
        "{first}"
    );
    assert_eq!(rounds.last().unwrap()["labels_total"], 50, "the run's own budget is unchanged");
    // A file of other segments (or sizes) is refused naming the key.
    let cfg3 = cfg2.with_overrides(&["pebble.segment=20".into()]).unwrap();
    let err = reed_local::train(&cfg3, &second.join("x"), false).map(|_| ()).expect_err("refused").to_string();
    assert!(err.contains("pebble.initial_preferences") && err.contains("20-step segments"), "{err}");
    std::fs::remove_dir_all(&out).ok();
    std::fs::remove_dir_all(&second).ok();
}
