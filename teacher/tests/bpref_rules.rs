//! Each teacher on fixed pairs, against B-Pref's definitions (`reward_model.get_label`).

use reed_common::Label;
use reed_teacher::{BPrefParams, ScriptedTeacher, TeacherKind, TeacherParams, Thresholds};

fn labels(kind: TeacherKind, t: Thresholds, pairs: &[(Vec<f64>, Vec<f64>)]) -> Vec<Label> {
    let mut teacher = ScriptedTeacher::new(kind, 7);
    teacher.set_thresholds(t);
    teacher.label_all(pairs).unwrap()
}

fn pair(a: &[f64], b: &[f64]) -> (Vec<f64>, Vec<f64>) {
    (a.to_vec(), b.to_vec())
}

#[test]
fn oracle_prefers_the_larger_return_and_ties_go_to_the_first() {
    let pairs = [pair(&[1.0, 2.0], &[0.0, 2.5]), pair(&[0.0, 0.0], &[0.0, 0.1]), pair(&[1.0, 1.0], &[2.0, 0.0])];
    assert_eq!(
        labels(TeacherKind::Oracle, Thresholds::default(), &pairs),
        [Label::PreferFirst, Label::PreferSecond, Label::PreferFirst] // B-Pref: 1·(R1 < R2)
    );
}

#[test]
fn skip_drops_pairs_whose_best_return_is_at_most_the_threshold() {
    let t = Thresholds { skip: 1.0, equal: 0.0 };
    let pairs = [pair(&[0.5, 0.5], &[0.2, 0.1]), pair(&[0.5, 0.6], &[0.0, 0.0]), pair(&[0.1], &[0.2])];
    assert_eq!(labels(TeacherKind::Skip, t, &pairs), [Label::Skip, Label::PreferFirst, Label::Skip]);
}

#[test]
fn equal_labels_close_returns_equal_on_undiscounted_sums() {
    let t = Thresholds { skip: 0.0, equal: 0.3 };
    let pairs = [pair(&[1.0, 1.0], &[1.1, 1.1]), pair(&[1.0, 1.0], &[1.2, 1.2]), pair(&[3.0], &[1.0])];
    assert_eq!(labels(TeacherKind::Equal, t, &pairs), [Label::Equal, Label::PreferSecond, Label::PreferFirst]);
}

#[test]
fn myopic_weights_the_last_step_most() {
    // H = 3, γ = 0.9: weights 0.81, 0.9, 1. σ1 = [10, 0, 0] → 8.1; σ2 = [0, 0, 9] → 9.
    // The oracle prefers σ1 (10 > 9); the myopic teacher prefers σ2.
    let pairs = [pair(&[10.0, 0.0, 0.0], &[0.0, 0.0, 9.0])];
    assert_eq!(labels(TeacherKind::Oracle, Thresholds::default(), &pairs), [Label::PreferFirst]);
    assert_eq!(labels(TeacherKind::Myopic, Thresholds::default(), &pairs), [Label::PreferSecond]);
    // 8.1 vs 8.2: still second; 8.1 vs 8.0: first.
    let pairs = [pair(&[10.0, 0.0, 0.0], &[0.0, 0.0, 8.2]), pair(&[10.0, 0.0, 0.0], &[0.0, 0.0, 8.0])];
    assert_eq!(labels(TeacherKind::Myopic, Thresholds::default(), &pairs), [Label::PreferSecond, Label::PreferFirst]);
}

/// |k − n·p| within 4.5 standard deviations: fails by chance about once in 150 000 runs.
fn assert_binomial(k: usize, n: usize, p: f64, what: &str) {
    let sd = (n as f64 * p * (1.0 - p)).sqrt();
    let dev = (k as f64 - n as f64 * p).abs();
    assert!(dev <= 4.5 * sd, "{what}: {k}/{n}, expected p = {p} (deviation {:.1} sd)", dev / sd);
}

#[test]
fn mistake_flips_one_label_in_ten() {
    let n = 20_000;
    let pairs: Vec<_> = (0..n).map(|i| pair(&[i as f64 * 1e-3 + 1.0], &[0.0])).collect();
    let got = labels(TeacherKind::Mistake, Thresholds::default(), &pairs);
    let flipped = got.iter().filter(|&&l| l == Label::PreferSecond).count();
    assert_binomial(flipped, n, 0.1, "mistake flips");
}

#[test]
fn noisy_follows_the_bradley_terry_probability() {
    // R1 − R2 = d: P[σ2] = 1 / (1 + e^{β d}), β = 1.
    for d in [-2.0, -0.5, 0.0, 1.0, 3.0] {
        let n = 10_000;
        let pairs: Vec<_> = (0..n).map(|_| pair(&[d, 0.0], &[0.0, 0.0])).collect();
        let got = labels(TeacherKind::Noisy, Thresholds::default(), &pairs);
        let second = got.iter().filter(|&&l| l == Label::PreferSecond).count();
        assert_binomial(second, n, 1.0 / (1.0 + f64::exp(d)), &format!("noisy d = {d}"));
    }
}

#[test]
fn thresholds_follow_bpref_and_its_eps_squared_quirk() {
    let p = TeacherKind::Skip.params();
    // margin = mean return 500 × 50 / 1000 = 25 → thres_skip = 2.5.
    assert_eq!(Thresholds::from_margin(&p, 25.0, 0, false).skip, 2.5);
    assert_eq!(Thresholds::from_margin(&p, 25.0, 3, false).skip, 2.5);
    let quirk = Thresholds::from_margin(&p, 25.0, 3, true).skip;
    assert!((quirk - 0.25).abs() < 1e-12);
    assert_eq!(Thresholds::from_margin(&p, 25.0, 0, true).skip, 2.5, "first round is ε·margin");
    assert_eq!(Thresholds::from_margin(&TeacherKind::Oracle.params(), 25.0, 0, false), Thresholds::default());
}

#[test]
fn bad_segments_are_refused_with_the_pair_named() {
    let mut t = ScriptedTeacher::with_params(TeacherParams { ..TeacherKind::Oracle.params() }, 0);
    assert_eq!(
        t.label_all(&[pair(&[1.0], &[1.0]), pair(&[1.0, 2.0], &[1.0])]).unwrap_err().to_string(),
        "pair 1: segments have 2 and 1 steps; both must have the same, non-zero length"
    );
    assert!(t.label(0, &[f64::NAN], &[0.0]).is_err());
}

#[test]
fn the_label_command_reads_pairs_and_prints_labels() {
    use std::io::Write;
    use std::process::{Command, Stdio};
    let run = |args: &[&str], input: &str| {
        let mut child = Command::new(env!("CARGO_BIN_EXE_reed-teacher"))
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // A command refused on its arguments exits before it reads: the pipe may be closed.
        match child.stdin.take().unwrap().write_all(input.as_bytes()) {
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => {}
            r => r.unwrap(),
        }
        child.wait_with_output().unwrap()
    };
    let input =
        r#"[{"r1":[1,2],"r2":[0,0]},{"r1":[0,0],"r2":[1,1]},{"r1":[0.1,0],"r2":[0,0]},{"r1":[1,1],"r2":[1,1.05]}]"#;
    let out = run(&["label", "--kind", "oracle"], input);
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "[0,1,0,1]");
    let out = run(&["label", "--kind", "skip", "--thres-skip", "0.5"], input);
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), r#"[0,1,"skip",1]"#);
    let out = run(&["label", "--kind", "equal", "--thres-equal", "0.1"], input);
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), r#"[0,1,0,"equal"]"#);

    let out = run(&["label", "--kind", "equal"], input);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--thres-equal"));
    let out = run(&["label", "--kind", "oracle"], r#"[{"r1":[1]}]"#);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("JSON array"));
    let out = run(&["label", "--kind", "sage"], "[]");
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("unknown teacher 'sage'"));
}
