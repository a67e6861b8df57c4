//! Atomic file writing: every file the tool writes goes to a temporary name
//! in the same folder and is renamed over the target only when complete, so
//! an interrupted or failed run never leaves a half-written file and never
//! destroys an existing one. Folders written as a whole (svMultiPhysics
//! folders, model directories, subjects, cached templates) go the same way
//! through [`write_dir_atomically`].

use std::fs::{self, File};
use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::base::error::{Error, Result};

/// Runs `write` on a temporary file next to `path`, syncs it, then renames it
/// over `path`; on any error the temporary file is removed and `path` is untouched.
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut File) -> io::Result<()>,
) -> Result<()> {
    let tmp = temp_path(path)?;
    let result = (|| {
        let mut file = File::create(&tmp)?;
        write(&mut file)?;
        file.sync_all()?;
        drop(file);
        fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

/// [`write_atomically`] for a byte buffer.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomically(path, |f| io::Write::write_all(f, bytes))
}

/// A test of an existing folder before [`ExistingDir::Replace`] replaces it:
/// an error refuses.
pub type DirCheck<'a> = &'a dyn Fn(&Path) -> Result<()>;

/// What [`write_dir_atomically`] does with a destination folder that exists
/// when the new content is complete.
#[derive(Clone, Copy)]
pub enum ExistingDir<'a> {
    /// An empty folder is replaced; a non-empty one is an error, so nothing
    /// is ever overwritten.
    RefuseNonEmpty,
    /// The folder is replaced. `check`, when given, runs on the existing
    /// folder first and may refuse (its error is returned). The old folder is
    /// moved aside to `.old-<name>`, the new one renamed into place, then the
    /// old one removed (it is put back if the rename fails).
    Replace { check: Option<DirCheck<'a>> },
    /// Several processes or threads may write the same folder at once: the
    /// temporary folder is per writer, and if the rename fails while `complete(dir)`
    /// holds, another writer won: theirs is kept, ours dropped, no error.
    KeepIfComplete(&'a dyn Fn(&Path) -> bool),
}

/// Writes the folder `dir` as a whole: creates its parent, runs `write` on a
/// fresh temporary sibling folder, then moves the result into place as
/// `existing` says. The temporary folder is `.tmp-<name>` (so the next run
/// clears what a killed one left), or `.tmp-<pid>-<n>-<name>` for
/// [`ExistingDir::KeepIfComplete`]. On any error it is removed and `dir` is
/// left as it was.
pub fn write_dir_atomically<T>(
    dir: &Path,
    existing: ExistingDir<'_>,
    write: impl FnOnce(&Path) -> Result<T>,
) -> Result<T> {
    let tmp = match existing {
        ExistingDir::KeepIfComplete(_) => {
            // Per process and per call: threads of one process may write
            // the same folder at once too (a sweep's templates beside a
            // test's).
            static WRITER: AtomicU64 = AtomicU64::new(0);
            let n = WRITER.fetch_add(1, Ordering::Relaxed);
            sibling(dir, &format!(".tmp-{}-{n}-", std::process::id()))?
        }
        _ => sibling(dir, ".tmp-")?,
    };
    if let Some(parent) = tmp.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    }
    let result = fs::create_dir(&tmp)
        .map_err(|e| Error::io(&tmp, e))
        .and_then(|()| write(&tmp))
        .and_then(|value| place_dir(&tmp, dir, existing).map(|()| value));
    if result.is_err() && tmp.exists() {
        let _ = fs::remove_dir_all(&tmp);
    }
    result
}

/// `<prefix><name>` next to `dir`.
fn sibling(dir: &Path, prefix: &str) -> Result<PathBuf> {
    let name = dir.file_name().ok_or_else(|| {
        Error::Invalid(format!(
            "cannot write {}: the path has no folder name",
            dir.display()
        ))
    })?;
    Ok(dir.with_file_name(format!("{prefix}{}", name.to_string_lossy())))
}

/// Moves the complete folder `tmp` to `dir` (see [`ExistingDir`]).
fn place_dir(tmp: &Path, dir: &Path, existing: ExistingDir<'_>) -> Result<()> {
    match existing {
        ExistingDir::RefuseNonEmpty => {
            if dir.exists() {
                let mut entries = fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
                if entries.next().is_some() {
                    return Err(Error::Invalid(format!(
                        "cannot write {}: the folder exists and is not empty (it is never overwritten)",
                        dir.display()
                    )));
                }
                fs::remove_dir(dir).map_err(|e| Error::io(dir, e))?;
            }
            fs::rename(tmp, dir).map_err(|e| Error::io(dir, e))
        }
        ExistingDir::Replace { check } => {
            if !dir.exists() {
                return fs::rename(tmp, dir).map_err(|e| Error::io(dir, e));
            }
            if let Some(check) = check {
                check(dir)?;
            }
            let old = sibling(dir, ".old-")?;
            if old.exists() {
                fs::remove_dir_all(&old).map_err(|e| Error::io(&old, e))?;
            }
            fs::rename(dir, &old).map_err(|e| Error::io(dir, e))?;
            if let Err(e) = fs::rename(tmp, dir) {
                let _ = fs::rename(&old, dir);
                return Err(Error::io(dir, e));
            }
            fs::remove_dir_all(&old).map_err(|e| Error::io(&old, e))
        }
        ExistingDir::KeepIfComplete(complete) => match fs::rename(tmp, dir) {
            Ok(()) => Ok(()),
            Err(_) if complete(dir) => {
                let _ = fs::remove_dir_all(tmp);
                Ok(())
            }
            Err(e) => Err(Error::io(dir, e)),
        },
    }
}

/// `.<name>.tmp-<pid>-<n>` in the same directory (rename is atomic only
/// within one file system).
fn temp_path(path: &Path) -> Result<PathBuf> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let name = path.file_name().ok_or_else(|| {
        Error::Invalid(format!(
            "cannot write {}: the path has no file name",
            path.display()
        ))
    })?;
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    Ok(path.with_file_name(format!(
        ".{}.tmp-{}-{n}",
        name.to_string_lossy(),
        std::process::id()
    )))
}

/// The files under `dir` (paths relative to it, sorted) for which `known`
/// is false: what someone other than the writer put there. Used before a
/// folder is replaced or written into, so that nothing a user put in an
/// output folder is silently lost.
pub fn unknown_files(dir: &Path, known: &dyn Fn(&Path) -> bool) -> Result<Vec<PathBuf>> {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in fs::read_dir(&d).map_err(|e| Error::io(&d, e))? {
            let path = e.map_err(|e| Error::io(&d, e))?.path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let rel = path.strip_prefix(dir).unwrap_or(&path).to_path_buf();
                if !known(&rel) {
                    found.push(rel);
                }
            }
        }
    }
    found.sort();
    Ok(found)
}

/// Refuses to write into or replace `dir` when it holds files `known`
/// does not account for (the error lists a few of them).
pub fn refuse_unknown_files(dir: &Path, known: &dyn Fn(&Path) -> bool, what: &str) -> Result<()> {
    if !dir.is_dir() {
        return Ok(());
    }
    let unknown = unknown_files(dir, known)?;
    if unknown.is_empty() {
        return Ok(());
    }
    let shown: Vec<String> = unknown
        .iter()
        .take(3)
        .map(|p| p.display().to_string())
        .collect();
    Err(Error::Invalid(format!(
        "{}: the folder holds {} file(s) that {what} did not write ({}{}); it is never overwritten: move them or choose another output folder",
        dir.display(),
        unknown.len(),
        shown.join(", "),
        if unknown.len() > 3 { ", ..." } else { "" }
    )))
}

/// Refuses an output that is one of the inputs: the same path, or another
/// name (a hard or symbolic link) of the same file. Writing it would
/// replace what the command reads.
pub fn refuse_input_as_output(inputs: &[&Path], output: &Path) -> Result<()> {
    use std::os::unix::fs::MetadataExt;
    let Ok(out) = fs::metadata(output) else {
        return Ok(()); // not there yet: nothing to lose
    };
    for input in inputs {
        let same = fs::metadata(input).is_ok_and(|i| i.dev() == out.dev() && i.ino() == out.ino());
        if same {
            return Err(Error::Invalid(format!(
                "{}: this output is the input {} (the same file), which it would overwrite: write to another file",
                output.display(),
                input.display()
            )));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Eight threads of one process writing the same cache folder at once
    /// (slowly, so they overlap): every one succeeds, the folder is one
    /// writer's whole content, and no temporary folder is left.
    #[test]
    fn threads_writing_one_folder_keep_one_complete_copy() {
        let root = tempfile::tempdir().unwrap();
        let dir = root.path().join("entry");
        let complete = |d: &Path| d.join("b").is_file();
        std::thread::scope(|s| {
            for t in 0..8u8 {
                let dir = &dir;
                s.spawn(move || {
                    write_dir_atomically(dir, ExistingDir::KeepIfComplete(&complete), |tmp| {
                        write_atomic(&tmp.join("a"), &[t])?;
                        std::thread::sleep(std::time::Duration::from_millis(20));
                        write_atomic(&tmp.join("b"), &[t])
                    })
                    .unwrap()
                });
            }
        });
        let (a, b) = (
            fs::read(dir.join("a")).unwrap(),
            fs::read(dir.join("b")).unwrap(),
        );
        assert_eq!(a, b, "one writer's files");
        let left: Vec<_> = fs::read_dir(root.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(left, vec![std::ffi::OsString::from("entry")]);
    }
}
