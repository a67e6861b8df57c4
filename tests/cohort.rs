//! Cohort sweeps on the shipped model: three shards merged give the single
//! run's manifest (and the same files), a run killed with SIGKILL halfway
//! resumes without redoing or duplicating subjects and leaves no partial
//! files, a failed gate fails the subjects but not the sweep, and bad
//! configs are clear errors.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use crate::util::{chdmesh, torch_rng, BIN, DEFAULT_MODEL as MODEL};
use chdmesh::cohort::{self, manifest, Shard, SweepConfig};

fn write_config(dir: &Path, out: &str, types: &[(&str, usize)], extra: &str) -> PathBuf {
    let mut s = format!("model = \"{MODEL}\"\nout = \"{out}\"\nseed = 3\n\n");
    for (t, n) in types {
        s.push_str(&format!("[[types]]\ntype = \"{t}\"\nn = {n}\n\n"));
    }
    // The templates cache the other tests of the shipped model share: a
    // template is built once per run, whichever test needs it first.
    s.push_str(&format!(
        "[template]\ncache = \"{}\"\n\n",
        concat!(env!("CARGO_MANIFEST_DIR"), "/target/conforming-cache")
    ));
    s.push_str(extra);
    let p = dir.join(format!("{out}.toml"));
    std::fs::write(&p, s).unwrap();
    p
}

/// A manifest without what legitimately differs between runs (timings).
fn without_timings(mut m: cohort::Manifest) -> cohort::Manifest {
    for r in &mut m.rows {
        r.timings = None;
    }
    m
}

fn subject_dirs(out: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(out)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn three_shards_merged_equal_one_run() {
    // The sweep runs in this process, and loading the model builds networks.
    let _rng = torch_rng();
    let tmp = tempfile::tempdir().unwrap();
    let types = [("Normal", 3), ("VSD+ToF", 2)];
    let one = SweepConfig::load(&write_config(tmp.path(), "one", &types, "")).unwrap();
    let sharded = SweepConfig::load(&write_config(tmp.path(), "sharded", &types, "")).unwrap();
    let quiet = |_: usize, _: usize| {};
    let single = cohort::run_sweep(&one, None, &quiet).unwrap();
    assert_eq!(single.generated, 5);
    assert_eq!(single.manifest.rows.len(), 5);
    assert!(
        single.manifest.rows.iter().all(|r| r.passed),
        "{:?}",
        single.manifest.rows
    );

    for i in 0..3 {
        let r = cohort::run_sweep(&sharded, Some(Shard { index: i, count: 3 }), &quiet).unwrap();
        assert_eq!(r.manifest.shard, Some((i, 3)));
        assert!(r.contact_sheet.is_none(), "shards leave the sheet to merge");
    }
    // A merge with a shard missing is refused, naming what is there.
    std::fs::rename(
        sharded.out.join("manifest.shard-1-of-3.json"),
        tmp.path().join("held.json"),
    )
    .unwrap();
    let err = cohort::merge(&sharded).unwrap_err().to_string();
    assert!(err.contains("expected shards 0..3"), "{err}");
    std::fs::rename(
        tmp.path().join("held.json"),
        sharded.out.join("manifest.shard-1-of-3.json"),
    )
    .unwrap();

    let (merged, sheet) = cohort::merge(&sharded).unwrap();
    assert_eq!(
        without_timings(merged.clone()),
        without_timings(single.manifest.clone())
    );
    let on_disk = manifest::read(&sharded.out.join("manifest.json")).unwrap();
    assert_eq!(on_disk, merged);
    // The same files: the subjects do not depend on threads or shards.
    assert_eq!(subject_dirs(&one.out), subject_dirs(&sharded.out));
    for r in &single.manifest.rows {
        for f in ["surfaces.vtp", "volume.vtu", "labels.nii.gz"] {
            let a = std::fs::read(one.out.join(&r.subject).join(f)).unwrap();
            let b = std::fs::read(sharded.out.join(&r.subject).join(f)).unwrap();
            assert!(
                a == b,
                "{}/{f} differs between the single run and the shards",
                r.subject
            );
        }
    }
    // The contact sheet: written by both, identical pixels.
    let a = std::fs::read(single.contact_sheet.unwrap()).unwrap();
    let b = std::fs::read(sheet.unwrap()).unwrap();
    assert_eq!(&a[1..4], b"PNG");
    assert!(a == b, "contact sheets differ");
    // CSV: a header and one row per subject.
    let csv = std::fs::read_to_string(one.out.join("manifest.csv")).unwrap();
    assert_eq!(csv.lines().count(), 6);
    assert!(
        csv.lines()
            .nth(1)
            .unwrap()
            .starts_with("Normal_0000,Normal,0,true,"),
        "{csv}"
    );
}

#[test]
fn sigkill_halfway_then_resume_finishes_every_subject_once() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg_path = write_config(
        tmp.path(),
        "killed",
        &[("Normal", 4), ("VSD", 4)],
        "[outputs]\ncontact_sheet = false\n",
    );
    let out = tmp.path().join("killed");
    let mut child = Command::new(BIN)
        .args(["cohort", cfg_path.to_str().unwrap(), "--threads", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Kill once some subjects are finished (their record is the last file
    // written); a sweep that ends first fails the test below.
    let finished = |out: &Path| {
        subject_dirs(out)
            .iter()
            .filter(|d| !d.starts_with(".tmp-") && out.join(d).join("record.json").is_file())
            .count()
    };
    while !(out.is_dir() && finished(&out) >= 3) {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the sweep ended before it could be killed"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let before = finished(&out);
    assert!(before < 8, "killed after the end");
    assert!(!out.join("manifest.json").exists());

    let o = chdmesh(&["cohort", cfg_path.to_str().unwrap(), "--threads", "2"]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains(&format!(
            "generated {} subjects ({before} already finished)",
            8 - before
        )),
        "{stdout}"
    );
    let names = subject_dirs(&out);
    let expected: Vec<String> = (0..4)
        .map(|i| format!("Normal_{i:04}"))
        .chain((0..4).map(|i| format!("VSD_{i:04}")))
        .collect();
    assert_eq!(
        names, expected,
        "every subject exactly once, no partial folders"
    );
    let hidden: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(hidden.is_empty(), "partial files left: {hidden:?}");
    let m = manifest::read(&out.join("manifest.json")).unwrap();
    assert_eq!(
        m.rows.iter().map(|r| r.subject.clone()).collect::<Vec<_>>(),
        expected
    );
    assert!(m.rows.iter().all(|r| r.passed && !r.files.is_empty()));
    for r in &m.rows {
        for f in &r.files {
            assert!(out.join(f).is_file(), "{f} listed but missing");
        }
    }
}

#[test]
fn a_failed_gate_fails_subjects_not_the_sweep() {
    let tmp = tempfile::tempdir().unwrap();
    // Scaled Jacobians are at most 1: nobody passes, everybody is generated.
    let cfg = write_config(
        tmp.path(),
        "gated",
        &[("Normal", 2)],
        "[outputs]\ncontact_sheet = false\n\n[gates]\nmin_scaled_jacobian = 1.5\n",
    );
    let o = chdmesh(&["cohort", cfg.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(2), "{stdout}");
    let m = manifest::read(&tmp.path().join("gated/manifest.json")).unwrap();
    assert_eq!(m.rows.len(), 2);
    for r in &m.rows {
        assert!(!r.passed);
        assert!(
            r.failures.iter().any(|f| f.contains("scaled Jacobian")),
            "{:?}",
            r.failures
        );
        assert!(r.min_scaled_jacobian.unwrap() <= 1.0);
        assert!(tmp
            .path()
            .join("gated")
            .join(&r.subject)
            .join("volume.vtu")
            .is_file());
    }
    assert!(stdout.contains("FAIL Normal_0000"), "{stdout}");
}

#[test]
fn bad_configs_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let cases = [
        ("typo.toml", format!("model = \"{MODEL}\"\nout = \"o\"\n[[types]]\ntype = \"VSD\"\nn = 1\n[gates]\nmax_intersecting_pairs = 0\n"), "unknown field"),
        ("notypes.toml", format!("model = \"{MODEL}\"\nout = \"o\"\ntypes = []\n"), "no [[types]]"),
        ("badtype.toml", format!("model = \"{MODEL}\"\nout = \"o\"\n[[types]]\ntype = \"VSD+Foo\"\nn = 1\n"), "Foo"),
        ("twice.toml", format!("model = \"{MODEL}\"\nout = \"o\"\n[[types]]\ntype = \"VSD\"\nn = 1\n[[types]]\ntype = \"vsd\"\nn = 2\n"), "twice"),
        ("huge.toml", format!("model = \"{MODEL}\"\nout = \"o\"\n[[types]]\ntype = \"VSD\"\nn = 1000000000000\n"), "more than 1000000 subjects"),
        ("nanjac.toml", format!("model = \"{MODEL}\"\nout = \"o\"\n[[types]]\ntype = \"VSD\"\nn = 1\n[gates]\nmin_scaled_jacobian = nan\n"), "min_scaled_jacobian"),
    ];
    for (name, text, needle) in cases {
        let p = tmp.path().join(name);
        std::fs::write(&p, text).unwrap();
        let err = SweepConfig::load(&p).unwrap_err().to_string();
        assert!(err.contains(name) && err.contains(needle), "{name}: {err}");
    }
    for bad in ["3/3", "1", "a/2", "0/0"] {
        assert!(bad.parse::<Shard>().is_err(), "{bad}");
    }
    assert_eq!(
        "2/3".parse::<Shard>().unwrap(),
        Shard { index: 2, count: 3 }
    );
    // A code source the model lacks fails the sweep up front, before any
    // subject (and before the template stage).
    let nope = write_config(tmp.path(), "nope", &[("Normal", 2)], "");
    let text = std::fs::read_to_string(&nope).unwrap().replacen(
        "seed = 3",
        "seed = 3\ncode = \"subject:NOPE\"",
        1,
    );
    std::fs::write(&nope, text).unwrap();
    let o = chdmesh(&["cohort", nope.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("NOPE"), "{err}");
    assert!(
        !tmp.path().join("nope").exists(),
        "the refused sweep wrote its folder"
    );
    // A missing config names the file.
    let o = chdmesh(&["cohort", "/nonexistent/sweep.toml"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/sweep.toml"));
}

#[test]
fn table4_is_the_share_of_intersected_faces_per_structure() {
    use chdmesh::cohort::manifest::{intersected_faces_table, StructureFaces};
    let row = |t: &str, lv: (usize, usize), pa: (usize, usize)| {
        let mut r = cohort::ManifestRow::failed("s", &t.parse().unwrap(), 0, "x");
        r.structures = vec![
            StructureFaces {
                name: "LV".into(),
                faces: lv.0,
                intersected_faces: lv.1,
                genus: Some(0),
            },
            StructureFaces {
                name: "PA".into(),
                faces: pa.0,
                intersected_faces: pa.1,
                genus: Some(0),
            },
        ];
        r
    };
    let rows = [
        row("Normal", (1000, 0), (400, 4)),
        row("Normal", (1000, 10), (600, 0)),
        row("VSD", (2000, 0), (1000, 0)),
    ];
    let t = intersected_faces_table(&rows);
    let line = |label: &str| {
        t.lines()
            .find(|l| l.starts_with(&format!("| {label} |")))
            .unwrap()
            .to_string()
    };
    // Normal: LV 10 of 2000 = 0.50 %, PA 4 of 1000 = 0.40 %; structures absent from the rows: "-".
    assert_eq!(
        line("Normal"),
        "| Normal | 2 | 0.50 % | - | - | - | - | - | 0.40 % |"
    );
    assert_eq!(
        line("VSD"),
        "| VSD | 1 | 0.00 % | - | - | - | - | - | 0.00 % |"
    );
    assert_eq!(
        line("all"),
        "| all | 3 | 0.25 % | - | - | - | - | - | 0.20 % |"
    );
    // The type table's last column: the largest myocardial genus per type.
    let mut riddled = rows.clone();
    riddled[1].structures.push(StructureFaces {
        name: "Myo".into(),
        faces: 500,
        intersected_faces: 0,
        genus: Some(19),
    });
    let types = cohort::manifest::type_table(&riddled);
    let genus = |t: &str| {
        let l = types.lines().find(|l| l.starts_with(t)).unwrap();
        l.split_whitespace().last().unwrap().to_string()
    };
    assert_eq!(
        (genus("Normal "), genus("VSD ")),
        ("19".into(), "-".into()),
        "{types}"
    );
}
