//! The `chdmesh` binary: parse arguments, run, map errors to an exit code.
use std::process::ExitCode;

fn main() -> ExitCode {
    chdmesh::ffi::torch_ops::keep_freed_memory();
    match chdmesh::cli::run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!(
                "chdmesh: error: {}",
                chdmesh::cli::with_flags(&format!("{e:#}"))
            );
            ExitCode::from(1)
        }
    }
}
