//! A seed is a run. The report divides each seed's learned-reward run by the true-reward run
//! of the same seed (eq. 3), and a matrix is run over several sessions and commits, so the
//! same config and seed must give the same run step for step: every episode return,
//! evaluation, query, label, reward diagnostic and the final weights. And the seed-0
//! random-action stream is pinned, so a change that makes older runs incomparable with new
//! ones fails here instead of passing unnoticed into a results table.

use reed_common::config::RunConfig;
use reed_common::presets::Preset;
use serde_json::Value;

/// libtorch's random generator is one per process, seeded when a run begins: two runs in
/// one process at once draw from each other's stream. The tests here take turns.
static ONE_RUN_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn config(preset: &str, seed: u32) -> RunConfig {
    let cfg = preset.parse::<Preset>().unwrap().config();
    RunConfig { seed, name: format!("{}-s{seed}", cfg.name), ..cfg }
}

/// `metrics.jsonl` without what measures the machine rather than the run (wall times, rates,
/// the profile's seconds per phase).
fn metrics_without_timings(dir: &std::path::Path) -> Vec<Value> {
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    text.lines()
        .map(|l| {
            let mut v: Value = serde_json::from_str(l).unwrap();
            // (`phase_s`: the run's profile, seconds per phase, is a timing too.)
            v.as_object_mut()
                .unwrap()
                .retain(|k, _| !(k == "wall_s" || k == "steps_per_s" || k == "phase_s" || k.ends_with("_ms")));
            v
        })
        .collect()
}

fn episode_returns(metrics: &[Value]) -> Vec<f64> {
    metrics.iter().filter(|v| v["kind"] == "train_episode").map(|v| v["episode_return"].as_f64().unwrap()).collect()
}

#[test]
fn the_same_seed_gives_the_same_run_and_another_seed_another() {
    let _turn = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let root = std::env::temp_dir().join(format!("reed-seeded-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    // PEBBLE + contrastive REED on walker: SAC, state entropy, the SPR task, disagreement
    // sampling and the oracle all draw from the seed.
    let preset = "tiny/walker-walk/reed-contrastive/50/oracle";
    let cfg = config(preset, 3);
    let (a, b) = (root.join("a"), root.join("b"));
    let sa = reed_local::train(&cfg, &a, false).unwrap();
    let sb = reed_local::train(&cfg, &b, false).unwrap();
    assert_eq!(sa.labels, 50);
    assert_eq!(sa.evals, sb.evals, "evaluations");
    let (ma, mb) = (metrics_without_timings(&a), metrics_without_timings(&b));
    assert!(ma.iter().filter(|v| v["kind"] == "feedback_round").count() >= 2, "the run had feedback rounds");
    assert_eq!(ma.len(), mb.len());
    for (x, y) in ma.iter().zip(&mb) {
        assert_eq!(x, y, "metrics line");
    }
    let read = |d: &std::path::Path, f: &str| std::fs::read(d.join(f)).unwrap();
    assert_eq!(read(&a, "labels.log"), read(&b, "labels.log"), "the same pairs asked and labelled");
    assert!(read(&a, "actor.safetensors") == read(&b, "actor.safetensors"), "the same final policy, bit for bit");

    let c = root.join("c");
    reed_local::train(&config(preset, 4), &c, false).unwrap();
    let mc = metrics_without_timings(&c);
    assert_ne!(episode_returns(&ma)[0], episode_returns(&mc)[0], "seed 4's random-action episode is seed 3's");
    assert_ne!(read(&a, "labels.log"), read(&c, "labels.log"));
    std::fs::remove_dir_all(&root).ok();
}

/// The return of seed 0's first episode (uniform random actions from the seed's own stream,
/// on dm_control's seeded initial state). `runs/low_feedback` and `docs/results.md` were
/// made on exactly these streams. If this fails, seed s no longer means the run it meant:
/// older runs cannot be matched by seed with newer ones, and results must be regenerated
/// (or say so) before the numbers change here.
#[test]
fn seed_zero_random_action_episodes_are_pinned() {
    let _turn = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let root = std::env::temp_dir().join(format!("reed-seed-pin-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    for (task, want) in [("walker-walk", 30.04860271792859), ("cheetah-run", 3.4036940829100786)] {
        // Just the seed steps (the final evaluation of an untrained policy is cheap).
        let cfg = RunConfig { num_train_steps: 1000, ..config(&format!("quick/{task}/sac"), 0) };
        let dir = root.join(task);
        reed_local::train(&cfg, &dir, false).unwrap();
        let returns = episode_returns(&metrics_without_timings(&dir));
        assert_eq!(returns, [want], "{task}: seed 0's random-action episode");
    }
    std::fs::remove_dir_all(&root).ok();
}

/// `device.threads = 2`: REED's SPR task for each round after the first trains on a thread
/// of its own beside SAC, begun at the previous answer on the transitions stored then, and
/// is topped up in line over those stored since (`learner/src/reed/ahead.rs`). Such a run is
/// as repeatable as one thread's and is the one-thread run until the second round; each
/// round's job trains on as many transitions as the
/// in-line run's round before it, and with its top-up on as many as the in-line round; and a run
/// stopped with a task in flight resumes it exactly: the next round's job is the
/// uninterrupted run's.
#[test]
fn two_threads_train_reeds_task_beside_sac_repeatably_and_resume_it_exactly() {
    let _turn = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let root = std::env::temp_dir().join(format!("reed-ahead-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let tiny = config("tiny/walker-walk/reed-contrastive/50/oracle", 3);
    // Rounds 1100 steps apart, so that an episode (1000 steps) ends between the first two.
    let pebble = reed_common::config::PebbleSection { num_interact: 1100, ..tiny.pebble.clone().unwrap() };
    let one = RunConfig { num_train_steps: 5500, pebble: Some(pebble), ..tiny };
    let two =
        RunConfig { device: reed_common::config::DeviceConfig { threads: 2, ..one.device.clone() }, ..one.clone() };
    let (a, b, inline) = (root.join("a"), root.join("b"), root.join("inline"));
    reed_local::train(&two, &a, false).unwrap();
    reed_local::train(&two, &b, false).unwrap();
    reed_local::train(&one, &inline, false).unwrap();
    let (ma, mb) = (metrics_without_timings(&a), metrics_without_timings(&b));
    assert_eq!(ma.len(), mb.len());
    for (x, y) in ma.iter().zip(&mb) {
        assert_eq!(x, y, "metrics line");
    }
    let queries = |m: &[Value]| -> Vec<Value> { m.iter().filter(|v| v["kind"] == "query").cloned().collect() };
    let mi = metrics_without_timings(&inline);
    let (qa, qi) = (queries(&ma), queries(&mi));
    assert!(qa.len() >= 3, "{qa:?}");
    // Until the first task beside SAC is joined, at the second round, the two-thread run is
    // the one-thread run line for line (SAC's twin critics give the one thread's bits and
    // libtorch stays on one thread: `core::libtorch_threads`), so a check of the mode compares
    // each seed with itself.
    let second = ma.iter().position(|v| v["kind"] == "query" && v["step"] == qa[1]["step"]).unwrap();
    let first = ma.iter().position(|v| v["kind"] == "query").unwrap();
    assert!(ma[first..second].iter().any(|v| v["kind"] == "train_episode"), "an episode between the rounds");
    for (i, (x, y)) in ma[..second].iter().zip(&mi[..second]).enumerate() {
        assert_eq!(x, y, "line {i} before the second round");
    }
    assert!(qa[0].get("reed_snapshot_step").is_none(), "the first round trains in line: {}", qa[0]);
    let int = |v: &Value, k: &str| v[k].as_i64().unwrap_or_else(|| panic!("{k} in {v}"));
    for i in 1..qa.len() {
        // (reed-local answers at the query's step: the task began there.)
        assert_eq!(qa[i]["reed_snapshot_step"], qa[i - 1]["step"], "round {i}: {}", qa[i]);
        let (beside, topup) =
            (int(&qa[i], "reed_steps") - int(&qa[i], "reed_topup_steps"), int(&qa[i], "reed_topup_steps"));
        assert_eq!(beside, int(&qi[i - 1], "reed_steps"), "round {i}'s job saw round {}'s transitions", i - 1);
        // The top-up covers those since: with it the round makes the in-line round's steps
        // (one epoch at this scale; the two parts' last minibatches and 80/20 splits round
        // apart, by a step at most), where the job alone fell short by many.
        let gap = int(&qi[i], "reed_steps") - int(&qi[i - 1], "reed_steps");
        assert!(gap > 2, "round {i}: the transitions since the last round make {gap} steps");
        assert!((beside + topup - int(&qi[i], "reed_steps")).abs() <= 1, "round {i}: {} against {}", qa[i], qi[i]);
    }
    let raw: Vec<Value> = std::fs::read_to_string(a.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .filter(|v: &Value| v["kind"] == "query")
        .collect();
    assert!(raw[1]["reed_waited_ms"].as_f64().is_some_and(|w| w >= 0.0), "{}", raw[1]);

    // Stopped between the second answer and the third round: the task is in flight.
    let (stop_at, third) = (qa[1]["step"].as_u64().unwrap() + 100, qa[2]["step"].as_u64().unwrap());
    assert!(stop_at < third);
    let d = root.join("d");
    let stop = reed_local::Stop { at_step: Some(stop_at), ..Default::default() };
    assert!(reed_local::train_from(&two, &d, false, None, &stop).is_err(), "stopped");
    let ahead: Value = serde_json::from_slice(&std::fs::read(d.join("checkpoint/spr_ahead.json")).unwrap()).unwrap();
    assert_eq!(ahead["step"], qa[1]["step"], "the checkpoint keeps the task in flight: {ahead}");
    reed_local::resume(&two, &d, false, Default::default()).unwrap();
    let qd = queries(&metrics_without_timings(&d));
    // The job (its steps and its one epoch's mean loss) is the uninterrupted run's; its
    // top-up trains on the steps after the resume, which are a resumed run's own
    // (`tests/resume.rs`: a resumed run is the run stopped at that step, not the one never
    // stopped), so only its size is compared.
    let job = |q: &Value| -> Vec<Value> {
        ["step", "reed_snapshot_step", "reed_steps", "reed_topup_steps", "reed_loss_first"]
            .iter()
            .map(|k| q[*k].clone())
            .collect()
    };
    assert_eq!(job(&qd[2]), job(&qa[2]), "the resumed task is the uninterrupted one");
    std::fs::remove_dir_all(&root).ok();
}
