//! T9 of the turn-3 audit: a learner that dies while the open round's labels are going to
//! disk (some lines whole, the last torn) resumes without those orphan lines: the round is
//! asked again whole, and `labels.log` ends with each pair once.

use reed_common::Label;
use reed_common::presets::Preset;
use reed_envs::TaskSizes;
use reed_learner::core::LearnerCore;
use reed_learner::replay::Transition;

const DIMS: TaskSizes = TaskSizes { obs_dim: 17, act_dim: 6, nq: 9, episode_len: 1000 };

fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

#[test]
fn an_open_rounds_partial_labels_are_cut_and_the_round_asked_again_whole() {
    let out = std::env::temp_dir().join(format!("reed-resume-labels-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let cfg = "tiny/cheetah-run/pebble/50/oracle".parse::<Preset>().unwrap().config();
    let (obs, act, q) = (vec![0.1f32; 17], vec![0.2f32; 6], vec![0.0f32; 9]);
    let query = {
        let mut core = LearnerCore::new(&cfg, DIMS, &out).unwrap();
        let query = loop {
            if let Some(query) = core.due_round().unwrap() {
                break query;
            }
            let t = core.step();
            let tr = Transition {
                obs: &obs,
                action: &act,
                next_obs: &obs,
                true_reward: (t % 7) as f32 * 0.1,
                terminal: false,
                episode_end: t % 1000 == 999,
                qpos: &q,
                predicted_reward: None,
            };
            core.push(0, &tr).unwrap();
        };
        // As the learner does: the round's pairs checkpointed before the query goes out.
        core.checkpoint(&out).unwrap();
        copy_dir(&out.join("checkpoint"), &out.join("before-the-answer"));
        core.answer(query.id, &vec![Label::PreferFirst; query.pairs.len()], "oracle").unwrap();
        query
    };
    // The learner died with the labels on disk but not yet in a checkpoint, its last line torn.
    std::fs::remove_dir_all(out.join("checkpoint")).unwrap();
    copy_dir(&out.join("before-the-answer"), &out.join("checkpoint"));
    let log = out.join("labels.log");
    let text = std::fs::read_to_string(&log).unwrap();
    let lines_of = |text: &str| {
        reed_common::runlog::parse_labels(text)
            .0
            .iter()
            .filter(|l| l.query == query.id)
            .map(|l| l.pair)
            .collect::<Vec<_>>()
    };
    assert_eq!(lines_of(&text).len(), query.pairs.len());
    std::fs::write(&log, &text[..text.len() - 20]).unwrap();

    let mut core = LearnerCore::resume(&cfg, DIMS, &out, Default::default()).unwrap();
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(lines_of(&text).is_empty(), "the orphan lines stay: {text}");
    assert_eq!(core.pending_query().map(|q| q.id), Some(query.id), "the round is open again");
    core.answer(query.id, &vec![Label::PreferSecond; query.pairs.len()], "oracle").unwrap();
    let mut pairs = lines_of(&std::fs::read_to_string(&log).unwrap());
    pairs.sort();
    assert_eq!(pairs, (0..query.pairs.len()).collect::<Vec<_>>(), "each pair once");
    std::fs::remove_dir_all(&out).ok();
}
