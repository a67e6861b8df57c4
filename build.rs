// Build script: embeds an rpath to the pinned libtorch so that binaries and
// `cargo test` find libtorch_cpu.so without LD_LIBRARY_PATH (see
// ../shared/reference/toolchain.md). The C++ shims behind the cxx bridges
// (CGAL, TetGen) are compiled here as they arrive.
fn main() {
    if let Ok(lib_dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib_dir}");
    }
    println!("cargo:rerun-if-changed=build.rs");

    // TetGen 1.5.0 (Debian libtet1.5-dev) behind a cxx bridge: src/ffi/tetgen.rs.
    // The library was built with TETLIBRARY, the header has it commented out.
    cxx_build::bridge("src/ffi/tetgen.rs")
        .file("cpp/tetgen_shim.cc")
        .include(".")
        .flag("-std=c++17")
        .flag("-O2")
        .define("TETLIBRARY", None)
        .compile("chdmesh_tetgen_shim");
    println!("cargo:rustc-link-lib=tet");
    println!("cargo:rerun-if-changed=src/ffi/tetgen.rs");
    println!("cargo:rerun-if-changed=cpp/tetgen_shim.h");
    println!("cargo:rerun-if-changed=cpp/tetgen_shim.cc");
    println!("cargo:rerun-if-changed=cpp/forked.h");

    cgal();
    mesh3();
    torch_ops();
}

/// FNV-1a over the inputs of one C++ library: when it matches the stamp
/// beside the library in OUT_DIR, the library is not rebuilt. cc always
/// recompiles everything a build script asks for, and a CGAL translation
/// unit costs 10-60 s, so a change to one bridge must not rebuild the others.
fn inputs_hash(files: &[&str], salt: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h = (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3);
        }
    };
    eat(salt.as_bytes());
    for f in files {
        eat(f.as_bytes());
        eat(&std::fs::read(f).unwrap_or_else(|e| panic!("reading {f}: {e}")));
    }
    format!("{h:016x}")
}

fn out_dir() -> std::path::PathBuf {
    std::path::PathBuf::from(std::env::var("OUT_DIR").expect("OUT_DIR"))
}

/// A cache of built C++ libraries shared by every build of this profile:
/// `clippy` runs the build script under another fingerprint, so with
/// another OUT_DIR, and would otherwise compile every CGAL unit again
/// (minutes). OUT_DIR is `<target>/<profile>/build/chdmesh-<hash>/out`.
fn shared_cache() -> Option<std::path::PathBuf> {
    out_dir().ancestors().nth(3).map(|p| p.join("cpp-cache"))
}

/// Links `lib<name>.a` when a library of the same inputs was built before,
/// in this OUT_DIR or in the [`shared_cache`] (true); else returns false
/// and the caller compiles it.
fn reuse_library(name: &str, stamp: &str) -> bool {
    let out = out_dir();
    let lib = out.join(format!("lib{name}.a"));
    let stamp_file = out.join(format!("{name}.stamp"));
    let same = std::fs::read_to_string(&stamp_file).is_ok_and(|s| s == stamp);
    let cached = shared_cache().map(|c| c.join(format!("lib{name}-{stamp}.a")));
    let found = if same && lib.is_file() {
        true
    } else if let Some(c) = cached.filter(|c| c.is_file()) {
        std::fs::copy(&c, &lib).is_ok() && std::fs::write(&stamp_file, stamp).is_ok()
    } else {
        false
    };
    if found {
        println!("cargo:rustc-link-search=native={}", out.display());
        println!("cargo:rustc-link-lib=static={name}");
        println!("cargo:rustc-link-lib=stdc++");
    }
    found
}

/// Records the stamp of a library just built, and puts a copy in the
/// [`shared_cache`] (written under a temporary name, then renamed, so a
/// concurrent build never links half a file).
fn save_stamp(name: &str, stamp: &str) {
    let out = out_dir();
    std::fs::write(out.join(format!("{name}.stamp")), stamp).expect("writing the stamp");
    if let Some(cache) = shared_cache() {
        let tmp = cache.join(format!(".lib{name}-{stamp}.a.{}", std::process::id()));
        let done = std::fs::create_dir_all(&cache).is_ok()
            && std::fs::copy(out.join(format!("lib{name}.a")), &tmp).is_ok()
            && std::fs::rename(&tmp, cache.join(format!("lib{name}-{stamp}.a"))).is_ok();
        if !done {
            let _ = std::fs::remove_file(&tmp);
        }
    }
}

/// CGAL Mesh_3 (multi-label implicit domains) behind its own bridge,
/// src/ffi/cgal_mesh3.rs, in its own library: the heaviest translation unit.
fn mesh3() {
    println!("cargo:rustc-link-lib=gmp");
    println!("cargo:rustc-link-lib=mpfr");
    let files = [
        "src/ffi/cgal_mesh3.rs",
        "cpp/cgal_mesh3.h",
        "cpp/forked.h",
        "cpp/cgal_mesh3.cc",
    ];
    for f in files {
        println!("cargo:rerun-if-changed={f}");
    }
    let stamp = inputs_hash(&files, "mesh3 v1 -O2 -frounding-math");
    if reuse_library("chdmesh_mesh3", &stamp) {
        return;
    }
    cxx_build::bridge("src/ffi/cgal_mesh3.rs")
        .file("cpp/cgal_mesh3.cc")
        .include(".")
        .std("c++17")
        .opt_level(2)
        .debug(false)
        .flag_if_supported("-frounding-math")
        .define("NDEBUG", None)
        .define("CGAL_NDEBUG", None)
        .compile("chdmesh_mesh3");
    save_stamp("chdmesh_mesh3", &stamp);
}

/// CGAL 5.5 (Debian libcgal-dev, header-only) behind a cxx bridge:
/// src/ffi/cgal.rs. Each .cc is a heavy translation unit (10-30 s, up to 1.3 GB):
/// always -O2 (debug builds of CGAL run 30-40x slower), NDEBUG/CGAL_NDEBUG
/// defined by hand, -frounding-math for the filtered exact predicates.
fn cgal() {
    let files = [
        "cpp/cgal_intersect.cc",
        "cpp/cgal_remesh.cc",
        "cpp/cgal_repair.cc",
    ];
    println!("cargo:rustc-link-lib=gmp");
    println!("cargo:rustc-link-lib=mpfr");
    println!("cargo:rerun-if-changed=src/ffi/cgal.rs");
    println!("cargo:rerun-if-changed=cpp/cgal_common.h");
    for f in files {
        println!("cargo:rerun-if-changed={f}");
    }
    let inputs: Vec<&str> = ["src/ffi/cgal.rs", "cpp/cgal_common.h"]
        .into_iter()
        .chain(files)
        .collect();
    let stamp = inputs_hash(&inputs, "cgal v1 -O2 -frounding-math eigen");
    if reuse_library("chdmesh_cgal_shim", &stamp) {
        return;
    }
    cxx_build::bridge("src/ffi/cgal.rs")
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
    save_stamp("chdmesh_cgal_shim", &stamp);
}

/// A few ATen ops called directly (src/ffi/torch_ops.rs), compiled against the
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
