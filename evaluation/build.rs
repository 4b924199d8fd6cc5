//! Bakes the libtorch folder that torch-sys found into the binaries' rpath, so
//! `rwm` finds libtorch at run time without LD_LIBRARY_PATH.
fn main() {
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
}
