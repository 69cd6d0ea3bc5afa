//! `examples/python_teacher.py`, a teacher in plain Python (eclipse-zenoh only, in
//! `third_party/zenoh-venv` from `deploy/setup.sh --python-client`), answers a tiny run's
//! every query: the run spends its exact budget, each label from the Python client.

use std::time::Duration;

use reed_tests::{Cluster, Proc, assert_labels_exact, root};

#[test]
fn a_python_teacher_answers_a_whole_run() {
    let python = root().join("third_party/zenoh-venv/bin/python");
    assert!(
        python.exists(),
        "{} is missing: run deploy/setup.sh --python-client (deploy/test.sh does)",
        python.display()
    );
    let c = Cluster::new("python_teacher");
    let mut learner = c.learner("tiny/cheetah-run/reed-contrastive/50/oracle", &[]);
    let args: Vec<String> = [
        root().join("examples/python_teacher.py").display().to_string(),
        "--run".into(),
        c.run.clone(),
        "--connect".into(),
        c.endpoint.clone(),
    ]
    .to_vec();
    let teacher = Proc::spawn("python-teacher", &python, &args, &c.dir);
    let _a0 = c.actor("a0", 100, "a0");
    assert!(learner.wait_exit(Duration::from_secs(300)).success(), "{}\n{}", learner.log_text(), teacher.log_text());
    assert_labels_exact(&c.labels(), 5, 10);
    assert!(c.labels().iter().all(|l| l["teacher"] == "python:py"), "every label from the Python client");
    let out = teacher.stdout_text();
    assert!(out.contains("answered query 4: 10 labels"), "{out}");
    eprintln!("{out}");
}
