// tch's build puts no rpath on the final binaries: add libtorch's (and libmujoco's, for the
// single-process driver) so `reed-learner` and the tests run without LD_LIBRARY_PATH.
fn main() {
    for var in ["DEP_TCH_LIBTORCH_LIB", "DEP_REED_MUJOCO_LIBDIR"] {
        println!("cargo::rerun-if-env-changed={var}");
        if let Ok(dir) = std::env::var(var) {
            println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
        }
    }
    // The clone the stamp was taken in: the library checks it is its own (`core::BUILD_COMMIT`).
    // Clones sharing one target directory share this script's executable: the directory it
    // was compiled in, read with `env!` as before, named the first clone for every later one,
    // whose builds all stamped that clone's commit (0b70c9e on edbb75a's and 36fd442's code,
    // 2026-12-24, docs/results/provenance.md). The variable cargo sets for each run is read.
    let dir = std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR");
    println!("cargo::rustc-env=REED_COMMIT_DIR={dir}");
    println!("cargo::rustc-env=REED_COMMIT={}", commit(std::path::Path::new(&dir)));
}

/// The commit this build is from (`-dirty-<hash>` with uncommitted changes, the hash a
/// fingerprint of `git diff HEAD`, so two dirty builds of one commit can be told apart and a
/// later commit of the same tree matched), for every run's metrics: results name the code
/// that made them.
fn commit(manifest_dir: &std::path::Path) -> String {
    // (The directory cargo runs this for, not the one it was compiled in: one build of this
    // script serves every clone that shares the target directory.)
    let root = manifest_dir.join("..");
    // A commit or `git add` moves HEAD or the index; an edit not yet added moves only the
    // sources: any of them makes the stamp be taken again.
    for f in [".git/HEAD", ".git/index", "common/src", "envs/src", "learner/src", "local/src", "teacher/src"] {
        println!("cargo::rerun-if-changed={}", root.join(f).display());
    }
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .current_dir(&root)
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let Some(head) = git(&["rev-parse", "--short=12", "HEAD"]) else { return "unknown".into() };
    let dirty = git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
    if !dirty {
        return head;
    }
    // FNV-1a over the diff: a fingerprint, not a security measure.
    let diff = git(&["diff", "HEAD"]).unwrap_or_default();
    let hash = diff.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
    format!("{head}-dirty-{:08x}", hash >> 32)
}
