//! A task from a file (`examples/tasks/reacher/`, a model written for reed) everywhere a
//! built-in task goes: a tiny PEBBLE run in one process with its spec's reward and the
//! player of its policy; the distributed run with an actor that has its own copy of the files
//! (and one whose copy differs, refused); the labelling page in a real browser, with the
//! spec's instruction above the pair.
//!
//! Set `REED_SCREENSHOTS=docs` to write the page's screenshot into `docs/`.

use std::process::Command;
use std::time::Duration;

use reed_net::session::Zenoh as _;
use reed_tests::browser::Browser;
use reed_tests::{Cluster, Proc, bin, free_port, put_until, root, scratch, wait_until};
use serde_json::json;
use zenoh::Wait;

const PRESET: &str = "tiny/walker-walk/pebble/50/oracle";
const SPEC: &str = "examples/tasks/reacher/reacher.toml";
const LIMIT: Duration = Duration::from_secs(300);

fn lines(path: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

#[test]
fn a_tiny_pebble_run_on_a_task_file_labels_by_its_reward_and_plays_its_policy() {
    let dir = scratch("task_file_local");
    // As docs/your-own-task.md runs it: from the repository, the spec named relative to it.
    let out = Command::new(bin("reed-local"))
        .current_dir(root())
        .args(["train", "--preset", PRESET, "--set", &format!("task=file:{SPEC}"), "--name", "reacher"])
        .args(["--runs-dir", dir.to_str().unwrap()])
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    let run = dir.join("reacher");
    // The config records the file absolute: a resume or a report elsewhere means the same file.
    let cfg = std::fs::read_to_string(run.join("config.toml")).unwrap();
    let abs = std::fs::canonicalize(root().join(SPEC)).unwrap();
    assert!(cfg.contains(&format!("task = \"file:{}\"", abs.display())), "{cfg}");
    let labels = std::fs::read_to_string(run.join("labels.log")).unwrap();
    assert_eq!(labels.lines().count(), 50, "the tiny preset's budget");
    let m = lines(&run.join("metrics.jsonl"));
    let evals: Vec<f64> =
        m.iter().filter(|v| v["kind"] == "eval").map(|v| v["eval_return"].as_f64().unwrap()).collect();
    assert_eq!(evals.len(), 4, "{evals:?}");
    // Returns are the spec's reward: a product of tolerances, at most 1 a step, 200 steps.
    assert!(evals.iter().all(|r| (0.0..=200.0).contains(r)), "{evals:?}");
    let last = m.iter().filter(|v| v["kind"] == "eval").filter_map(|v| v["step"].as_u64()).max();
    assert_eq!(last, Some(4000));
    eprintln!("reacher tiny PEBBLE: evaluation returns {evals:?}");

    // Its policy, played: the player draws the model and names the task as its spec does.
    let html = dir.join("reacher.html");
    let out = Command::new(bin("reed-actor"))
        .args(["eval", "--policy", run.to_str().unwrap(), "--episodes", "2", "--html", html.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let page = std::fs::read_to_string(&html).unwrap();
    assert!(page.contains("\"name\":\"two-link-reacher\"") && page.contains("\"forearm\""), "the scene is the model's");
}

#[test]
fn an_actor_with_its_own_copy_of_the_files_joins_and_one_with_another_is_refused() {
    let c = Cluster::new("task_file_distributed");
    let spec = root().join(SPEC);
    // The actor's copy lies elsewhere (as on another host, from deploy/bundle-actor.sh --task).
    let copy = c.dir.join("copy");
    std::fs::create_dir_all(&copy).unwrap();
    for f in ["reacher.toml", "reacher.xml"] {
        std::fs::copy(spec.parent().unwrap().join(f), copy.join(f)).unwrap();
    }
    let changed = c.dir.join("changed");
    std::fs::create_dir_all(&changed).unwrap();
    std::fs::copy(copy.join("reacher.xml"), changed.join("reacher.xml")).unwrap();
    let text = std::fs::read_to_string(copy.join("reacher.toml")).unwrap();
    std::fs::write(changed.join("reacher.toml"), text.replace("episode_len = 200", "episode_len = 300")).unwrap();

    let task = format!("task=file:{}", spec.display());
    let mut learner = c.learner(PRESET, &["--set", &task]);
    // A copy that differs is another task, whatever its sizes: refused, naming both.
    let mut other = c.actor_of(&format!("file:{}", changed.join("reacher.toml").display()), "x0", 7, "changed");
    assert!(!other.wait_exit(Duration::from_secs(60)).success());
    let log = other.log_text();
    assert!(log.contains("refused") && log.contains("two-link-reacher@"), "{log}");

    let _teacher = c.teacher("teacher", &[]);
    let mut a0 = c.actor_of(&format!("file:{}", copy.join("reacher.toml").display()), "a0", 100, "a0");
    assert!(learner.wait_exit(LIMIT).success(), "{}", learner.log_text());
    let m = c.metrics();
    let summary = m.iter().find(|v| v["kind"] == "summary").expect("a summary line");
    assert_eq!((summary["step"].as_u64(), summary["labels"].as_u64()), (Some(4000), Some(50)), "{summary}");
    assert_eq!(m.iter().filter(|v| v["kind"] == "eval").count(), 4, "evaluations ran on the actor");
    assert!(a0.wait_exit(Duration::from_secs(20)).success(), "{}", a0.log_text());
}

#[test]
fn the_labelling_page_draws_the_model_and_says_what_to_prefer() {
    use reed_common::{keys::RunKeys, transport::TransportConfig};
    use reed_envs::{TaskInfo, TaskName};
    use reed_net::wire::{self, QuerySegment, TeacherQuery};

    let c = Cluster::new("task_file_page");
    let task: TaskName = format!("file:{}", root().join(SPEC).display()).parse().unwrap();
    let info = TaskInfo::of(task).unwrap();
    // The test plays the learner: segments of the reacher, sent as its query.
    let mut env = reed_envs::make(task, 5).unwrap();
    let mut segment = |seed: u32| {
        env.reset(Some(seed)).unwrap();
        let (mut rewards, mut qpos) = (vec![], vec![]);
        for t in 0..50 {
            let a = [(0.2 * t as f64 + seed as f64).sin(), (0.3 * t as f64).cos()];
            rewards.push(env.step(&a).unwrap().reward as f32);
            qpos.extend(env.physics_state().qpos.iter().map(|&q| q as f32));
        }
        QuerySegment { rewards, qpos }
    };
    let q = TeacherQuery {
        id: 0,
        task: task.as_str().into(),
        round: 0,
        margin: 1.0,
        qpos_dim: info.sizes.nq as u32,
        asked_before: 0,
        budget: 2,
        pairs: vec![(segment(1), segment(2)), (segment(3), segment(4))],
    };
    let session = TransportConfig { listen: vec![c.endpoint.clone()], ..Default::default() }.open().unwrap();
    let keys = RunKeys::new(&c.run).unwrap();
    let port = free_port();
    let teacher = Proc::spawn("teacher", &bin("reed-teacher"), &c.human_teacher_args(port), &c.dir);
    let mut url = String::new();
    wait_until("the teacher to print its URL", Duration::from_secs(30), || {
        url = teacher.stdout_text().lines().find_map(|l| l.strip_prefix("label at ")).unwrap_or("").to_string();
        !url.is_empty()
    });
    put_until(
        "the teacher to take the query",
        LIMIT,
        Duration::from_secs(1),
        || session.put(keys.teacher_query(), wire::encode(&q)).wait().unwrap(),
        || teacher.log_text().contains("query received"),
    );
    let browser = Browser::start(&c.dir);
    browser.goto(&url);
    wait_until("the page to show a pair", LIMIT, || {
        browser.eval("return document.body.dataset.state;", json!([])).as_str() == Some("showing")
    });
    wait_until("both canvases to draw", Duration::from_secs(20), || {
        let v = browser.eval("return window.reed.framesDrawn;", json!([]));
        v[0].as_u64() > Some(5) && v[1].as_u64() > Some(5)
    });
    let shown = browser.eval(
        "return [document.getElementById('instruction').textContent, document.getElementById('task').textContent];",
        json!([]),
    );
    assert_eq!(shown, json!([info.instruction, "two-link-reacher"]));
    // Each canvas holds a picture of the arm (many colours), not a blank.
    let colours = browser.eval(
        "return [0, 1].map(i => { const c = document.getElementById('c' + i); \
         const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; \
         const seen = new Set(); for (let k = 0; k < d.length; k += 4 * 7) seen.add(d[k] << 16 | d[k + 1] << 8 | d[k + 2]); \
         return seen.size; });",
        json!([]),
    );
    assert!(colours[0].as_u64().unwrap() > 20 && colours[1].as_u64().unwrap() > 20, "{colours}");
    let dir = std::env::var("REED_SCREENSHOTS").map_or(c.dir.clone(), |d| root().join(d));
    let png = browser.screenshot_png();
    assert_eq!(&png[1..4], b"PNG");
    std::fs::write(dir.join("labelling-two-link-reacher.png"), png).unwrap();
}

/// docs/your-own-task.md's first two commands, as written (from the repository; the run in
/// this test's directory and on a free port).
#[test]
fn the_guides_commands_check_and_train_the_example() {
    let out = Command::new(bin("reed-actor"))
        .current_dir(root())
        .args(["random", "--task", &format!("file:{SPEC}"), "--episodes", "2"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("episode 2/2: return"), "{text}");

    let c = Cluster::new("task_file_run_local");
    let port = c.endpoint.rsplit(':').next().unwrap().to_string();
    let set = format!("task=file:{SPEC}");
    let args =
        ["--preset", PRESET, "--set", &set, "--name", &c.run, "--runs-dir", c.dir.to_str().unwrap(), "--port", &port];
    let mut run = reed_tests::run_local("run_local", &args, &c.dir);
    let status = run.wait_exit(LIMIT);
    let (out, err) = (run.stdout_text(), run.log_text());
    assert!(status.success(), "run_local.sh: {status}\n{out}\n{err}");
    assert!(out.contains("done; labels on disk: 50"), "{out}");
    assert!(err.contains("two-link-reacher") || out.contains("reacher.toml"), "the run names its task:\n{out}\n{err}");
    let summary = c.metrics().into_iter().rev().find(|m| m["kind"] == "summary").expect("a summary line");
    assert_eq!(summary["preferences"], "complete");
}

/// The run keeps its task as it began (`runs/NAME/task/`), and a resume on a task file edited
/// since is refused, naming both identities: it would be another task under the same name.
#[test]
fn a_resume_on_an_edited_task_file_is_refused() {
    let dir = scratch("task_file_resume");
    let task = dir.join("reacher");
    std::fs::create_dir_all(&task).unwrap();
    for f in ["reacher.toml", "reacher.xml"] {
        std::fs::copy(root().join("examples/tasks/reacher").join(f), task.join(f)).unwrap();
    }
    let spec = task.join("reacher.toml");
    let args: Vec<String> = ["train", "--preset", PRESET, "--name", "r", "--runs-dir", dir.to_str().unwrap(), "--set"]
        .map(String::from)
        .into_iter()
        .chain([format!("task=file:{}", spec.display())])
        .collect();
    let mut run = Proc::spawn("train", &bin("reed-local"), &args, &dir);
    let state = dir.join("r/checkpoint/state.bin");
    wait_until("a checkpoint", LIMIT, || state.exists());
    run.kill9();
    let identity = std::fs::read_to_string(dir.join("r/task/identity")).unwrap();
    assert!(identity.starts_with("two-link-reacher@"), "{identity}");
    assert!(
        dir.join("r/task/reacher.toml").exists() && dir.join("r/task/reacher.xml").exists(),
        "the files it began with"
    );

    let text = std::fs::read_to_string(&spec).unwrap();
    std::fs::write(&spec, text.replace("margin = 0.2", "margin = 0.3")).unwrap();
    let resumed = Command::new(bin("reed-local")).args(&args).arg("--resume").output().unwrap();
    let err = String::from_utf8_lossy(&resumed.stderr);
    assert!(!resumed.status.success());
    assert!(err.contains("changed since this run began") && err.contains(identity.trim()), "{err}");
    // Put back, it resumes and finishes.
    std::fs::write(&spec, text).unwrap();
    let resumed = Command::new(bin("reed-local")).args(&args).arg("--resume").output().unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
}
