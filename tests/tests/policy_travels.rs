//! A policy that travels: the `actor.safetensors` a real tiny run ends with (SAC, and PPO with
//! its observation normaliser) describes itself in its header, and outside reed gives the
//! actions reed's actors take — `examples/policy.py` in plain numpy, and the ONNX model
//! `reed-actor export --onnx` writes, on onnxruntime — to 1e-5 of `Policy::act` without noise,
//! on a few hundred observations: an episode's from `reed-actor rollout` and random ones far
//! outside it.
//!
//! Needs `third_party/onnx-venv` (numpy and onnxruntime from PyPI): `deploy/setup.sh --onnx`
//! (deploy/test.sh runs it).

use std::path::{Path, PathBuf};
use std::process::Command;

use rand::{Rng, SeedableRng};
use reed_common::policy::Policy;
use reed_tests::{bin, root, scratch};

fn python() -> PathBuf {
    let python = root().join("third_party/onnx-venv/bin/python");
    assert!(python.exists(), "{} is missing: run deploy/setup.sh --onnx (deploy/test.sh does)", python.display());
    python
}

/// Runs `program args`, asserts it succeeded, returns its stdout.
fn run_ok(program: &Path, args: &[&str]) -> String {
    let out = Command::new(program).args(args).output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{} {args:?} failed:\n{stderr}", program.display());
    stdout.into_owned()
}

fn policy_py(args: &[&str]) -> String {
    let script = root().join("examples/policy.py");
    let mut all = vec![script.to_str().unwrap()];
    all.extend(args);
    run_ok(&python(), &all)
}

/// JSON lines of actions, one array per line.
fn parse_actions(stdout: &str, act_dim: usize) -> Vec<f32> {
    let rows: Vec<Vec<f32>> = stdout.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert!(rows.iter().all(|r| r.len() == act_dim), "every row has {act_dim} actions");
    rows.concat()
}

/// A `.npy` (version 1.0) of little-endian f32 rows.
fn write_npy(path: &Path, rows: usize, cols: usize, values: &[f32]) {
    let dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    // The magic, the version, the header length, then the header padded to 64 bytes with a newline.
    let pad = 64 - (10 + dict.len() + 1) % 64;
    let header = format!("{dict}{}\n", " ".repeat(pad));
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((header.len() as u16).to_le_bytes());
    out.extend(header.as_bytes());
    out.extend(values.iter().flat_map(|v| v.to_le_bytes()));
    std::fs::write(path, out).unwrap();
}

/// The f32 data of a `.npy` numpy wrote, checked to be `<f4` of `shape`.
fn read_npy(path: &Path, shape: (usize, usize)) -> Vec<f32> {
    let b = std::fs::read(path).unwrap();
    assert_eq!(&b[..6], b"\x93NUMPY");
    let (len, start) = match b[6] {
        1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10),
        _ => (u32::from_le_bytes(b[8..12].try_into().unwrap()) as usize, 12),
    };
    let header = String::from_utf8_lossy(&b[start..start + len]);
    assert!(header.contains("'<f4'") && header.contains(&format!("({}, {})", shape.0, shape.1)), "{header}");
    b[start + len..].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "as many actions");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Observations of walker-walk, as JSON lines and their values: one episode's lines from
/// `reed-actor rollout` (random actions; objects with "obs") as it prints them, then random
/// rows as arrays, some far out of range (PPO's normaliser clips them to ±10).
fn observations() -> (String, Vec<f32>, usize) {
    let mut text = run_ok(&bin("reed-actor"), &["rollout", "--task", "walker-walk", "--seed", "3", "--steps", "300"]);
    let mut obs: Vec<f32> = Vec::new();
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        obs.extend(v["obs"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32));
    }
    let od = 24;
    assert_eq!(obs.len(), 301 * od, "the reset's and 300 steps' observations");
    let mut rng = rand::rngs::StdRng::seed_from_u64(36);
    for i in 0..200 {
        let scale = if i % 4 == 0 { 60.0 } else { 3.0 };
        let row: Vec<f32> = (0..od).map(|_| rng.random_range(-scale..scale)).collect();
        text += &(serde_json::to_string(&row).unwrap() + "\n");
        obs.extend(row);
    }
    (text, obs, od)
}

#[test]
fn a_trained_policy_acts_the_same_in_numpy_and_onnxruntime() {
    python(); // fail first, and clearly, where the venv is missing
    let dir = scratch("policy_travels");
    let (text, obs, od) = observations();
    let n = obs.len() / od;
    let obs_jsonl = dir.join("obs.jsonl");
    std::fs::write(&obs_jsonl, text).unwrap();
    let obs_npy = dir.join("obs.npy");
    write_npy(&obs_npy, n, od, &obs);
    let mut figures = Vec::new();
    for (preset, name, arch) in
        [("tiny/walker-walk/sac", "sac", "sac_tanh_gaussian_mlp"), ("tiny/walker-walk/ppo", "ppo", "ppo_gaussian_mlp")]
    {
        let run = reed_tests::train(&dir, preset, name);
        let bytes = std::fs::read(run.join("actor.safetensors")).unwrap();
        let policy = Policy::from_safetensors(&bytes).unwrap();
        let ad = policy.act_dim();
        assert_eq!((policy.obs_dim(), ad), (od, 6));

        // The header says what the weights are.
        let meta = policy.metadata();
        let at = |k: &str| meta.get(k).map_or("", String::as_str);
        assert_eq!(at("format"), "reed actor");
        assert_eq!(at("format_version"), "1");
        assert_eq!(at("architecture"), arch);
        assert_eq!(at("task"), "walker-walk");
        assert_eq!((at("obs_dim"), at("act_dim")), ("24", "6"));
        assert!(!at("reed_version").is_empty() && !at("reed_commit").is_empty(), "{meta:?}");
        if name == "sac" {
            assert_eq!((at("activation"), at("action"), at("obs_norm")), ("relu", "tanh(mean)", "none"));
            assert!(at("log_std_bounds").contains(','), "{meta:?}");
        } else {
            assert_eq!((at("activation"), at("action")), ("tanh", "clip(mean, -1, 1)"));
            assert!(policy.obs_norm().is_some(), "the tiny PPO run normalises observations");
            assert_eq!((at("obs_norm_eps"), at("obs_norm_clip")), ("1e-8", "10"));
        }
        let printed = policy_py(&[run.to_str().unwrap()]);
        assert!(printed.contains(&format!("architecture = {arch}\n")), "{printed}");

        let mut ours = vec![0.0f32; n * ad];
        policy.act(&obs, None, &mut ours).unwrap();
        // Actions that vary with the observation, by far more than the tolerance (a tiny PPO
        // run's are small: its last layer starts at gain 0.01).
        let (lo, hi) = ours.iter().fold((f32::MAX, f32::MIN), |(lo, hi), &a| (lo.min(a), hi.max(a)));
        assert!(hi - lo > 1e-2, "{name}: actions from {lo} to {hi}, nearly constant");

        // numpy, from JSON lines and from a .npy.
        let numpy = parse_actions(&policy_py(&[run.to_str().unwrap(), "--obs", obs_jsonl.to_str().unwrap()]), ad);
        let numpy_diff = max_abs_diff(&ours, &numpy);
        let out_npy = dir.join(format!("{name}_actions.npy"));
        policy_py(&[run.to_str().unwrap(), "--obs", obs_npy.to_str().unwrap(), "--out", out_npy.to_str().unwrap()]);
        let numpy_npy_diff = max_abs_diff(&ours, &read_npy(&out_npy, (n, ad)));

        // As a module: `load(path).act(obs)`, for a batch and for one observation.
        let snippet = "import json, sys; import numpy as np; sys.path.insert(0, sys.argv[1]); import policy; \
                       p = policy.load(sys.argv[2]); obs = np.load(sys.argv[3]); \
                       print(json.dumps([p.act(obs[-1]).tolist(), p.act(obs)[-1].tolist()]))";
        let examples = root().join("examples");
        let module = run_ok(
            &python(),
            &["-c", snippet, examples.to_str().unwrap(), run.to_str().unwrap(), obs_npy.to_str().unwrap()],
        );
        let [single, batched]: [Vec<f32>; 2] = serde_json::from_str(&module).unwrap();
        let last = &ours[(n - 1) * ad..];
        assert!(max_abs_diff(last, &single) < 1e-5 && max_abs_diff(last, &batched) < 1e-5, "{module}");

        // ONNX, on onnxruntime.
        let model = dir.join(format!("{name}.onnx"));
        let said = run_ok(
            &bin("reed-actor"),
            &["export", "--policy", run.to_str().unwrap(), "--onnx", model.to_str().unwrap()],
        );
        assert!(said.contains(arch), "{said}");
        let onnx = parse_actions(&policy_py(&[model.to_str().unwrap(), "--obs", obs_jsonl.to_str().unwrap()]), ad);
        let onnx_diff = max_abs_diff(&ours, &onnx);
        let onnx_meta = policy_py(&[model.to_str().unwrap()]);
        assert!(onnx_meta.contains("task = walker-walk\n"), "the model carries the header: {onnx_meta}");

        let figure = format!(
            "{name}: {n} observations, max |Rust - numpy| {numpy_diff:.3e} (jsonl) {numpy_npy_diff:.3e} (npy), \
             max |Rust - onnxruntime| {onnx_diff:.3e}"
        );
        eprintln!("{figure}");
        for (what, d) in [("numpy", numpy_diff), ("numpy .npy", numpy_npy_diff), ("onnxruntime", onnx_diff)] {
            assert!(d < 1e-5, "{name}: {what} differs from Policy::act by {d}");
        }
        figures.push(figure);
    }

    // A wrong observation width is refused with a message, not answered.
    let bad = dir.join("bad.jsonl");
    std::fs::write(&bad, "[1, 2, 3]\n").unwrap();
    let out = Command::new(python())
        .arg(root().join("examples/policy.py"))
        .arg(dir.join("sac"))
        .args(["--obs", bad.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("takes [N, 24]"), "{stderr}");
    eprintln!("{}", figures.join("\n"));
    std::fs::remove_dir_all(&dir).ok();
}
