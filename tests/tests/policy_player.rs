//! `reed-actor eval` on a finished run: the policy's episodes and their true returns, and the
//! HTML player replaying them in a real browser (headless Chromium): the canvas draws, the
//! episodes can be chosen, play pauses. Set `REED_SCREENSHOTS=docs` to write its screenshot
//! into `docs/`.

use std::time::Duration;

use reed_tests::browser::{Browser, keys};
use reed_tests::{bin, root, scratch, wait_until};
use serde_json::json;

#[test]
fn a_trained_policy_is_evaluated_and_replayed_in_the_browser() {
    let dir = scratch("policy_player");
    // A finished tiny run to watch.
    let run = reed_tests::train(&dir, "tiny/walker-walk/sac", "watch");
    let html = dir.join("player.html");
    let out = std::process::Command::new(bin("reed-actor"))
        .args(["eval", "--episodes", "3", "--seed", "4", "--policy"])
        .arg(&run)
        .arg("--html")
        .arg(&html)
        .output()
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stderr}");
    eprintln!("{stdout}{stderr}");
    let returns: Vec<f64> = stdout
        .lines()
        .filter_map(|l| l.trim_matches(|c| c == '|' || c == ' ').split(" | ").nth(1)?.parse().ok())
        .collect();
    assert_eq!(returns.len(), 3, "{stdout}");
    assert!(returns.iter().all(|r| r.is_finite() && *r >= 0.0 && *r <= 1000.0), "{returns:?}");
    // The same seed, the same episodes.
    let again = std::process::Command::new(bin("reed-actor"))
        .args(["eval", "--episodes", "3", "--seed", "4", "--policy"])
        .arg(&run)
        .output()
        .unwrap();
    assert_eq!(String::from_utf8_lossy(&again.stdout), stdout, "evaluation is deterministic");

    let b = Browser::start(&dir);
    b.goto(&format!("file://{}", html.display()));
    let drawn = || b.eval("return window.player.framesDrawn;", json!([])).as_u64().unwrap_or(0);
    wait_until("the player to draw", Duration::from_secs(30), || drawn() > 10);
    assert_eq!(b.eval("return window.errors;", json!([])), json!([]), "no script errors");
    // Some pixels are not the sky or the floor: the walker is drawn.
    let colours = b.eval(
        "const c = document.getElementById('view'); const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
         const s = new Set(); for (let i = 0; i < d.length; i += 4 * 97) s.add(d[i] + ',' + d[i+1] + ',' + d[i+2]); return s.size;",
        json!([]),
    );
    assert!(colours.as_u64().unwrap() > 20, "{colours}");
    let shown = |k: &str| b.eval(&format!("return document.getElementById('{k}').textContent;"), json!([]));
    assert_eq!(shown("ep-return").as_str().unwrap(), format!("{:.1}", returns[0]));
    b.press(keys::RIGHT);
    wait_until("episode 2", Duration::from_secs(5), || shown("ep-n") == "2");
    assert_eq!(shown("ep-return").as_str().unwrap(), format!("{:.1}", returns[1]));
    // Play a second, then pause.
    std::thread::sleep(Duration::from_secs(2));
    b.press(" ");
    std::thread::sleep(Duration::from_millis(300));
    let (s1, _) = (shown("step"), std::thread::sleep(Duration::from_millis(500)));
    assert_eq!(shown("step"), s1, "paused");
    let png = b.screenshot_png();
    let shots = std::env::var("REED_SCREENSHOTS").map_or(dir.clone(), |d| root().join(d));
    std::fs::write(shots.join("policy-player-walker-walk.png"), png).unwrap();
}
