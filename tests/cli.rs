//! The binary as users call it: bad input gives a clear error naming the file
//! and the cause, a non-zero exit and no panic; nothing already written is
//! lost; the real map is diagnosed Normal.

use std::path::Path;
use std::process::Output;

use crate::util::{chdmesh, real_arg, RawNifti, WH_MAP};

/// Asserts a failed run whose stderr contains every needle and no panic.
#[track_caller]
fn assert_clean_failure(out: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "expected failure, got success; stderr: {err}"
    );
    assert!(!err.contains("panicked"), "panic: {err}");
    for n in needles {
        assert!(err.contains(n), "stderr lacks {n:?}: {err}");
    }
}

fn small_labels() -> Vec<u8> {
    (0..27u8).map(|i| i % 8).collect()
}

/// A valid uint8 3x3x3 label map.
fn valid(dir: &Path, name: &str) -> std::path::PathBuf {
    RawNifti::new([3, 3, 3], 2, small_labels(), false).write(dir, name)
}

#[test]
fn bad_files_fail_cleanly_with_the_file_and_the_cause() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let good = std::fs::read(valid(d, "good.nii")).unwrap();

    let empty = d.join("empty.nii.gz");
    std::fs::write(&empty, b"").unwrap();

    let mut gz = Vec::new();
    {
        use std::io::Write;
        let mut e = flate2::write::GzEncoder::new(&mut gz, flate2::Compression::default());
        e.write_all(&good).unwrap();
        e.finish().unwrap();
    }
    let truncated = d.join("truncated.nii.gz");
    std::fs::write(&truncated, &gz[..gz.len() / 2]).unwrap();

    let mut magic = RawNifti::new([3, 3, 3], 2, small_labels(), false);
    magic.magic = *b"xyz\0";
    let magic = magic.write(d, "magic.nii");

    let complex = RawNifti::new([3, 3, 3], 32, vec![0; 27 * 8], false).write(d, "complex.nii");
    let rgb = RawNifti::new([3, 3, 3], 128, vec![0; 27 * 3], false).write(d, "rgb.nii");

    let halves: Vec<u8> = (0..27)
        .flat_map(|i| (i as f32 * 0.5).to_le_bytes())
        .collect();
    let fractional = RawNifti::new([3, 3, 3], 16, halves, false).write(d, "fractional.nii");

    let mut four_d = RawNifti::new(
        [3, 3, 3],
        2,
        [small_labels(), small_labels()].concat(),
        false,
    );
    four_d.dim[0] = 4;
    four_d.dim[4] = 2;
    let four_d = four_d.write(d, "series.nii");

    let mut outside = small_labels();
    outside[5] = 9;
    let outside = RawNifti::new([3, 3, 3], 2, outside, false).write(d, "outside.nii");

    let cases: [(&Path, &[&str]); 8] = [
        (&empty, &["empty.nii.gz", "empty"]),
        (&truncated, &["truncated.nii.gz", "gzip"]),
        (&magic, &["magic.nii", "magic"]),
        (&complex, &["complex.nii", "complex64"]),
        (&rgb, &["rgb.nii", "RGB24"]),
        (&fractional, &["fractional.nii", "non-integral"]),
        (&four_d, &["series.nii", "4-D with 2 volumes"]),
        (&outside, &["outside.nii", "9", "imagechd"]),
    ];
    for (file, needles) in cases {
        let f = file.to_str().unwrap();
        assert_clean_failure(&chdmesh(&["diagnose", f]), needles);
        assert_clean_failure(&chdmesh(&["info", f, "--json"]), needles);
    }
    // Integral floats, as some tools write, are accepted.
    let whole: Vec<u8> = small_labels()
        .iter()
        .flat_map(|&v| (v as f32).to_le_bytes())
        .collect();
    let whole = RawNifti::new([3, 3, 3], 16, whole, false).write(d, "whole.nii");
    assert!(chdmesh(&["info", whole.to_str().unwrap()]).status.success());
}

#[test]
fn unknown_type_names_are_rejected_with_the_cause() {
    let dir = tempfile::tempdir().unwrap();
    let f = valid(dir.path(), "m.nii");
    let out = chdmesh(&["diagnose", f.to_str().unwrap(), "--expect", "ToF+XYZ"]);
    assert_clean_failure(&out, &["ToF+XYZ", "unknown defect 'XYZ'"]);
    let out = chdmesh(&[
        "phantom",
        "--out",
        dir.path().join("p").to_str().unwrap(),
        "--type",
        "ToF+XYZ",
    ]);
    assert_clean_failure(&out, &["ToF+XYZ", "unknown defect 'XYZ'"]);
    let out = chdmesh(&["diagnose", f.to_str().unwrap(), "--labels", "mmwhz"]);
    assert_clean_failure(&out, &["mmwhz", "unknown label convention"]);
    // The library names the option `labels`; the command line its flag.
    let raw = RawNifti::new(
        [3, 1, 1],
        4,
        [0i16, 205, 850]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        false,
    )
    .write(dir.path(), "raw.nii");
    let out = chdmesh(&["diagnose", raw.to_str().unwrap()]);
    assert_clean_failure(
        &out,
        &["raw.nii", "the file's values fit --labels mmwhs-raw"],
    );
}

#[test]
fn generate_refuses_unknown_types_and_bad_sigmas_before_writing_anything() {
    let dir = tempfile::tempdir().unwrap();
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/default-model");
    let out_dir = dir.path().join("out");
    let out = out_dir.to_str().unwrap();
    let run = |extra: &[&str]| {
        let mut args = vec!["generate", "--model", model, "--n", "1", "-o", out];
        args.extend_from_slice(extra);
        chdmesh(&args)
    };
    assert_clean_failure(
        &run(&["--type", "VSD+Fontan"]),
        &["VSD+Fontan", "unknown defect 'Fontan'"],
    );
    assert_clean_failure(
        &run(&["--type", "VSD", "--sigma", "-1"]),
        &["--sigma", "between 0 and 10", "-1"],
    );
    assert_clean_failure(
        &run(&["--type", "VSD", "--sigma", "1e9"]),
        &["--sigma", "1000000000"],
    );
    assert_clean_failure(
        &run(&["--type", "VSD", "--sigma", "NaN"]),
        &["--sigma", "NaN"],
    );
    assert!(!out_dir.exists(), "a refused run wrote {out}");
}

#[test]
fn a_failed_command_leaves_existing_outputs_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let bad = d.join("bad.nii.gz");
    std::fs::write(&bad, b"\x1f\x8b\x08\x00garbage").unwrap();
    let existing = d.join("out.nii.gz");
    std::fs::write(&existing, b"precious").unwrap();
    let png = d.join("out.png");
    std::fs::write(&png, b"precious").unwrap();
    let b = bad.to_str().unwrap();
    assert_clean_failure(
        &chdmesh(&[
            "relabel",
            b,
            existing.to_str().unwrap(),
            "--from",
            "mmwhs",
            "--to",
            "imagechd",
        ]),
        &["bad.nii.gz"],
    );
    assert_clean_failure(
        &chdmesh(&["preview", b, "-o", png.to_str().unwrap()]),
        &["bad.nii.gz"],
    );
    assert_eq!(std::fs::read(&existing).unwrap(), b"precious");
    assert_eq!(std::fs::read(&png).unwrap(), b"precious");
    let leftovers: Vec<_> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        leftovers.len(),
        3,
        "temporary files left behind: {leftovers:?}"
    );
}

#[test]
fn the_real_map_in_mmwhs_order_is_diagnosed_normal() {
    let Some(real) = real_arg(WH_MAP) else {
        return;
    };
    let out = chdmesh(&[
        "diagnose", &real, "--labels", "mmwhs", "--json", "--expect", "Normal",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["diagnosis"], "Normal");
    assert_eq!(v["aorta_from"], serde_json::json!(["LV"]));
    assert_eq!(v["pulmonary_from"], serde_json::json!(["RV"]));
    // FACTS.md: LV-RV and LA-RA share no voxel face; the valves do.
    assert_eq!(v["contact_mm2"]["LV"]["RV"], 0.0);
    assert_eq!(v["contact_mm2"]["LA"]["RA"], 0.0);
    // Mitral contact: 2,267 faces; which axis they face sets their area, so check a range.
    let mitral = v["contact_mm2"]["LA"]["LV"].as_f64().unwrap();
    assert!(
        mitral > 2267.0 * 0.238 && mitral < 2267.0 * 0.306,
        "{mitral}"
    );
    for s in ["LV", "RV", "LA", "RA", "Myo", "Ao", "PA"] {
        assert_eq!(v["components"][s]["count"], 1, "{s}");
    }
    // Read in the wrong order, the same file is no longer a normal heart.
    let wrong = chdmesh(&["diagnose", &real, "--expect", "Normal"]);
    assert_eq!(wrong.status.code(), Some(2));
}

#[test]
fn phantom_then_diagnose_cohort_agree() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c");
    let o = out.to_str().unwrap();
    let p = chdmesh(&[
        "phantom",
        "--out",
        o,
        "--n",
        "14",
        "--size",
        "96",
        "--spacing",
        "1.7",
        "--seed",
        "5",
    ]);
    assert!(p.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
    let d = chdmesh(&["diagnose", "--cohort", o]);
    assert!(d.status.success(), "{}", String::from_utf8_lossy(&d.stdout));
    assert!(String::from_utf8_lossy(&d.stdout)
        .contains("14 of 14 subjects diagnosed as their ground truth"));
    let report = std::fs::read_to_string(out.join("diagnose_report.csv")).unwrap();
    assert_eq!(report.lines().count(), 15);
    assert!(report
        .lines()
        .skip(1)
        .all(|l| l.split(',').nth(4) == Some("true")));
}

#[test]
fn a_closed_stdout_ends_quietly_after_the_whole_run() {
    use std::process::{Command, Stdio};
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c");
    let mut child = Command::new(crate::util::BIN)
        .args([
            "phantom",
            "--out",
            out.to_str().unwrap(),
            "--n",
            "3",
            "--size",
            "32",
            "--spacing",
            "5",
            "--style",
            "ellipsoid",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Close the pipe's read end before the command prints its summary.
    drop(child.stdout.take());
    let result = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert_eq!(result.status.code(), Some(141), "{stderr}");
    assert!(
        !stderr.contains("panicked") && !stderr.contains("error"),
        "{stderr}"
    );
    // The run is whole: every label map, the table and the record.
    for f in [
        "diagnosis.csv",
        "subjects.json",
        "labels/phantom_0003.nii.gz",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
}

#[test]
fn mesh_never_overwrites_files_it_did_not_write() {
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("p.nii.gz");
    std::fs::copy(crate::util::ellipsoid_phantom(dir.path()), &map).unwrap();
    let out = dir.path().join("m");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("notes.txt"), b"mine").unwrap();
    let args = [
        "mesh",
        map.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-volume",
    ];
    let refused = chdmesh(&args);
    assert_clean_failure(&refused, &["notes.txt", "never overwritten", "--force"]);
    assert_eq!(std::fs::read(out.join("notes.txt")).unwrap(), b"mine");
    assert!(!out.join("surfaces.vtp").exists());
    // With --force it writes; then its own output may be rewritten.
    crate::util::chdmesh_ok(&[&args[..], &["--force"]].concat());
    std::fs::remove_file(out.join("notes.txt")).unwrap();
    crate::util::chdmesh_ok(&args);
    assert_eq!(std::fs::read(out.join("notes.txt")).ok(), None);
}

#[test]
fn a_subject_folder_with_foreign_files_is_never_replaced() {
    use chdmesh::generate::own_subject_dir;
    let dir = tempfile::tempdir().unwrap();
    let s = dir.path().join("Normal_0000");
    std::fs::create_dir(&s).unwrap();
    // Not ours: no record at all.
    std::fs::write(s.join("my-notes.txt"), b"x").unwrap();
    let e = own_subject_dir(&s).unwrap_err().to_string();
    assert!(
        e.contains("my-notes.txt") && e.contains("never overwritten"),
        "{e}"
    );
    // Absent or empty folders are fine.
    assert!(own_subject_dir(&dir.path().join("absent")).is_ok());
}

#[test]
fn out_of_range_options_are_usage_errors_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let map = valid(dir.path(), "m.nii");
    let m = map.to_str().unwrap();
    let jpg = dir.path().join("x.jpg");
    let max = usize::MAX.to_string();
    let g = dir.path().join("g");
    let cases: [(&[&str], &str); 8] = [
        (
            &[
                "mesh",
                m,
                "--out",
                g.to_str().unwrap(),
                "--target-edge",
                "0.01",
            ],
            "--target-edge",
        ),
        (
            &[
                "mesh",
                m,
                "--out",
                g.to_str().unwrap(),
                "--smooth-mm",
                "1e6",
            ],
            "--smooth-mm",
        ),
        (
            &["phantom", "--out", g.to_str().unwrap(), "--size", "100000"],
            "--size",
        ),
        (
            &["resample", m, g.to_str().unwrap(), "--spacing", "1e-9"],
            "--spacing",
        ),
        (
            &["diagnose", m, "--min-contact-mm2", "nan"],
            "--min-contact-mm2",
        ),
        (
            &["diagnose", m, "--min-contact-mm2=-1"],
            "--min-contact-mm2",
        ),
        (&["preview", m, "-o", jpg.to_str().unwrap()], "PNG"),
        (
            &[
                "generate",
                "--model",
                crate::util::DEFAULT_MODEL,
                "--type",
                "Normal",
                "--first",
                &max,
                "--n",
                "2",
                "-o",
                g.to_str().unwrap(),
            ],
            "--first",
        ),
    ];
    for (args, needle) in cases {
        let out = chdmesh(args);
        assert_eq!(out.status.code(), Some(1), "{args:?}");
        assert_clean_failure(&out, &[needle]);
    }
    assert!(!jpg.exists() && !g.exists());
    // A raster spacing that would need a grid beyond the budget fails the
    // subject with the option to change, before anything is allocated.
    let mesh = chdmesh::mesh::TriMesh {
        vertices: vec![[0.0; 3], [100.0; 3]],
        ..Default::default()
    };
    let e = chdmesh::mesh::rasterize::grid_around(&mesh, 0.01, 0.0).unwrap_err();
    assert!(e.to_string().contains("`raster_spacing_mm`"), "{e}");
    assert!(chdmesh::mesh::rasterize::grid_around(&mesh, 1.25, 3.0).is_ok());
}

#[test]
fn os_errors_are_printed_once_and_safetensors_errors_in_words() {
    let out = chdmesh(&["info", "/nonexistent/x.nii.gz"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("m");
    std::fs::create_dir(&model).unwrap();
    std::fs::copy(
        Path::new(crate::util::DEFAULT_MODEL).join("config.json"),
        model.join("config.json"),
    )
    .unwrap();
    std::fs::write(model.join("weights.safetensors"), b"xx").unwrap();
    let t = dir.path().join("t.nii.gz");
    let (m, t) = (model.to_str().unwrap(), t.to_str().unwrap());
    let out = chdmesh(&["type-template", "--model", m, "--type", "Normal", "-o", t]);
    let needles = ["weights.safetensors", "too small for a safetensors header"];
    assert_clean_failure(&out, &needles);
}

#[test]
fn a_config_json_with_absurd_sizes_is_refused_before_the_network_is_built() {
    let dir = tempfile::tempdir().unwrap();
    let src = Path::new(crate::util::DEFAULT_MODEL);
    for (key, value) in [
        ("width", 20000),
        ("latent_res", 2000),
        ("euler_steps", 2_000_000_000),
    ] {
        let model = dir.path().join(key);
        std::fs::create_dir(&model).unwrap();
        for f in ["config.json", "weights.safetensors"] {
            std::fs::copy(src.join(f), model.join(f)).unwrap();
        }
        let path = model.join("config.json");
        let mut c: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        c["network"][key] = value.into();
        std::fs::write(&path, serde_json::to_vec(&c).unwrap()).unwrap();
        let t = dir.path().join(format!("{key}.nii.gz"));
        let (m, t) = (model.to_str().unwrap(), t.to_str().unwrap());
        let out = chdmesh(&["type-template", "--model", m, "--type", "Normal", "-o", t]);
        assert_eq!(out.status.code(), Some(1), "{key}");
        assert_clean_failure(&out, &["config.json", key, "more than"]);
    }
}

/// Each export flag and the file or folder it writes in a folder.
const EXPORTS: [(&str, &str); 5] = [
    ("--stl", "LV.stl"),
    ("--svmp", "svmp"),
    ("--gmsh", "mesh.msh"),
    ("--fibres", "fibres.vtu"),
    ("--opencarp", "opencarp"),
];

/// The export flags of combination `bits` (one bit per [`EXPORTS`] entry).
fn exports_of(bits: u32) -> Vec<&'static str> {
    (0..EXPORTS.len())
        .filter(|b| bits >> b & 1 == 1)
        .map(|b| EXPORTS[b].0)
        .collect()
}

/// Whether the exports need the conforming volume.
fn need_conforming(asked: &[&str]) -> bool {
    asked
        .iter()
        .any(|a| ["--gmsh", "--fibres", "--opencarp"].contains(a))
}

/// Runs `args`: a `refused` combination must fail before any work and leave
/// no `out`; any other must succeed. True when it ran (its files are the
/// caller's to check).
fn run_export_combination(args: &[&str], refused: bool, out: &Path, what: &str) -> bool {
    let o = chdmesh(args);
    if refused {
        assert_clean_failure(&o, &["needs"]);
        assert!(
            !out.exists(),
            "{what}: refused, yet {} exists",
            out.display()
        );
        return false;
    }
    assert!(
        o.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    true
}

/// Every export asked for is in the folder `has` looks into, and none other.
fn assert_exports_written(has: &dyn Fn(&str) -> bool, asked: &[&str], what: &str) {
    for (flag, file) in EXPORTS {
        assert_eq!(has(file), asked.contains(&flag), "{what}: {file}");
    }
}

/// Every combination of `mesh`'s five exports with each volume choice:
/// a combination the volume cannot give fails before any work (exit 1, no
/// folder); the others write every file asked for and none that was not
/// (run for a sample of them: meshing each of the 96 would take minutes).
#[test]
fn mesh_writes_every_export_asked_for_or_refuses_before_work() {
    let dir = tempfile::tempdir().unwrap();
    let map = crate::util::ellipsoid_phantom(dir.path());
    let volumes: [(&str, &[&str]); 3] = [
        ("conforming", &[]),
        ("per-structure", &["--volume", "per-structure"]),
        ("surfaces", &["--volume", "per-structure", "--no-volume"]),
    ];
    // Run in full: none and all for each volume, and what each can give.
    let run_full = |volume: &str, bits: u32| {
        bits == 0
            || bits == 31
            || (volume, bits) == ("per-structure", 3)
            || (volume, bits) == ("surfaces", 1)
    };
    for (volume, flags) in volumes {
        for bits in 0..32u32 {
            let asked = exports_of(bits);
            let needs_conforming = need_conforming(&asked);
            let refused = match volume {
                "conforming" => false,
                "per-structure" => needs_conforming,
                _ => needs_conforming || asked.contains(&"--svmp"),
            };
            if !refused && !run_full(volume, bits) {
                continue;
            }
            let out = dir.path().join(format!("{volume}-{bits}"));
            let mut args = vec![
                "mesh",
                map.to_str().unwrap(),
                "-o",
                out.to_str().unwrap(),
                "--target-edge",
                "3",
            ];
            args.extend_from_slice(flags);
            args.extend(asked.iter().copied());
            let what = format!("{volume} {asked:?}");
            if !run_export_combination(&args, refused, &out, &what) {
                continue;
            }
            let has = |f: &str| out.join(f).exists();
            assert!(
                has("report.json") && has("surfaces.vtp") && has("LV.vtp"),
                "{what}"
            );
            assert_eq!(
                has("volume.vtu"),
                volume != "surfaces",
                "{what}: volume.vtu"
            );
            assert_eq!(
                has("info.json"),
                volume == "conforming",
                "{what}: info.json"
            );
            assert_exports_written(&has, &asked, &what);
            if bits == 31 || (volume, bits) == ("per-structure", 3) {
                validate_what_mesh_wrote(&out);
            }
        }
    }
}

/// `chdmesh validate` passes every mesh file `mesh` writes at the top of its
/// folder: each structure's surface, the patch complex, the volume, the
/// fibres' myocardium. (Under `svmp/`, the face files are open patches by
/// design, and the fluid domain's exterior is edge-non-manifold where two
/// pools' walls meet; solvers read them as they are.)
fn validate_what_mesh_wrote(out: &Path) {
    let files: Vec<std::path::PathBuf> = std::fs::read_dir(out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "vtp" || e == "vtu"))
        .collect();
    assert!(files.len() >= 9, "{files:?}");
    for f in &files {
        let o = chdmesh(&["validate", f.to_str().unwrap()]);
        assert!(
            o.status.success(),
            "validate {}: {}{}",
            f.display(),
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
    }
}

/// `generate`'s five exports against each template volume: a combination
/// the volume cannot give fails before the template stage (exit 1, no
/// folder); one subject with every export a volume can give has each file
/// asked for (the others are the same writers as `mesh`'s, run above).
#[test]
fn generate_writes_every_export_asked_for_or_refuses_before_work() {
    let dir = tempfile::tempdir().unwrap();
    let cache = concat!(env!("CARGO_MANIFEST_DIR"), "/target/conforming-cache");
    let volumes: [(&str, &[&str], u32); 2] = [
        ("conforming", &[], 31),
        ("per-structure", &["--volume", "per-structure"], 3),
    ];
    for (volume, flags, full) in volumes {
        for bits in 0..32u32 {
            let asked = exports_of(bits);
            let refused = volume == "per-structure" && need_conforming(&asked);
            if !refused && bits != full {
                continue;
            }
            let out = dir.path().join(format!("{volume}-{bits}"));
            let mut args = vec![
                "generate",
                "--model",
                crate::util::DEFAULT_MODEL,
                "--type",
                "Normal",
                "--n",
                "1",
                "--cache",
                cache,
                "-o",
                out.to_str().unwrap(),
            ];
            args.extend_from_slice(flags);
            args.extend(asked.iter().copied());
            let what = format!("{volume} {asked:?}");
            if !run_export_combination(&args, refused, &out, &what) {
                continue;
            }
            let subjects: Vec<std::path::PathBuf> = std::fs::read_dir(&out)
                .unwrap()
                .map(|e| e.unwrap().path())
                .filter(|p| p.is_dir())
                .collect();
            assert_eq!(subjects.len(), 1, "{what}: {subjects:?}");
            let has = |f: &str| subjects[0].join(f).exists();
            assert_exports_written(&has, &asked, &what);
            assert!(
                has("record.json") && has("labels.nii.gz") && has("volume.vtu"),
                "{what}"
            );
        }
    }
}
