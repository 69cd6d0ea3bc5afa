//! PPO's on-policy rounds over real zenoh sessions on 127.0.0.1: PrefPPO + REED with two
//! actors spends its exact label budget with every round's rollout whole, and a round in
//! which an actor dies (aborts: no goodbye) completes with the actor that is left.

use std::time::Duration;

use reed_tests::{Cluster, assert_labels_exact};

const RUN_LIMIT: Duration = Duration::from_secs(300);

fn of_kind(c: &Cluster, kind: &str) -> Vec<serde_json::Value> {
    c.metrics().into_iter().filter(|v| v["kind"] == kind).collect()
}

#[test]
fn prefppo_rounds_over_two_actors_spend_the_exact_budget() {
    let c = Cluster::new("prefppo_two_actors");
    let mut learner = c.learner("tiny/cheetah-run/prefppo-contrastive/50/oracle", &[]);
    let _teacher = c.teacher("teacher", &[]);
    let mut a0 = c.actor("a0", 100, "a0");
    let mut a1 = c.actor("a1", 200, "a1");
    assert!(learner.wait_exit(RUN_LIMIT).success(), "{}", learner.log_text());
    assert_labels_exact(&c.labels(), 5, 10);
    // The tiny PPO preset: 2 envs × 250 steps a round, one env on each actor.
    let updates = of_kind(&c, "ppo_update");
    assert_eq!(updates.len(), 8, "4000 steps in rounds of 500");
    for u in &updates {
        assert_eq!((u["samples"].as_u64(), u["streams"].as_u64()), (Some(500), Some(2)), "{u}");
    }
    // The unsupervised phase, then the learned reward once the first labels are in.
    let sources: Vec<&str> = updates.iter().map(|u| u["reward"].as_str().unwrap()).collect();
    // (The first answer comes back while the round at 2000 runs: that round's update may still
    // be on the state entropy.)
    assert_eq!(sources[..4], ["state_entropy"; 4]);
    let first_predicted = sources.iter().position(|s| *s == "predicted").expect("a learned reward");
    assert!(first_predicted <= 5 && sources[first_predicted..].iter().all(|s| *s == "predicted"), "{sources:?}");
    let rounds: Vec<u64> = of_kind(&c, "query").iter().map(|v| v["step"].as_u64().unwrap()).collect();
    // At 2000, then K = 300 steps after the previous one at the earliest (later when its
    // answer is still out: a query is never sent over an open one).
    assert_eq!((rounds.len(), rounds[0]), (5, 2000), "{rounds:?}");
    assert!(rounds.windows(2).all(|w| w[1] - w[0] >= 300), "{rounds:?}");
    let evals: Vec<u64> = of_kind(&c, "eval").iter().map(|v| v["step"].as_u64().unwrap()).collect();
    assert_eq!(evals, [1000, 2000, 3000, 4000]);
    let summary = &of_kind(&c, "summary")[0];
    assert_eq!((summary["rounds"].as_u64(), summary["short_rounds"].as_u64()), (Some(8), Some(0)));
    assert_eq!(summary["dropped"], 0);
    for a in [&mut a0, &mut a1] {
        assert!(a.wait_exit(Duration::from_secs(20)).success(), "{}", a.log_text());
        assert!(a.log_text().contains("the learner finished the run"));
    }
}

#[test]
fn an_actor_that_dies_mid_round_does_not_stall_the_round() {
    let c = Cluster::new("ppo_actor_dies");
    let mut learner = c.learner("tiny/cheetah-run/ppo", &["--round-timeout-s", "60"]);
    let mut a0 = c.actor("a0", 100, "a0");
    // 600 steps: its two first rounds whole (250 each), then gone 100 steps into the third.
    let mut a1 = c.actor_with("cheetah-run", "a1", 200, "a1", &["--crash-after", "600"]);
    assert!(learner.wait_exit(RUN_LIMIT).success(), "{}", learner.log_text());
    assert!(!a1.wait_exit(Duration::from_secs(5)).success(), "the crashing actor aborted");
    assert!(a0.wait_exit(Duration::from_secs(20)).success(), "{}", a0.log_text());
    let log = learner.log_text();
    assert!(log.contains("actor left mid-round: going on without"), "{log}");
    let updates = of_kind(&c, "ppo_update");
    let samples: Vec<u64> = updates.iter().map(|u| u["samples"].as_u64().unwrap()).collect();
    assert_eq!(samples[..2], [500, 500], "{samples:?}");
    // The round it died in holds a0's 250 steps and what of a1's 100 made it out.
    assert!((250..=350).contains(&samples[2]), "{samples:?}");
    // a0 alone afterwards; the run's last step may fall inside a round.
    let (last, middle) = samples[3..].split_last().unwrap();
    assert!(middle.iter().all(|&n| n == 250) && *last <= 250, "{samples:?}");
    assert_eq!(samples.iter().sum::<u64>(), 4000);
    let summary = &of_kind(&c, "summary")[0];
    assert_eq!(summary["short_rounds"].as_u64(), Some(1));
    assert_eq!(summary["step"].as_u64(), Some(4000));
}

#[test]
fn a_meta_world_run_reports_success_rates_next_to_returns() {
    let c = Cluster::new("ppo_button_press");
    let mut learner = c.learner("tiny/button-press/ppo", &[]);
    let _a0 = c.actor_of("button-press", "a0", 100, "a0");
    let _a1 = c.actor_of("button-press", "a1", 200, "a1");
    assert!(learner.wait_exit(RUN_LIMIT).success(), "{}", learner.log_text());
    let evals = of_kind(&c, "eval");
    assert_eq!(evals.iter().map(|v| v["step"].as_u64().unwrap()).collect::<Vec<_>>(), [1000, 2000, 3000, 4000]);
    for e in &evals {
        let rate = e["success_rate"].as_f64().unwrap_or_else(|| panic!("no success rate in {e}"));
        assert!((0.0..=1.0).contains(&rate) && e["eval_return"].as_f64().unwrap().is_finite(), "{e}");
    }
    // The 39-d observation and 4-d action made it through as Meta-World's.
    assert_eq!(of_kind(&c, "summary")[0]["dropped"], 0);
}
