//! deploy/bundle-actor.sh: the tarball an actor host needs, and nothing of the build tree.
//! Unpacked in a fresh directory, its reed-actor finds MuJoCo through its `$ORIGIN` rpath and
//! steps a task with the build tree's `third_party/` hidden (a tmpfs mounted over it in a
//! mount namespace of the test's own, so the other tests still see it).

use std::process::Command;

use reed_tests::{bin, root, scratch};

#[test]
fn the_bundle_runs_from_anywhere_without_the_build_tree() {
    let dir = scratch("actor_bundle");
    let tarball = dir.join("reed-actor.tar.gz");
    let made = Command::new(root().join("deploy/bundle-actor.sh"))
        .args(["--binary", bin("reed-actor").to_str().unwrap(), "--out", tarball.to_str().unwrap()])
        .args(["--task", root().join("examples/tasks/reacher/reacher.toml").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(made.status.success(), "bundle-actor.sh: {}", String::from_utf8_lossy(&made.stderr));
    let size = std::fs::metadata(&tarball).unwrap().len();
    let host = dir.join("elsewhere");
    std::fs::create_dir_all(&host).unwrap();
    assert!(Command::new("tar").arg("-C").arg(&host).arg("-xzf").arg(&tarball).status().unwrap().success());
    let unpacked = std::fs::read_dir(&host).unwrap().next().unwrap().unwrap().path();
    let actor = unpacked.join("bin/reed-actor");

    let elf = Command::new("readelf").arg("-d").arg(&actor).output().unwrap();
    let elf = String::from_utf8_lossy(&elf.stdout);
    assert!(elf.contains("Library runpath: [$ORIGIN/../lib]"), "{elf}");
    assert!(!elf.contains(root().to_str().unwrap()), "no path into the build tree: {elf}");
    let ldd = Command::new("ldd").arg(&actor).output().unwrap();
    let ldd = String::from_utf8_lossy(&ldd.stdout).into_owned();
    let mujoco = ldd.lines().find(|l| l.contains("libmujoco")).expect("libmujoco is needed");
    assert!(mujoco.contains(unpacked.join("bin/../lib").to_str().unwrap()), "from the bundle: {mujoco}");

    // A task stepped with the build tree's third_party/ out of sight.
    let third_party = root().join("third_party");
    let script = format!(
        "mount -t tmpfs none '{}' && exec '{}' random --task cheetah-run --episodes 1",
        third_party.display(),
        actor.display()
    );
    let hidden = Command::new("unshare").args(["--mount", "sh", "-c", &script]).env_remove("LD_LIBRARY_PATH").output();
    let out = match hidden {
        Ok(o) if !String::from_utf8_lossy(&o.stderr).contains("unshare failed") => o,
        _ => {
            eprintln!("mount namespaces are not permitted here: running the bundle with third_party/ in place");
            Command::new(&actor).args(["random", "--task", "cheetah-run", "--episodes", "1"]).output().unwrap()
        }
    };
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "the bundled actor: {text}");
    assert!(text.contains("return"), "an episode's return: {text}");

    // The task file it carries steps from the bundle's own copy, with the build tree's
    // examples/ out of sight, and the README says how to name it.
    let readme = std::fs::read_to_string(unpacked.join("README.txt")).unwrap();
    assert!(readme.contains("--task file:tasks/reacher/reacher.toml"), "{readme}");
    let script = format!(
        "mount -t tmpfs none '{}' && cd '{}' && exec bin/reed-actor random --task file:tasks/reacher/reacher.toml --episodes 1",
        root().join("examples").display(),
        unpacked.display()
    );
    let out = Command::new("unshare").args(["--mount", "sh", "-c", &script]).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    if !text.contains("unshare failed") {
        assert!(out.status.success() && text.contains("return"), "the bundled task: {text}");
    }
    println!("bundle {} bytes; {}", size, text.lines().next().unwrap_or(""));
}
