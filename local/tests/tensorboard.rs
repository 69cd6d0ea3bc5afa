//! A tiny run's TensorBoard events read back by TensorBoard's own reader (the `tensorboard`
//! package in `third_party/tb-venv`, made by `deploy/setup.sh --tensorboard`): every number
//! of `metrics.jsonl` is a scalar, at its step, with its value; SAC's `update/*` means are
//! there beside them, one per `train_episode` line; the resolved config is the text plugin's
//! `config` and the HParams plugin's experiment (its own handlers, as its dashboard asks).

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
from tensorboard.backend.event_processing import plugin_event_multiplexer, data_provider
from tensorboard.plugins import base_plugin
from tensorboard.plugins.hparams import api_pb2, backend_context, get_experiment, metadata
from tensorboard.plugins.text import text_plugin
from tensorboard.util import tensor_util
from tensorboard import context
from google.protobuf import json_format
logdir = sys.argv[1]
acc = EventAccumulator(logdir, size_guidance={"scalars": 0, "tensors": 0})
acc.Reload()
out = {"scalars": {t: [[e.step, e.value] for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}}
# The text plugin's config: the tensor as written, and the HTML the plugin serves of it.
config = acc.Tensors("config")
out["text_steps"] = [e.step for e in config]
out["text_raw"] = tensor_util.make_ndarray(config[0].tensor_proto).item().decode()
mux = plugin_event_multiplexer.EventMultiplexer()
mux.AddRunsFromDirectory(logdir)
mux.Reload()
provider = data_provider.MultiplexerDataProvider(mux, logdir)
tb = base_plugin.TBContext(logdir=logdir, data_provider=provider, multiplexer=mux)
ctx = context.RequestContext()
out["text_html"] = text_plugin.TextPlugin(tb).text_impl(ctx, ".", "config", "", True)[0]["text"]
# The HParams plugin's experiment, as its dashboard's first request gets it, and the values.
exp = get_experiment.Handler(ctx, backend_context.Context(tb), "", api_pb2.GetExperimentRequest()).run()
out["hparam_types"] = {h.name: api_pb2.DataType.Name(h.type) for h in exp.hparam_infos}
out["metric_tags"] = sorted(m.name.tag for m in exp.metric_infos)
info = metadata.parse_session_start_info_plugin_data(acc.PluginTagToContent("hparams")[metadata.SESSION_START_INFO_TAG])
out["hparams"] = {k: json_format.MessageToDict(v) for k, v in info.hparams.items()}
print(json.dumps(out))
"#;
    let read = std::process::Command::new(&python).args(["-c", script]).arg(out.join("tb")).output().unwrap();
    assert!(read.status.success(), "{}", String::from_utf8_lossy(&read.stderr));
    let read: serde_json::Value = serde_json::from_slice(&read.stdout).unwrap();
    let got: std::collections::BTreeMap<String, Vec<(i64, f64)>> =
        serde_json::from_value(read["scalars"].clone()).unwrap();
    // Every tag of metrics.jsonl, and besides them only SAC's windowed means.
    let extra: Vec<&String> = got.keys().filter(|t| !want.contains_key(*t)).collect();
    assert!(want.keys().all(|t| got.contains_key(t)), "{:?} in {:?}", want.keys(), got.keys());
    assert!(extra.iter().all(|t| t.starts_with("update/")), "{extra:?}");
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

    // `update/*`: at train_episode lines only, each the mean over at most one update a step
    // since the line before (the first windows start with the updates, after the seed steps).
    let episodes: Vec<i64> = want["train_episode/episode_return"].iter().map(|p| p.0).collect();
    for tag in ["update/updates", "update/critic_loss", "update/alpha", "update/actor_loss"] {
        let points = got.get(tag).unwrap_or_else(|| panic!("{tag} in {extra:?}"));
        assert!(points.iter().all(|(s, v)| episodes.contains(s) && v.is_finite()), "{tag}: {points:?}");
    }
    let (mut whole, updates) = (0, &got["update/updates"]);
    for &(step, n) in updates {
        let at = episodes.iter().position(|&s| s == step).unwrap();
        let gap = (step - if at == 0 { 0 } else { episodes[at - 1] }) as f64;
        assert!(n >= 1.0 && n <= gap, "{n} updates in the {gap} steps to {step}");
        whole += (n == gap) as usize;
    }
    assert!(whole * 2 >= updates.len(), "most windows update every step: {updates:?}");
    assert!(updates.len() + 1 >= episodes.len() / 2, "a window for most episodes: {updates:?} of {episodes:?}");
    // The window's mean is not the line's last sample (nor a copy of it).
    let (mean, last) = (&got["update/critic_loss"], &want["train_episode/critic_loss"]);
    assert!(mean.iter().any(|(s, v)| last.iter().any(|(s2, v2)| s == s2 && (v - v2).abs() > 1e-6 * v2.abs())));

    // The resolved config: once, at step 0, a TOML code block the text plugin renders as code.
    assert_eq!(read["text_steps"], serde_json::json!([0]));
    let raw = read["text_raw"].as_str().unwrap();
    let toml = raw.strip_prefix("```toml\n").and_then(|t| t.strip_suffix("\n```")).unwrap_or_else(|| panic!("{raw}"));
    let resolved = reed_common::config::RunConfig::from_toml(toml).unwrap();
    assert_eq!((resolved.name.as_str(), resolved.task, resolved.seed), (cfg.name.as_str(), cfg.task, cfg.seed));
    let lr = resolved.sac.lr.expect("the resolved config has every SAC default filled in");
    let html = read["text_html"].as_str().unwrap();
    assert!(html.contains("<pre><code") && html.contains("lr = "), "{html}");
    // Its values as hyperparameters, typed, and the run's scalars as the experiment's metrics.
    let types = &read["hparam_types"];
    for (name, ty) in [("sac.lr", "FLOAT64"), ("seed", "FLOAT64"), ("task", "STRING"), ("pebble.teacher", "STRING")] {
        assert_eq!(types[name], format!("DATA_TYPE_{ty}"), "{name} in {types}");
    }
    // (protobuf's JSON of a `google.protobuf.Value` is the bare value)
    let hp = &read["hparams"];
    assert_eq!(hp["sac.lr"].as_f64(), Some(lr));
    assert_eq!(hp["seed"].as_f64(), Some(cfg.seed as f64));
    assert_eq!(hp["task"], cfg.task.as_str());
    assert_eq!(hp["pebble.teacher"], "oracle");
    let metrics = read["metric_tags"].as_array().unwrap();
    assert!(
        metrics.contains(&"eval/eval_return".into()) && metrics.contains(&"update/critic_loss".into()),
        "{metrics:?}"
    );
    eprintln!(
        "TensorBoard read {} scalars in {} tags: {:?}",
        got.values().map(Vec::len).sum::<usize>(),
        got.len(),
        got.keys().collect::<Vec<_>>()
    );
    std::fs::remove_dir_all(&out).ok();
}
