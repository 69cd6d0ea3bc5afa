//! Each task's declared bounds ([`TaskName::bounds`]) hold what its physics can produce,
//! with margin: episodes of the most violent actions the actuators take (full force,
//! switched at random) stay a factor [`MARGIN`] inside every bound.

use reed_envs::{Pcg64, TaskName};

/// How far inside its bound the most violent episodes must stay.
const MARGIN: f64 = 10.0;

#[test]
fn violent_episodes_stay_well_inside_each_tasks_bounds() {
    for task in TaskName::ALL {
        let b = task.bounds().expect("a built-in task");
        let mut env = reed_envs::make(task, 11).unwrap();
        let n = env.spec().action_dim();
        let mut rng = Pcg64::new(7);
        let (mut obs_max, mut qpos_max) = (0.0f64, 0.0f64);
        let (mut r_lo, mut r_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for episode in 0..3 {
            env.reset(None).unwrap();
            let mut action = vec![0.0; n];
            // Bang-bang: every dimension at ±1, switched every `hold` steps.
            let hold = [1, 5, 25][episode];
            for t in 0..env.spec().episode_len {
                if t % hold == 0 {
                    for a in action.iter_mut() {
                        *a = if rng.next_u32().is_multiple_of(2) { 1.0 } else { -1.0 };
                    }
                }
                let s = env.step(&action).unwrap();
                r_lo = r_lo.min(s.reward);
                r_hi = r_hi.max(s.reward);
                obs_max = env.obs().iter().fold(obs_max, |m, x| m.max(x.abs()));
                qpos_max = env.physics_state().qpos.iter().fold(qpos_max, |m, x| m.max(x.abs()));
            }
        }
        eprintln!("{task}: |obs| ≤ {obs_max:.1}, |qpos| ≤ {qpos_max:.1}, reward in [{r_lo:.3}, {r_hi:.3}]");
        assert!(obs_max * MARGIN <= f64::from(b.obs_abs), "{task}: |obs| reached {obs_max}, bound {}", b.obs_abs);
        assert!(qpos_max * MARGIN <= f64::from(b.qpos_abs), "{task}: |qpos| reached {qpos_max}, bound {}", b.qpos_abs);
        assert!(
            f64::from(b.reward.0) <= r_lo && r_hi <= f64::from(b.reward.1),
            "{task}: rewards [{r_lo}, {r_hi}] outside [{}, {}]",
            b.reward.0,
            b.reward.1
        );
    }
}
