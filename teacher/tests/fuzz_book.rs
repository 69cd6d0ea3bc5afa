//! Fuzz target: the human teacher's label log (`labels.jsonl`) as a restarted teacher reads
//! it. Any bytes on disk are read back or refused naming the line, never a panic; a log it
//! reads takes the next label on a line of its own.

use std::time::{Duration, Instant};

use reed_common::Label;
use reed_common::fuzz::Fuzzer;
use reed_net::wire::{QuerySegment, TeacherQuery};
use reed_teacher::human::{LabelBook, fingerprint};

fn query(id: u64) -> TeacherQuery {
    let seg = |x: f32| QuerySegment { rewards: vec![x; 3], qpos: vec![x; 3] };
    TeacherQuery {
        id,
        task: "walker-walk".into(),
        round: 0,
        margin: 1.0,
        qpos_dim: 1,
        asked_before: 0,
        budget: 10,
        pairs: (0..3).map(|i| (seg(i as f32), seg(-(i as f32)))).collect(),
    }
}

#[test]
fn a_label_log_of_any_bytes_is_read_or_refused_never_a_panic() {
    let dir = std::env::temp_dir().join(format!("reed-fuzz-book-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let path = dir.join("labels.jsonl");
    let t = Instant::now();
    {
        let mut b = LabelBook::open(&path, Duration::from_secs(60)).unwrap();
        let q = query(0);
        let fp = fingerprint(&q);
        b.offer(q, fp.clone(), t);
        for (pair, label) in [(0, Label::PreferFirst), (1, Label::Equal), (2, Label::Skip)] {
            b.label("tab-a", (0, &fp), pair, label, t).unwrap();
        }
        b.undo("tab-a", t).unwrap();
    }
    let seed = std::fs::read(&path).unwrap();
    let mut f = Fuzzer::new("labels.jsonl", vec![seed]).with_tokens(&[
        "\n",
        "{",
        "}",
        ":",
        ",",
        "\"query\"",
        "\"pair\"",
        "\"undo\":true",
        "null",
        "1e400",
        "-1",
    ]);
    let (mut read, mut refused) = (0, 0);
    while let Some(input) = f.next_input() {
        let hint = f.replay_hint();
        std::fs::write(&path, &input).unwrap();
        let opened = std::panic::catch_unwind(|| LabelBook::open(&path, Duration::from_secs(60)))
            .unwrap_or_else(|_| panic!("{hint}: panicked"));
        match opened {
            Ok(mut b) => {
                read += 1;
                let q = query(1);
                let fp = fingerprint(&q);
                b.offer(q, fp.clone(), t);
                b.label("tab-b", (1, &fp), 0, Label::PreferSecond, t).unwrap_or_else(|e| panic!("{hint}: {e}"));
                let text = std::fs::read(&path).unwrap();
                assert!(text.ends_with(b"\n"), "{hint}: the label is not on a line of its own");
                let last = text[..text.len() - 1].rsplit(|&c| c == b'\n').next().unwrap();
                assert!(
                    serde_json::from_slice::<serde_json::Value>(last).is_ok(),
                    "{hint}: {}",
                    String::from_utf8_lossy(last)
                );
            }
            Err(e) => {
                refused += 1;
                assert!(e.to_string().contains("line"), "{hint}: a refusal names the line: {e}");
            }
        }
    }
    eprintln!("labels.jsonl: {} inputs, {read} read, {refused} refused", f.runs);
    std::fs::remove_dir_all(&dir).ok();
}
