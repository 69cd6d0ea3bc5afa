//! The reward model as safetensors read by plain PyTorch (`examples/reward_model.py` with
//! the torch of `third_party/torch`): the module built from the file's metadata loads every
//! weight strictly and predicts what the learner's ensemble does, for both architectures.

use std::path::Path;

use rand::{Rng, SeedableRng};
use reed_learner::reward::{RewardArch, RewardConfig, RewardEnsemble};

#[test]
fn pytorch_loads_the_reward_model_and_predicts_the_same_rewards() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let python = root.join("third_party/torch/bin/python");
    assert!(python.exists(), "{} is missing: run deploy/setup.sh", python.display());
    let dir = std::env::temp_dir().join(format!("reed-reward-export-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    for (name, arch) in [("base", RewardArch::Base), ("saf", RewardArch::Saf { state_embed: 20, action_embed: 10 })] {
        tch::manual_seed(7);
        let ens = RewardEnsemble::new(RewardConfig::pebble(17, 6, arch), tch::Device::Cpu);
        let model = dir.join(format!("{name}.safetensors"));
        std::fs::write(&model, ens.to_safetensors()).unwrap();
        let n = 64;
        let obs: Vec<f32> = (0..n * 17).map(|_| rng.random_range(-3.0..3.0)).collect();
        let act: Vec<f32> = (0..n * 6).map(|_| rng.random_range(-1.0..1.0)).collect();
        let bytes = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let (o, a, out) = (dir.join("obs.f32"), dir.join("act.f32"), dir.join("pred.f32"));
        std::fs::write(&o, bytes(&obs)).unwrap();
        std::fs::write(&a, bytes(&act)).unwrap();
        let run = std::process::Command::new(&python)
            .arg(root.join("examples/reward_model.py"))
            .args([&model, &o, &a, &out])
            .output()
            .unwrap();
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        let theirs: Vec<f32> =
            std::fs::read(&out).unwrap().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
        let ours = ens.predict(&obs, &act);
        assert_eq!(theirs.len(), ours.len());
        let worst = ours.iter().zip(&theirs).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        eprintln!("{name}: {n} rows, largest difference {worst:e}");
        assert!(worst < 1e-5, "{name}: PyTorch and the learner differ by {worst}");
        assert!(ours.iter().any(|&r| r.abs() > 1e-3), "{name}: a network that predicts something");
    }
    std::fs::remove_dir_all(&dir).ok();
}
