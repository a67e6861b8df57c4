//! The bad-input corpus (`tests/corpus/make_corpus.py`: every reader and
//! command, each case with its expected outcome) run against the release
//! binary under `/usr/bin/time -v`: no panic, no signal, no abort, the
//! expected exit code and message, the user's files untouched, and no run
//! over 2 GB of resident memory.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use serde::Deserialize;

use crate::util::{BIN, DEFAULT_MODEL};

/// The most resident memory any case may use (kB, as `time -v` prints it).
const MAX_RSS_KB: u64 = 2 * 1024 * 1024;

#[derive(Deserialize)]
struct Case {
    name: String,
    reader: String,
    command: String,
    args: Vec<String>,
    exit: i32,
    stderr: Vec<String>,
    #[serde(default)]
    once: Vec<String>,
    #[serde(default)]
    stdout_closed: bool,
    #[serde(default)]
    keep: Vec<String>,
    #[serde(default)]
    exists: Vec<String>,
    /// Paths the case must not leave behind (a refused command writes nothing).
    #[serde(default)]
    absent: Vec<String>,
}

/// What one run did.
struct Outcome {
    exit: Option<i32>,
    stderr: String,
    rss_kb: u64,
    signal: Option<String>,
}

fn corpus() -> (tempfile::TempDir, Vec<Case>) {
    let dir = tempfile::tempdir().unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus/make_corpus.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(dir.path())
        .output()
        .expect("run python3");
    assert!(
        out.status.success(),
        "{}: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let cases = serde_json::from_slice(&fs::read(dir.path().join("cases.json")).unwrap()).unwrap();
    (dir, cases)
}

fn expand(arg: &str, dir: &Path) -> String {
    arg.replace("{dir}", &dir.display().to_string())
        .replace("{model}", DEFAULT_MODEL)
}

/// Runs one case under `/usr/bin/time -v`, its report in `report`.
fn run(case: &Case, dir: &Path, report: &Path) -> Outcome {
    let mut cmd = Command::new("/usr/bin/time");
    cmd.arg("-v").arg("-o").arg(report).arg(BIN);
    cmd.args(case.args.iter().map(|a| expand(a, dir)));
    cmd.stdin(Stdio::null()).stderr(Stdio::piped());
    cmd.stdout(if case.stdout_closed {
        Stdio::piped()
    } else {
        Stdio::null()
    });
    let mut child = cmd
        .spawn()
        .expect("run /usr/bin/time (Debian package `time`)");
    // The reader of a closed stdout has gone before the first write.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let time = fs::read_to_string(report).unwrap_or_default();
    let field = |name: &str| {
        time.lines()
            .find_map(|l| l.trim().strip_prefix(name).map(|v| v.trim().to_string()))
    };
    Outcome {
        exit: out.status.code(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        rss_kb: field("Maximum resident set size (kbytes):")
            .and_then(|v| v.parse().ok())
            .unwrap_or(u64::MAX),
        signal: field("Command terminated by signal"),
    }
}

/// Everything wrong with `got` for `case` (empty when it ended as expected).
fn faults(case: &Case, got: &Outcome, before: &[(PathBuf, Vec<u8>)], dir: &Path) -> Vec<String> {
    let mut f = Vec::new();
    if let Some(s) = &got.signal {
        f.push(format!("killed by signal {s}"));
    }
    if got.stderr.contains("panicked") || got.stderr.contains("RUST_BACKTRACE") {
        f.push("panicked".into());
    }
    if got.exit != Some(case.exit) {
        f.push(format!("exit {:?}, expected {}", got.exit, case.exit));
    }
    if got.rss_kb > MAX_RSS_KB {
        f.push(format!("{} MB resident", got.rss_kb / 1024));
    }
    let lower = got.stderr.to_lowercase();
    for want in &case.stderr {
        if !lower.contains(&expand(want, dir).to_lowercase()) {
            f.push(format!("stderr lacks '{want}'"));
        }
    }
    for want in &case.once {
        let n = got.stderr.matches(want.as_str()).count();
        if n != 1 {
            f.push(format!("stderr holds '{want}' {n} times, not once"));
        }
    }
    for (path, bytes) in before {
        if fs::read(path).ok().as_ref() != Some(bytes) {
            f.push(format!("{} was changed or removed", path.display()));
        }
    }
    for rel in &case.exists {
        if !dir.join(rel).is_file() {
            f.push(format!("{rel} was not written"));
        }
    }
    for rel in &case.absent {
        if dir.join(rel).exists() {
            f.push(format!("{rel} was left behind"));
        }
    }
    f
}

#[test]
fn every_bad_input_ends_as_its_case_says() {
    let (tmp, cases) = corpus();
    let dir = tmp.path();
    let mut per_reader: BTreeMap<&str, usize> = BTreeMap::new();
    let mut per_command: BTreeMap<&str, usize> = BTreeMap::new();
    let mut failed = Vec::new();
    let mut peak = (0u64, "");
    for (i, case) in cases.iter().enumerate() {
        *per_reader.entry(&case.reader).or_default() += 1;
        *per_command.entry(&case.command).or_default() += 1;
        let before: Vec<(PathBuf, Vec<u8>)> = case
            .keep
            .iter()
            .map(|rel| (dir.join(rel), fs::read(dir.join(rel)).unwrap()))
            .collect();
        let got = run(case, dir, &dir.join(format!("time-{i}.txt")));
        if got.rss_kb > peak.0 {
            peak = (got.rss_kb, &case.name);
        }
        let f = faults(case, &got, &before, dir);
        if !f.is_empty() {
            let tail: String = got
                .stderr
                .chars()
                .rev()
                .take(400)
                .collect::<Vec<_>>()
                .into_iter()
                .rev()
                .collect();
            failed.push(format!(
                "{}: {} [stderr: {}]",
                case.name,
                f.join("; "),
                tail.trim()
            ));
        }
    }
    eprintln!(
        "corpus: {} cases; per reader {per_reader:?}; per command {per_command:?}; peak RSS {} MB ({})",
        cases.len(),
        peak.0 / 1024,
        peak.1
    );
    assert!(
        cases.len() >= 100,
        "the corpus shrank to {} cases",
        cases.len()
    );
    assert!(
        failed.is_empty(),
        "{} of {} cases failed:\n{}",
        failed.len(),
        cases.len(),
        failed.join("\n")
    );
}
