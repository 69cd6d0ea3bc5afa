//! Fuzz targets of `reed-net`'s decoders (each on `REED_FUZZ_S`, see `reed_common::fuzz`):
//! every wire message. A target fails if a
//! decoder panics, or accepts an input that does not survive its own round trip.

use reed_common::Label;
use reed_common::fuzz::Fuzzer;
use reed_net::wire::{self, Message};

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
