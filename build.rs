// Build script: embeds an rpath to the pinned libtorch so that binaries and
// `cargo test` find libtorch_cpu.so without LD_LIBRARY_PATH (see
// ../shared/reference/toolchain.md). The C++ shims behind the cxx bridges
// (CGAL, TetGen) are compiled here as they arrive.
fn main() {
    if let Ok(lib_dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib_dir}");
    }
    println!("cargo:rerun-if-changed=build.rs");
}
