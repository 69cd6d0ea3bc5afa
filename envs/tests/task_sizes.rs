//! `TaskName::sizes` (a static table, what the learner reads) is each loaded model's spec.

use reed_envs::{TaskName, TaskSizes};

#[test]
fn the_static_sizes_are_the_models() {
    for task in TaskName::ALL {
        let env = reed_envs::make(task, 0).unwrap();
        let s = env.spec();
        let loaded = TaskSizes { obs_dim: s.obs_dim, act_dim: s.action_dim(), nq: s.nq, episode_len: s.episode_len };
        assert_eq!(task.sizes(), Some(loaded), "{task}");
    }
}
