//! Peak resident memory of one checkpoint of a paper-size replay buffer: walker-walk's 500k
//! transitions (`paper/walker-walk/sac`), pushed as a run would, then `checkpoint`.
//!
//!     cargo run --release -p reed-learner --example checkpoint_rss [DIR]
//!
//! Prints the resident set before and the peak during the checkpoint (VmHWM, reset just
//! before it through /proc/self/clear_refs), in MB. Issue 35's before/after figure.

use reed_common::presets::Preset;
use reed_envs::TaskName;
use reed_learner::core::LearnerCore;
use reed_learner::replay::Transition;

/// `VmRSS` or `VmHWM` of this process, in MB.
fn status_mb(field: &str) -> f64 {
    let s = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    let kb: f64 = s
        .lines()
        .find_map(|l| l.strip_prefix(field))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("a kB figure");
    kb / 1024.0
}

fn main() {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "/tmp/reed-checkpoint-rss".into()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = "paper/walker-walk/sac".parse::<Preset>().expect("a preset").config();
    let sizes = TaskName::WalkerWalk.sizes().expect("a built-in task");
    // (Before `EnvDims` went, at b4decb2 for the "before" figure: `sizes.into()`.)
    let mut core = LearnerCore::new(&cfg, sizes, &dir).expect("a core");
    let (o, a, q) = (sizes.obs_dim, sizes.act_dim, sizes.nq);
    let (obs, action, qpos) = (vec![0.25f32; o], vec![0.5f32; a], vec![0.1f32; q]);
    let steps = cfg.num_train_steps;
    for i in 0..steps {
        let end = (i + 1) % sizes.episode_len as u64 == 0;
        let t = Transition {
            obs: &obs,
            action: &action,
            next_obs: &obs,
            true_reward: 0.5,
            terminal: false,
            episode_end: end,
            qpos: &qpos,
            predicted_reward: None,
        };
        core.push(0, &t).expect("a transition in");
    }
    let before = status_mb("VmRSS:");
    std::fs::write("/proc/self/clear_refs", "5").expect("resetting the peak (Linux)");
    core.checkpoint(&dir).expect("a checkpoint");
    let peak = status_mb("VmHWM:");
    let state = std::fs::metadata(dir.join("checkpoint/state.bin")).map_or(0, |m| m.len()) as f64 / 1048576.0;
    println!(
        "{steps} transitions: resident {before:.0} MB before the checkpoint, peak {peak:.0} MB during it \
         (+{:.0} MB); state.bin {state:.0} MB",
        peak - before
    );
    std::fs::remove_dir_all(&dir).ok();
}
