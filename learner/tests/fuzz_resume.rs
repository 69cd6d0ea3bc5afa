//! Fuzz targets of the learner's decoders: a checkpoint's `state.bin` as resume reads it (its
//! MANIFEST rewritten to match, so the decoder itself is reached, as a person who can write
//! the run directory could), and `labels.log` as resume reads the open query's labels back.
//! Either is read or refused with a reason, never a panic.

use reed_common::config::RunConfig;
use reed_common::fuzz::Fuzzer;
use reed_common::presets::Preset;
use reed_envs::TaskSizes;
use reed_learner::core::LearnerCore;
use reed_learner::replay::Transition;

const DIMS: TaskSizes = TaskSizes { obs_dim: 17, act_dim: 6, nq: 9, episode_len: 1000 };

fn config() -> RunConfig {
    "tiny/cheetah-run/reed-contrastive/50/oracle".parse::<Preset>().unwrap().config()
}

#[test]
fn a_checkpoint_state_of_any_bytes_resumes_or_is_refused_never_a_panic() {
    let out = std::env::temp_dir().join(format!("reed-fuzz-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let cfg = config();
    {
        let mut core = LearnerCore::new(&cfg, DIMS, &out).unwrap();
        let (obs, act, q) = (vec![0.1f32; 17], vec![0.2f32; 6], vec![0.0f32; 9]);
        for t in 0..300u32 {
            let tr = Transition {
                obs: &obs,
                action: &act,
                next_obs: &obs,
                true_reward: t as f32 * 0.01,
                terminal: false,
                episode_end: t % 100 == 99,
                qpos: &q,
                predicted_reward: None,
            };
            core.push(0, &tr).unwrap();
        }
        core.checkpoint(&out).unwrap();
    }
    let ckpt = out.join("checkpoint");
    let seed = std::fs::read(ckpt.join("state.bin")).unwrap();
    let mut f = Fuzzer::new("checkpoint state.bin", vec![seed]);
    let (mut resumed, mut refused) = (0, 0);
    while let Some(input) = f.next_input() {
        let hint = f.replay_hint();
        std::fs::write(ckpt.join("state.bin"), &input).unwrap();
        reed_learner::run_dir::write_manifest(&ckpt, &["models.pt", "state.bin"]).unwrap();
        let r =
            std::panic::catch_unwind(|| LearnerCore::resume(&cfg, DIMS, &out, Default::default()).map(|c| c.step()))
                .unwrap_or_else(|_| panic!("{hint}: resume panicked"));
        match r {
            Ok(_) => resumed += 1,
            Err(e) => {
                refused += 1;
                assert!(e.to_string().contains("state.bin"), "{hint}: a refusal names the file: {e}");
            }
        }
    }
    eprintln!("state.bin: {} inputs, {resumed} resumed, {refused} refused", f.runs);
    assert!(refused > 0);
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn a_label_log_of_any_bytes_gives_a_query_all_its_labels_or_none() {
    let line = |pair: usize, label: &str| {
        format!(r#"{{"query":3,"step":2000,"pair":{pair},"episodes":[0,1],"starts":[5,7],"label":"{label}"}}"#)
    };
    let seed: String =
        (0..5).map(|p| line(p, ["PreferFirst", "PreferSecond", "Equal", "Skip", "PreferFirst"][p]) + "\n").collect();
    let mut f = Fuzzer::new("labels.log", vec![seed.into_bytes()]).with_tokens(&[
        "\n",
        "\"query\":3",
        "\"pair\":",
        "4",
        "99999999999999999999",
        "-1",
        "\"Equal\"",
        "null",
        "{",
        "}",
    ]);
    let mut complete = 0;
    while let Some(input) = f.next_input() {
        let hint = f.replay_hint();
        let text = String::from_utf8_lossy(&input).into_owned();
        let r = std::panic::catch_unwind(|| reed_learner::pebble::logged_labels(&text, 3, 5))
            .unwrap_or_else(|_| panic!("{hint}: panicked"));
        if let Some((labels, _)) = r {
            assert_eq!(labels.len(), 5, "{hint}");
            complete += 1;
        }
    }
    eprintln!("labels.log: {} inputs, {complete} with all 5 labels", f.runs);
}
