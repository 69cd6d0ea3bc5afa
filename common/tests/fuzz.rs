//! Fuzz targets of `reed-common`'s decoders (each on `REED_FUZZ_S`, see `reed_common::fuzz`):
//! every wire message, the run config and the label log's torn-tail cut. A target fails if a
//! decoder panics, or accepts an input that does not survive its own round trip.

use reed_common::fuzz::Fuzzer;
use reed_common::wire::{self, Message};
use reed_common::{Label, config::RunConfig, presets::Preset};

fn segment(n: usize, nq: usize) -> wire::QuerySegment {
    wire::QuerySegment { rewards: (0..n).map(|i| i as f32 * 0.1).collect(), qpos: vec![0.5; n * nq] }
}

/// Decodes every mutation of `seeds` as `M`: no panic, and what decodes re-encodes to a
/// message that decodes the same.
fn wire_target<M: Message + PartialEq + std::fmt::Debug>(name: &str, seeds: &[M]) -> (u64, u64) {
    let mut f = Fuzzer::new(name, seeds.iter().map(wire::encode).collect());
    let mut accepted = 0;
    while let Some(input) = f.next_input() {
        let hint = f.replay_hint();
        let decoded =
            std::panic::catch_unwind(|| wire::decode::<M>(&input)).unwrap_or_else(|_| panic!("{hint}: panicked"));
        if let Ok(m) = decoded {
            accepted += 1;
            assert_eq!(wire::decode::<M>(&wire::encode(&m)).as_ref(), Ok(&m), "{hint}: no round trip");
        }
    }
    (f.runs, accepted)
}

#[test]
fn every_wire_message_decoder_refuses_or_round_trips_what_it_is_given() {
    let batch = wire::TransitionBatch {
        actor: "a0".into(),
        incarnation: 7,
        seq: 3,
        env: 1,
        policy_version: 2,
        obs_dim: 3,
        act_dim: 2,
        qpos_dim: 2,
        obs: vec![0.1; 6],
        action: vec![0.5, -0.5, 1.0, -1.0],
        sample: vec![],
        next_obs: vec![0.2; 6],
        reward: vec![1.0, 2.0],
        terminal: vec![false, false],
        episode_end: vec![false, true],
        qpos: vec![0.0; 4],
    };
    let policy = wire::PolicyUpdate { version: 5, step: 1000, weights: (0..200).map(|i| i as u8).collect() };
    let query = wire::TeacherQuery {
        id: 2,
        task: "walker-walk".into(),
        round: 1,
        margin: 3.5,
        qpos_dim: 2,
        asked_before: 10,
        budget: 50,
        pairs: vec![(segment(5, 2), segment(5, 2)); 3],
    };
    let mut report = Vec::new();
    report.push((
        "TransitionBatch",
        wire_target("TransitionBatch", &[batch.clone(), wire::TransitionBatch { sample: vec![0.3; 4], ..batch }]),
    ));
    report.push((
        "Join",
        wire_target(
            "Join",
            &[wire::Join {
                actor: "a0".into(),
                incarnation: 1,
                task: "cheetah-run".into(),
                obs_dim: 17,
                act_dim: 6,
                qpos_dim: 9,
                envs: 2,
                window: 200,
                sent: 100,
                next_seq: 2,
            }],
        ),
    ));
    report.push((
        "Pace",
        wire_target(
            "Pace",
            &[wire::Pace {
                actor: "a0".into(),
                incarnation: 1,
                granted: 300,
                policy_version: 0,
                finished: false,
                refused: Some("why".into()),
            }],
        ),
    ));
    report.push(("PolicyUpdate", wire_target("PolicyUpdate", std::slice::from_ref(&policy))));
    report.push((
        "EvalRequest",
        wire_target(
            "EvalRequest",
            &[wire::EvalRequest { id: 1, actor: "a0".into(), step: 1000, episodes: 10, policy }],
        ),
    ));
    report.push((
        "EvalResult",
        wire_target(
            "EvalResult",
            &[wire::EvalResult {
                id: 1,
                actor: "a0".into(),
                step: 1000,
                policy_version: 5,
                returns: vec![1.0, 2.0],
                successes: vec![true, false],
            }],
        ),
    ));
    report.push(("TeacherQuery", wire_target("TeacherQuery", &[query])));
    report.push((
        "TeacherAnswer",
        wire_target(
            "TeacherAnswer",
            &[wire::TeacherAnswer {
                id: 2,
                teacher: "t".into(),
                labels: vec![Label::PreferFirst, Label::Equal, Label::Skip],
            }],
        ),
    ));
    for (name, (runs, accepted)) in report {
        eprintln!("{name}: {runs} inputs, {accepted} decoded");
        assert!(runs > 0);
    }
}

#[test]
fn the_config_parser_refuses_or_round_trips_what_it_is_given() {
    // Presets of every kind (SAC, PEBBLE, REED, PPO ones), as TOML.
    let all = Preset::all();
    let seeds: Vec<Vec<u8>> = all.iter().step_by(all.len() / 7).map(|p| p.config().to_toml().into_bytes()).collect();
    assert!(seeds.len() >= 7);
    let tokens = [
        "=", "\n", "[sac]", "[pebble]", "[reed]", "nan", "inf", "-1", "1e300", "0", "\"", "[", "]", "{", "}", ",",
        "\"x\"",
    ];
    let mut f = Fuzzer::new("RunConfig", seeds).with_tokens(&tokens);
    let mut accepted = 0;
    while let Some(input) = f.next_input() {
        let hint = f.replay_hint();
        let text = String::from_utf8_lossy(&input).into_owned();
        let parsed =
            std::panic::catch_unwind(|| RunConfig::from_toml(&text)).unwrap_or_else(|_| panic!("{hint}: panicked"));
        if let Ok(c) = parsed {
            accepted += 1;
            assert_eq!(RunConfig::from_toml(&c.to_toml()).as_ref().ok(), Some(&c), "{hint}: no round trip");
        }
    }
    eprintln!("RunConfig: {} inputs, {accepted} accepted", f.runs);
}

#[test]
fn a_label_log_of_any_bytes_is_cut_back_to_whole_lines() {
    let dir = std::env::temp_dir().join(format!("reed-fuzz-label-log-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("labels.log");
    let line = br#"{"query":0,"step":2000,"pair":0,"episodes":[0,0],"starts":[530,716],"label":"PreferSecond"}"#;
    let seed: Vec<u8> = (0..4).flat_map(|_| line.iter().copied().chain([b'\n'])).collect();
    let mut f = Fuzzer::new("label log tail", vec![seed]);
    while let Some(input) = f.next_input() {
        std::fs::write(&path, &input).unwrap();
        let kept =
            reed_common::label_log::cut_torn_tail(&path, &input).unwrap_or_else(|e| panic!("{}: {e}", f.replay_hint()));
        let after = std::fs::read(&path).unwrap();
        assert_eq!(after.len(), kept, "{}", f.replay_hint());
        assert!(after.is_empty() || after.ends_with(b"\n"), "{}: a torn tail left", f.replay_hint());
        assert_eq!(&input[..kept], &after[..], "{}: only the tail is cut", f.replay_hint());
    }
    std::fs::remove_dir_all(&dir).ok();
}
