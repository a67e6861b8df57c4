//! Each input is written to a file and read through the public reader, so
//! the fuzzer exercises exactly the path a user's file takes (extension
//! dispatch, gzip detection, size checks against the file's length).

use std::path::PathBuf;

/// A scratch folder of this fuzzing process (tmpfs when there is one).
pub fn scratch() -> PathBuf {
    let base = if std::path::Path::new("/dev/shm").is_dir() {
        PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    let dir = base.join(format!("chdmesh-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// `data` written to `name` in the scratch folder.
#[allow(dead_code)] // the safetensors target writes a folder of its own
pub fn input_file(name: &str, data: &[u8]) -> PathBuf {
    let path = scratch().join(name);
    std::fs::write(&path, data).expect("scratch file");
    path
}
