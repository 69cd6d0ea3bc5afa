//! The PEBBLE schedule: rounds at the right steps, exactly `max_feedback` labels, every label
//! on disk, and relabelling that writes the ensemble mean.

use reed_common::config::RunConfig;
use reed_learner::pebble::{RunningMeanStd, relabel, state_entropy, teacher_margin};
use reed_learner::replay::{ReplayBuffer, Transition};
use reed_learner::reward::{RewardArch, RewardConfig, RewardEnsemble};
use tch::{Device, Tensor};

/// The lines of one kind (`query`: a round begins; `feedback_round`: its answer is applied).
fn lines_of(dir: &std::path::Path, kind: &str) -> Vec<serde_json::Value> {
    let metrics = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    metrics
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .filter(|v: &serde_json::Value| v["kind"] == kind)
        .collect()
}

fn preset() -> RunConfig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/configs/point-mass-pebble.toml");
    RunConfig::from_file(std::path::Path::new(path)).unwrap()
}

#[test]
fn rounds_come_at_the_schedule_and_spend_exactly_the_budget() {
    let cfg = preset();
    let dir = std::env::temp_dir().join(format!("reed-pebble-{}", std::process::id()));
    let s = reed_local::train(&cfg, &dir, false).unwrap();
    // Seed 500 + unsup 500 = 1000: first round; then every 500 steps until 25 labels (10 + 10 + 5).
    assert_eq!(s.round_steps, [1000, 1500, 2000]);
    assert_eq!(s.labels, 25);
    let log = std::fs::read_to_string(dir.join("labels.log")).unwrap();
    assert_eq!(log.lines().count(), 25, "one line per label, written before use");
    assert!(log.lines().all(|l| l.contains("\"label\":\"Prefer")), "the oracle never skips: {log}");
    let rounds = lines_of(&dir, "feedback_round");
    // In one process every answer is applied at the step its query went out.
    let steps = |v: &[serde_json::Value], k: &str| v.iter().map(|r| r[k].as_u64().unwrap()).collect::<Vec<_>>();
    assert_eq!(steps(&rounds, "step"), steps(&lines_of(&dir, "query"), "step"));
    assert_eq!(steps(&rounds, "step"), [1000, 1500, 2000]);
    assert_eq!(rounds.iter().map(|r| r["asked"].as_u64().unwrap()).collect::<Vec<_>>(), [10, 10, 5]);
    assert_eq!(rounds.last().unwrap()["labels_total"], 25);
    // The reward model's diagnostics, every round: accuracy on the round's labels before
    // training on them, predicted-vs-true correlation, and (from the second round on) how
    // far the update moved the predictions.
    for (i, r) in rounds.iter().enumerate() {
        // (None in the first round: the model is untrained then.)
        if i == 0 {
            assert!(r["heldout_accuracy"].is_null() && r["heldout_pairs"] == 0, "{r}");
        } else {
            let acc = r["heldout_accuracy"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&acc) && r["heldout_pairs"].as_u64() == r["asked"].as_u64(), "{r}");
        }
        let corr = r["reward_true_corr"].as_f64().unwrap();
        assert!((-1.0..=1.0).contains(&corr), "{r}");
        assert_eq!(r["reward_update_mean_sq"].is_null(), i == 0, "{r}");
        assert_eq!(r["reward_update_relative"].is_null(), i == 0, "{r}");
    }
    assert!(dir.join("reward_model.pt").exists(), "the learned reward is kept for reuse");
    reuse_trains_a_fresh_policy_on_the_frozen_model(&cfg, &dir);
    std::fs::remove_dir_all(dir).ok();
}

/// `reed-local reuse`'s config: the source's task and schedule, its reward model frozen.
fn reuse_trains_a_fresh_policy_on_the_frozen_model(src: &RunConfig, src_dir: &std::path::Path) {
    use reed_envs::TaskName;
    use reed_learner::core::{LearnerCore, load_reward_model};
    let cfg = src.reusing_reward_of(src_dir, 3, "reuse".into()).unwrap();
    assert!(cfg.pebble.is_none() && cfg.reward_model.as_deref() == Some(src_dir));
    let dims = TaskName::PointMassReach.sizes().expect("a built-in task");
    let dir = src_dir.join("reuse");
    let core = LearnerCore::new(&cfg, dims, &dir).unwrap();
    let model = load_reward_model(src_dir, TaskName::PointMassReach, dims, Device::Cpu).unwrap();
    let (obs, act) = (vec![0.3f32; dims.obs_dim], vec![-0.2f32; dims.act_dim]);
    assert_eq!(core.predicted_reward(&obs, &act), Some(model.predict(&obs, &act)[0]), "the frozen model's r̂");
    drop(core);
    // (The core above left its metrics there: a fresh run over them is refused, so clear them.)
    reed_learner::run_dir::clear_previous_run(&dir).unwrap();
    let s = reed_local::train(&RunConfig { num_train_steps: 1500, ..cfg.clone() }, &dir, false).unwrap();
    assert_eq!((s.labels, s.round_steps.len()), (0, 0), "no feedback");
    assert!(!dir.join("reward_model.pt").exists(), "nothing learned to save");
    // A true-reward run has no model to lend; a model run takes no feedback section.
    let sac = RunConfig { reward: reed_common::config::RewardSource::True, pebble: None, reed: None, ..src.clone() };
    assert!(sac.reusing_reward_of(src_dir, 0, "x".into()).unwrap_err().to_string().contains("no reward model"));
    let text = cfg.to_toml();
    assert!(
        RunConfig::from_toml(&text.replace("reward_model =", "# ")).unwrap_err().to_string().contains("reward_model")
    );
    let missing = RunConfig { reward_model: Some(dir.join("nowhere")), ..cfg };
    let err = LearnerCore::new(&missing, dims, &src_dir.join("reuse2")).err().unwrap().to_string();
    assert!(err.contains("reward_model") && err.contains("nowhere"), "{err}");
}

#[test]
fn reed_trains_before_every_round() {
    let mut text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/configs/point-mass-pebble.toml"))
            .unwrap();
    text = text.replace("teacher = \"oracle\"", "teacher = \"oracle\"\nreward_net = \"saf\"\nembed = [8, 4]");
    text += "\n[reed]\nobjective = \"contrastive\"\nmax_steps_per_update = 30\n";
    let cfg = RunConfig::from_toml(&text).unwrap();
    let dir = std::env::temp_dir().join(format!("reed-pebble-reed-{}", std::process::id()));
    let s = reed_local::train(&cfg, &dir, false).unwrap();
    assert_eq!((s.labels, s.round_steps.len()), (25, 3));
    let rounds = lines_of(&dir, "query");
    assert_eq!(rounds.len(), 3);
    assert!(rounds.iter().all(|r| r["reed_steps"] == 30), "the budget caps each REED update: {rounds:?}");
    std::fs::remove_dir_all(dir).ok();

    let bad = RunConfig::from_toml(&text.replace("reward_net = \"saf\"", "reward_net = \"base\"")).unwrap_err();
    assert!(bad.to_string().contains("`reed`"), "{bad}");
}

#[test]
fn relabelling_writes_the_ensemble_mean_for_every_stored_transition() {
    tch::set_num_threads(1);
    let mut buf = ReplayBuffer::new(50, 3, 2, 1);
    for t in 0..70 {
        let o = [t as f32 * 0.1, (t as f32).sin(), 1.0];
        buf.push(&Transition {
            obs: &o,
            action: &[0.2, -0.4],
            next_obs: &o,
            true_reward: 9.0,
            terminal: false,
            episode_end: t % 10 == 9,
            qpos: &[0.0],
            predicted_reward: None,
        })
        .unwrap();
    }
    let ens =
        RewardEnsemble::new(RewardConfig { hidden: 16, ..RewardConfig::pebble(3, 2, RewardArch::Base) }, Device::Cpu);
    relabel(&mut buf, &ens);
    for k in 0..buf.len() {
        let (o, a, _, pred, truth, _) = buf.row(k);
        assert_eq!(truth, 9.0);
        // Batched and single-row products round differently in the last bits.
        assert!((pred - ens.predict(o, a)[0]).abs() < 1e-6, "row {k}");
    }
}

#[test]
fn state_entropy_is_the_distance_to_the_kth_neighbour() {
    // Points on a line at 0, 1, 2, ..., 9: the 2nd neighbour of 0 (itself excluded) is 2.
    let all = Tensor::from_slice(&(0..10).map(|i| i as f32).collect::<Vec<_>>()).view([10, 1]);
    let q = Tensor::from_slice(&[0.0f32, 5.0]).view([2, 1]);
    let e: Vec<f32> = Vec::try_from(state_entropy(&q, &all, 2, reed_common::config::Engine::Auto).view([-1])).unwrap();
    assert_eq!(e, [2.0, 1.0]);

    let mut rms = RunningMeanStd::default();
    rms.update(&[1.0, 2.0, 3.0]);
    rms.update(&[4.0, 5.0]);
    // Matches the mean and population variance of all five (to the 1e-4 prior count).
    assert!((rms.mean - 3.0).abs() < 1e-3 && (rms.var - 2.0).abs() < 1e-3, "{rms:?}");
    assert_eq!(teacher_margin(&[100.0, 300.0], 50, 1000), 10.0);
}

#[test]
fn a_label_log_that_cannot_be_written_stops_the_run_loudly() {
    // /dev/full takes the open but fails every write (ENOSPC): a full disk under labels.log.
    // The labels must not be used without being on disk, nor the round dropped quietly: the
    // run ends with the reason.
    if !std::path::Path::new("/dev/full").exists() {
        eprintln!("no /dev/full here: skipped");
        return;
    }
    let cfg = "tiny/cheetah-run/pebble/50/oracle".parse::<reed_common::presets::Preset>().unwrap().config();
    let dir = std::env::temp_dir().join(format!("reed-full-disk-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::os::unix::fs::symlink("/dev/full", dir.join("labels.log")).unwrap();
    let err = reed_local::train(&cfg, &dir, false).expect_err("the run fails").to_string();
    assert!(err.contains("label log"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
