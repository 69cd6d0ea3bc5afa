// Binaries find libmujoco and libtorch through rpaths, not LD_LIBRARY_PATH.
fn main() {
    for var in ["DEP_REED_MUJOCO_LIBDIR", "DEP_TCH_LIBTORCH_LIB"] {
        if let Ok(dir) = std::env::var(var) {
            println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
        }
    }
}
