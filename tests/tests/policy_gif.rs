//! `reed-actor eval --gif` on a finished tiny run: the episodes drawn without a browser into
//! an animated GIF, read back here with the `gif` crate's decoder — its size, its frame
//! count and delays (real time), a walker that moves, drawn over the sky and the floor.

use reed_tests::{bin, scratch};

/// The composited frames (RGBA, each the whole canvas as a viewer shows it) and their delays.
fn decode(path: &std::path::Path) -> (u16, u16, gif::Repeat, Vec<Vec<u8>>, Vec<u16>) {
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut d = opts.read_info(std::fs::File::open(path).unwrap()).unwrap();
    let (w, h) = (d.width(), d.height());
    let repeat = d.repeat();
    let mut canvas = vec![0u8; 4 * w as usize * h as usize];
    let (mut frames, mut delays) = (Vec::new(), Vec::new());
    while let Some(f) = d.read_next_frame().unwrap() {
        assert_eq!(f.dispose, gif::DisposalMethod::Keep, "each frame draws over the last");
        assert!(f.left + f.width <= w && f.top + f.height <= h, "a frame inside the canvas");
        for y in 0..f.height as usize {
            for x in 0..f.width as usize {
                let s = 4 * (y * f.width as usize + x);
                if f.buffer[s + 3] == 0 {
                    continue; // transparent: the last frame's pixel shows
                }
                let c = 4 * ((f.top as usize + y) * w as usize + f.left as usize + x);
                canvas[c..c + 4].copy_from_slice(&f.buffer[s..s + 4]);
            }
        }
        frames.push(canvas.clone());
        delays.push(f.delay);
    }
    (w, h, repeat, frames, delays)
}

/// The walker's pixels: its warm brown, a colour the blue sky and floor never have.
fn body(frame: &[u8]) -> Vec<usize> {
    frame.chunks_exact(4).enumerate().filter(|(_, p)| p[0] as i32 > p[2] as i32 + 30).map(|(i, _)| i).collect()
}

#[test]
fn a_trained_policy_is_drawn_into_an_animated_gif() {
    let dir = scratch("policy_gif");
    // A finished tiny run to watch.
    let run = reed_tests::train(&dir, "tiny/walker-walk/sac", "watch");
    let eval = |extra: &[&str]| {
        std::process::Command::new(bin("reed-actor"))
            .args(["eval", "--episodes", "2", "--seed", "4", "--policy"])
            .arg(&run)
            .args(extra)
            .output()
            .unwrap()
    };
    let path = dir.join("episodes.gif");
    let p = path.to_str().unwrap();
    let t0 = std::time::Instant::now();
    let out = eval(&["--gif", p, "--gif-episodes", "2,1", "--gif-size", "200x150", "--gif-seconds", "5"]);
    let took = t0.elapsed();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stderr}");
    eprintln!("{stdout}{stderr}(eval and GIF in {:.1} s)", took.as_secs_f64());
    // walker-walk: 40 control steps a second, a frame every 2nd (the default), 5 s of each of
    // the two episodes: steps 0, 2, …, 198.
    let want = 2 * 100;
    assert!(
        stderr.contains(&format!("(200x150, {want} frames of episodes 2,1, every 2 steps at 20 frames/s")),
        "{stderr}"
    );
    // The GIF does not change the episodes.
    assert_eq!(String::from_utf8_lossy(&eval(&[]).stdout), stdout, "the same episodes with and without --gif");

    let bytes = std::fs::metadata(&path).unwrap().len();
    let (w, h, repeat, frames, delays) = decode(&path);
    assert_eq!((w, h), (200, 150));
    assert_eq!(repeat, gif::Repeat::Infinite);
    assert_eq!(frames.len(), want);
    // 50 ms a frame (real time), the last of each episode held a second longer.
    for (i, d) in delays.iter().enumerate() {
        assert_eq!(*d, if i % 100 == 99 { 105 } else { 5 }, "frame {i}'s delay");
    }
    // The background: sky above, blue; the body is drawn over it where the camera looks.
    let px = |f: &[u8], x: usize, y: usize| {
        let k = 4 * (y * w as usize + x);
        [f[k], f[k + 1], f[k + 2]]
    };
    for f in [&frames[0], &frames[150]] {
        let sky = px(f, 3, 3);
        assert!(sky[2] > sky[0] + 40, "the sky is blue: {sky:?}");
        let b = body(f);
        assert!(b.len() > 50, "the walker's pixels: {}", b.len());
        let mean_x = b.iter().map(|i| (i % w as usize) as f64).sum::<f64>() / b.len() as f64;
        assert!((mean_x - 100.0).abs() < 40.0, "the walker near the middle, where the camera follows it: x {mean_x}");
        // The body region differs from the background colour beside it (same rows, left edge).
        let diff = b.iter().filter(|&&i| px(f, i % w as usize, i / w as usize) != px(f, 0, i / w as usize)).count();
        assert_eq!(diff, b.len());
    }
    // It moves: the frames differ above the progress bar, and the body's pixels change.
    let above_bar = |f: &Vec<u8>| f[..4 * w as usize * (h as usize - 4)].to_vec();
    let distinct: std::collections::BTreeSet<Vec<u8>> = frames.iter().map(above_bar).collect();
    assert!(distinct.len() > frames.len() / 2, "{} distinct frames of {}", distinct.len(), frames.len());
    let moved = (1..frames.len()).filter(|&i| body(&frames[i]) != body(&frames[i - 1])).count();
    assert!(moved > frames.len() / 2, "the body moved in {moved} of {} frames", frames.len());
    eprintln!("GIF: {} frames {w}x{h}, {bytes} bytes, {} distinct", frames.len(), distinct.len());

    // Asking for what is not there is refused, naming the option.
    let bad = eval(&["--gif", p, "--gif-episodes", "3"]);
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("--gif-episodes 3"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    let bad = eval(&["--gif", p, "--gif-size", "4x4"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("16..=4096"), "{}", String::from_utf8_lossy(&bad.stderr));
    let bad = eval(&["--gif-size", "100x100"]);
    assert!(!bad.status.success(), "--gif-size without --gif");
    std::fs::remove_dir_all(&dir).ok();
}
