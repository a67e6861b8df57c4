// Build script: embeds an rpath to the pinned libtorch so that binaries and
// `cargo test` find libtorch_cpu.so without LD_LIBRARY_PATH (see
// ../shared/reference/toolchain.md). The C++ shims behind the cxx bridges
// (CGAL, TetGen) are compiled here as they arrive.
fn main() {
    if let Ok(lib_dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib_dir}");
    }
    println!("cargo:rerun-if-changed=build.rs");

    // TetGen 1.5.0 (Debian libtet1.5-dev) behind a cxx bridge: src/tetgen.rs.
    // The library was built with TETLIBRARY, the header has it commented out.
    cxx_build::bridge("src/tetgen.rs")
        .file("cpp/tetgen_shim.cc")
        .include(".")
        .flag("-std=c++17")
        .flag("-O2")
        .define("TETLIBRARY", None)
        .compile("chdmesh_tetgen_shim");
    println!("cargo:rustc-link-lib=tet");
    println!("cargo:rerun-if-changed=src/tetgen.rs");
    println!("cargo:rerun-if-changed=cpp/tetgen_shim.h");
    println!("cargo:rerun-if-changed=cpp/tetgen_shim.cc");

    cgal();
    torch_ops();
}

/// CGAL 5.5 (Debian libcgal-dev, header-only) behind a cxx bridge:
/// src/cgal.rs. Each .cc is a heavy translation unit (10-30 s, up to 1.3 GB):
/// always -O2 (debug builds of CGAL run 30-40x slower), NDEBUG/CGAL_NDEBUG
/// defined by hand, -frounding-math for the filtered exact predicates.
fn cgal() {
    let files = [
        "cpp/cgal_intersect.cc",
        "cpp/cgal_remesh.cc",
        "cpp/cgal_repair.cc",
    ];
    cxx_build::bridge("src/cgal.rs")
        .files(files)
        .include(".")
        .include("/usr/include/eigen3")
        .std("c++17")
        .opt_level(2)
        .debug(false)
        .flag_if_supported("-frounding-math")
        .define("NDEBUG", None)
        .define("CGAL_NDEBUG", None)
        .define("CGAL_EIGEN3_ENABLED", None)
        .compile("chdmesh_cgal_shim");
    println!("cargo:rustc-link-lib=gmp");
    println!("cargo:rustc-link-lib=mpfr");
    println!("cargo:rerun-if-changed=src/cgal.rs");
    println!("cargo:rerun-if-changed=cpp/cgal_common.h");
    for f in files {
        println!("cargo:rerun-if-changed={f}");
    }
}

/// A few ATen ops called directly (src/torch_ops.rs), compiled against the
/// pinned libtorch's headers (C++20, the wheel's new C++ ABI).
fn torch_ops() {
    let Ok(lib_dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") else {
        panic!("DEP_TCH_LIBTORCH_LIB is not set: torch-sys did not report its libtorch");
    };
    let include = std::path::Path::new(&lib_dir).join("../include");
    cc::Build::new()
        .cpp(true)
        .file("cpp/torch_ops.cc")
        .include(&include)
        .include(include.join("torch/csrc/api/include"))
        .std("c++20")
        .opt_level(2)
        .debug(false)
        .define("_GLIBCXX_USE_CXX11_ABI", "1")
        .warnings(false)
        .compile("chdmesh_torch_ops");
    println!("cargo:rerun-if-changed=cpp/torch_ops.cc");
}
