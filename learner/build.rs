// tch's build puts no rpath on the final binaries: add libtorch's (and libmujoco's, for the
// single-process driver) so `reed-learner` and the tests run without LD_LIBRARY_PATH.
fn main() {
    for var in ["DEP_TCH_LIBTORCH_LIB", "DEP_REED_MUJOCO_LIBDIR"] {
        println!("cargo::rerun-if-env-changed={var}");
        if let Ok(dir) = std::env::var(var) {
            println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
        }
    }
}
