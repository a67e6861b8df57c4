//! Vessel caps (`conforming::caps`): found on the real base and on
//! real-style phantoms of several types as designed, cut flat, tagged and
//! carried to the exports; the bad inputs give documented results.

use std::collections::BTreeSet;

use chdmesh::base::anatomy::{Diagnosis, LabelConvention, Structure};
use chdmesh::labelmap::dataset::Split;
use chdmesh::labelmap::{nifti, LabelMap};
use chdmesh::phantom::real::base::SHIPPED_OPENINGS;
use chdmesh::phantom::{generate_subject, CohortOptions, SubjectPlan};
use chdmesh::volume::conforming::caps::{find_caps, planarity, refit, EndSkip};
use chdmesh::volume::conforming::domains::{domain_mesh, Domain};
use chdmesh::volume::conforming::{mesh_label_map, ConformingOptions};

fn shipped_base() -> LabelMap {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/anatomy/wh-1.25mm.nii.gz");
    nifti::read_label_map(&path, LabelConvention::ImageChd).unwrap()
}

fn designed() -> BTreeSet<String> {
    SHIPPED_OPENINGS.iter().map(|s| s.to_string()).collect()
}

fn names(caps: &[chdmesh::volume::conforming::caps::Cap]) -> BTreeSet<String> {
    caps.iter().map(|c| c.name.clone()).collect()
}

#[test]
fn the_shipped_base_has_its_nine_openings_and_no_appendage_cap() {
    let report = find_caps(&shipped_base());
    assert_eq!(names(&report.caps), designed(), "{report:#?}");
    let appendages: Vec<_> = report
        .skipped
        .iter()
        .filter(|s| s.reason == EndSkip::Appendage)
        .map(|s| s.structure)
        .collect();
    assert_eq!(appendages, vec![Structure::LA], "{:#?}", report.skipped);
    let tags: BTreeSet<i32> = report.caps.iter().map(|c| c.id.tag()).collect();
    assert_eq!(tags.len(), report.caps.len(), "tags are unique");
}

/// Real-style phantoms of four types: exactly the openings of the base's
/// design, named as designed (PuA's atretic trunk is a blind end, not an
/// outlet; TGA's re-routed roots join the real arteries, so they add no
/// end).
#[test]
fn real_style_phantoms_have_the_designed_caps() {
    for (i, d) in ["Normal", "VSD+ToF", "VSD+TGA", "VSD+PuA"]
        .iter()
        .enumerate()
    {
        let plan = SubjectPlan {
            name: format!("caps{i}"),
            index: 40 + i,
            diagnosis: d.parse::<Diagnosis>().unwrap(),
            split: Split::Train,
        };
        let (_, map) = generate_subject(&plan, &CohortOptions::default()).unwrap();
        let report = find_caps(&map);
        let found = names(&report.caps);
        // An atretic PA takes its inflow through the arterial duct, cut on
        // its wall.
        let mut want = designed();
        if d.contains("PuA") {
            want.insert("PDA".into());
        }
        assert_eq!(found, want, "{d}");
        let on_wall: Vec<&str> = report.on_wall.iter().map(|w| w.name.as_str()).collect();
        assert_eq!(
            on_wall,
            if d.contains("PuA") {
                vec!["PDA"]
            } else {
                vec![]
            },
            "{d}"
        );
        if *d == "VSD+PuA" {
            assert!(
                report
                    .skipped
                    .iter()
                    .any(|s| s.reason == EndSkip::AtreticStump),
                "{d}: the trunk's blind end is named as one: {:#?}",
                report.skipped
            );
        }
    }
}

/// One phantom meshed: every cap is tagged, flat, faces out of its
/// structure, and is an exported face of its own.
#[test]
fn meshed_caps_are_flat_outward_and_exported() {
    let plan = SubjectPlan {
        name: "capmesh".into(),
        index: 7,
        diagnosis: "VSD+ToF".parse().unwrap(),
        split: Split::Train,
    };
    let (_, map) = generate_subject(&plan, &CohortOptions::default()).unwrap();
    let opts = ConformingOptions {
        edge_mm: 2.0,
        ..ConformingOptions::default()
    };
    let c = mesh_label_map(&map, &opts).unwrap();
    let mesh = &c.mesh;
    assert!(
        names(&mesh.caps).is_superset(&designed()),
        "{:?}",
        names(&mesh.caps)
    );
    refit_follows_a_moved_mesh(mesh);
    let v = &mesh.volume.vertices;
    for (k, shape) in planarity(mesh).iter().enumerate() {
        let cap = &mesh.caps[k];
        assert!(shape.facets >= 6, "{}: {} facets", cap.name, shape.facets);
        assert!(shape.max_plane_deviation_mm < 0.05, "{shape:?}");
        for (f, tri) in mesh.facets.iter().enumerate() {
            if mesh.cap_of(f).map(|x| &x.name) == Some(&cap.name) {
                let [a, b, cc] = tri.map(|i| v[i as usize]);
                let n = chdmesh::base::geom::cross(
                    chdmesh::base::geom::sub(b, a),
                    chdmesh::base::geom::sub(cc, a),
                );
                assert!(
                    chdmesh::base::geom::dot(n, cap.normal) > 0.0,
                    "{} facet {f} faces in",
                    cap.name
                );
            }
        }
    }
    // The fluid: every valve of ToF (an aorta over both ventricles) and the
    // VSD open, every other contact closed; one piece.
    assert_eq!(
        mesh.passages.names(),
        ["LV|RV", "LV|LA", "LV|Ao", "RV|RA", "RV|Ao", "RV|PA"]
    );
    let fluid = domain_mesh(mesh, Domain::Fluid).unwrap();
    assert_eq!(fluid.pieces().len(), 1, "{:?}", fluid.pieces());
    let q = chdmesh::volume::validate::validate_conforming("capmesh", mesh, &Default::default())
        .unwrap();
    let conf = q.conforming.as_ref().unwrap();
    assert_eq!((conf.inverted_tets, conf.complex_crossings), (0, 0));
    // The sliver pass is best effort: here 821 cells under its 10-degree
    // target before it, 2 after (8.94 degrees; the ToF septum grown into
    // the RV made them, the free-wall sheet before left none).
    assert!(
        c.slivers.below_after <= 3 && conf.quality.min_dihedral_deg.min >= 8.5,
        "{} cells under {} degrees; {:?}",
        c.slivers.below_after,
        c.slivers.target_deg,
        conf.quality.min_dihedral_deg
    );
    let dir = tempfile::tempdir().unwrap();
    let outputs = chdmesh::mesh::io::OutputOptions {
        svmp: true,
        gmsh: true,
        ..Default::default()
    };
    let provenance = chdmesh::export::Provenance::Segmentation {
        input: "phantom".into(),
        labels: "imagechd".into(),
        missing: vec![],
        passages: vec![],
    };
    chdmesh::export::write_conforming(dir.path(), mesh, &outputs, &provenance).unwrap();
    let faces = dir.path().join("svmp/fluid/mesh-surfaces");
    for cap in &mesh.caps {
        assert!(
            faces
                .join(format!("{}.vtp", cap.name.to_lowercase()))
                .is_file(),
            "{}",
            cap.name
        );
    }
    let xml = std::fs::read_to_string(dir.path().join("svmp/solver.xml")).unwrap();
    assert!(
        xml.contains("<Add_BC name=\"svc\">\n      <!-- inflow"),
        "{xml}"
    );
    assert!(
        xml.contains("<Add_BC name=\"ao_outlet\">\n      <!-- outflow"),
        "{xml}"
    );
    let msh = std::fs::read_to_string(dir.path().join("mesh.msh")).unwrap();
    assert!(msh.contains("2 161 \"SVC\""), "the SVC's physical group");
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("info.json")).unwrap()).unwrap();
    assert_eq!(info["markers"]["SVC"], serde_json::json!([161, 2]));
    assert_eq!(info["caps"].as_array().unwrap().len(), mesh.caps.len());
}

/// `caps::refit` on the mesh as meshed gives back its caps' planes, and on
/// the mesh moved by a similarity (turned 30 degrees, scaled 1.2, shifted)
/// gives the moved planes: what a pushed subject's info.json relies on.
fn refit_follows_a_moved_mesh(mesh: &chdmesh::volume::conforming::ConformingMesh) {
    use chdmesh::base::geom::{dot, norm, sub};
    let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
    let moved = |p: [f64; 3]| {
        [
            1.2 * (c * p[0] - s * p[1]) + 7.0,
            1.2 * (s * p[0] + c * p[1]) - 3.0,
            1.2 * p[2] + 11.0,
        ]
    };
    let turned = |n: [f64; 3]| [c * n[0] - s * n[1], s * n[0] + c * n[1], n[2]];
    let as_meshed = refit(mesh);
    let moved_mesh = mesh.with_vertices(mesh.volume.vertices.iter().map(|p| moved(*p)).collect());
    for ((cap, fit), moved_fit) in mesh.caps.iter().zip(&as_meshed).zip(refit(&moved_mesh)) {
        // As meshed the cap is flat on its plane, so the refit plane is that
        // plane; its origin, the faces' centre, lies within the opening.
        assert!(
            dot(fit.normal, cap.normal) > 1f64.to_radians().cos(),
            "{}",
            cap.name
        );
        assert!(
            dot(sub(fit.origin, cap.origin), cap.normal).abs() < 0.1,
            "{}",
            cap.name
        );
        assert!(
            norm(sub(fit.origin, cap.origin)) < cap.radius_mm,
            "{}",
            cap.name
        );
        assert!(
            fit.radius_mm > 0.5 * cap.radius_mm,
            "{}: r {} against {}",
            cap.name,
            fit.radius_mm,
            cap.radius_mm
        );
        assert!(
            norm(sub(moved_fit.origin, moved(fit.origin))) < 1e-6,
            "{}",
            cap.name
        );
        assert!(
            dot(moved_fit.normal, turned(fit.normal)) > 1.0 - 1e-9,
            "{}",
            cap.name
        );
        assert!(
            (moved_fit.radius_mm - 1.2 * fit.radius_mm).abs() < 1e-6,
            "{}",
            cap.name
        );
        assert!(
            (moved_fit.zone_radius_mm - 1.2 * fit.zone_radius_mm).abs() < 1e-6,
            "{}",
            cap.name
        );
    }
}

/// A small synthetic heart part on a 1 mm grid: `paint(x, y, z)` gives
/// the label at a world point.
fn synthetic(paint: impl Fn(f64, f64, f64) -> u8) -> LabelMap {
    let mut map = LabelMap::isotropic([80, 80, 100], 1.0, [-40.0, -40.0, -50.0]);
    for k in 0..100 {
        for j in 0..80 {
            for i in 0..80 {
                let [x, y, z] = map.world([i as f64, j as f64, k as f64]);
                let idx = map.index(i, j, k);
                map.data[idx] = paint(x, y, z);
            }
        }
    }
    map
}

fn in_tube(x: f64, y: f64, cx: f64, cy: f64, r: f64) -> bool {
    (x - cx).powi(2) + (y - cy).powi(2) <= r * r
}

/// An RA with two ends pointing up (a persistent left SVC) and one down:
/// `SVC`, `SVC_2` and `IVC`, and the report says the name was repeated.
#[test]
fn two_openings_with_one_name_are_numbered_and_reported() {
    let ra = Structure::RA.label();
    let map = synthetic(|x, y, z| {
        let body = x * x / 400.0 + y * y / 256.0 + z * z / 256.0 <= 1.0;
        let up = (10.0..40.0).contains(&z)
            && (in_tube(x, y, -10.0, 0.0, 5.0) || in_tube(x, y, 11.0, 0.0, 5.0));
        let down = (-40.0..-10.0).contains(&z) && in_tube(x, y, 0.0, 0.0, 6.0);
        if body || up || down {
            ra
        } else {
            0
        }
    });
    let report = find_caps(&map);
    assert_eq!(
        names(&report.caps),
        ["SVC", "SVC_2", "IVC"]
            .iter()
            .map(|s| s.to_string())
            .collect(),
        "{report:#?}"
    );
    assert!(
        report.notes.iter().any(|n| n.contains("SVC_2")),
        "{:?}",
        report.notes
    );
}

/// An aorta whose every end lies against the myocardium has no free end:
/// no cap, and the report names it.
#[test]
fn a_vessel_with_no_free_end_gets_no_cap_and_a_note() {
    let (ao, myo) = (Structure::Ao.label(), Structure::Myo.label());
    let map = synthetic(|x, y, z| {
        let r2 = x * x + y * y;
        if (-30.0..30.0).contains(&z) && r2 <= 64.0 {
            ao
        } else if (-36.0..36.0).contains(&z) && r2 <= 196.0 {
            myo
        } else {
            0
        }
    });
    let report = find_caps(&map);
    assert!(report.caps.is_empty(), "{report:#?}");
    assert!(
        report
            .notes
            .iter()
            .any(|n| n.starts_with("Ao: no free vessel end")),
        "{:?}",
        report.notes
    );
    assert!(report.skipped.iter().all(|s| matches!(
        s.reason,
        EndSkip::Touches {
            structure: Structure::Myo
        }
    )));
}

/// A vessel whose end runs alongside another structure: the cap is cut,
/// and the cut leaves the neighbour whole (the cut lowers only the
/// vessel's own channel); an end whose plane would pass through another
/// structure near its axis is not capped.
#[test]
fn a_cap_plane_never_cuts_another_structure() {
    let (ao, ra, lv) = (
        Structure::Ao.label(),
        Structure::RA.label(),
        Structure::LV.label(),
    );
    let beside = synthetic(|x, y, z| {
        if z < -30.0 && x * x + y * y + (z + 40.0).powi(2) <= 400.0 {
            lv
        } else if (-31.0..35.0).contains(&z) && in_tube(x, y, 0.0, 0.0, 8.0) {
            ao
        } else if (0.0..40.0).contains(&z) && in_tube(x, y, 15.0, 0.0, 7.0) {
            ra
        } else {
            0
        }
    });
    let c = mesh_label_map(
        &beside,
        &ConformingOptions {
            edge_mm: 2.0,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(names(&c.mesh.caps).contains("Ao_outlet"), "{:#?}", c.caps);
    // The RA loses only what its own caps cut, not the aortic cut's
    // cylinder it reaches into (about 0.2 mL here): against the same map
    // meshed without caps, within the half voxel a plane's voxel count can
    // be off by (0.1 mL for the RA's two caps).
    let plain = mesh_label_map(
        &beside,
        &ConformingOptions {
            edge_mm: 2.0,
            caps: false,
            ..Default::default()
        },
    )
    .unwrap();
    let (with, without) = (
        c.mesh.structure_volumes_ml()[ra as usize],
        plain.mesh.structure_volumes_ml()[ra as usize],
    );
    let own_cut = c.caps.cut_ml[ra as usize];
    assert!(
        (without - own_cut - with).abs() < 0.1,
        "RA {with} mL with caps, {without} without, its own caps cut {own_cut}"
    );
    let through = synthetic(|x, y, z| {
        if z < -30.0 && x * x + y * y + (z + 40.0).powi(2) <= 400.0 {
            lv
        } else if (32.0..35.0).contains(&z) && in_tube(x, y, 0.0, 0.0, 3.0) {
            ra
        } else if (-31.0..35.0).contains(&z) && in_tube(x, y, 0.0, 0.0, 8.0) {
            ao
        } else {
            0
        }
    });
    let report = find_caps(&through);
    assert!(report.caps.is_empty(), "{report:#?}");
    assert!(
        report.skipped.iter().any(|s| s.reason
            == EndSkip::WouldCut {
                structure: Structure::RA
            }),
        "{report:#?}"
    );
}

/// After the push, every cap of the shipped model's Normal, VSD+ToF and
/// VSD+TGA subjects is moved onto its plane (`CapPlanes::Flat`, the default):
/// within 0.01 mm of it where the push leaves caps up to about 2 mm off
/// (`AsPushed`, measured here too, so the check can fail). Only the caps,
/// the walls of the capped structures and interior vertices differ between
/// the two; cap vertices move along their cap's normal (the rim slides along
/// the wall); the complex keeps 0 inverted tets and 0 crossings, and no
/// cell is left flat (VSD+TGA's template has a cell with all four corners
/// on its LPV cap, which the flattening lifts off the plane by 0.005 mm).
#[test]
fn pushed_caps_are_moved_onto_their_planes_and_nothing_else_is() {
    use chdmesh::base::geom::{cross, norm, sub};
    use chdmesh::generate::{flow, push_template, PushOptions};
    use chdmesh::volume::conforming::caps::CapPlanes;
    let model =
        chdmesh::model::checkpoint::load(std::path::Path::new(crate::util::DEFAULT_MODEL)).unwrap();
    for d in ["Normal", "VSD+ToF", "VSD+TGA"] {
        let d: Diagnosis = d.parse().unwrap();
        let t = crate::util::conforming_template(&model, &d);
        let template = t.conforming.as_ref().unwrap();
        let source = chdmesh::generate::GenerateOptions::default().code;
        let code = flow::shape_code(&model, &source, 0, 0).unwrap();
        let push = |cap_planes| {
            let o = PushOptions {
                cap_planes,
                ..Default::default()
            };
            push_template(&model, &t, &code, &o)
                .unwrap()
                .conforming
                .unwrap()
                .mesh
        };
        let (flat, pushed) = (push(CapPlanes::Flat), push(CapPlanes::AsPushed));
        let worst = |m| {
            planarity(m)
                .iter()
                .map(|s| s.max_plane_deviation_mm)
                .fold(0.0, f64::max)
        };
        assert!(
            worst(&pushed) > 0.2,
            "{d}: the push left the caps flat already"
        );
        assert!(worst(&flat) <= 0.01, "{d}: {:?}", planarity(&flat));
        let mut may_move = vec![true; template.volume.vertices.len()];
        let capped: BTreeSet<Structure> = flat.caps.iter().map(|c| c.structure()).collect();
        for ((f, p), cap) in template
            .facets
            .iter()
            .zip(&template.patches)
            .zip(&template.facet_caps)
        {
            let wall = p.outside.is_none() && capped.contains(&p.inside);
            if cap.is_none() && !wall {
                f.iter().for_each(|&v| may_move[v as usize] = false);
            }
        }
        for (k, cap) in flat.caps.iter().enumerate() {
            for (f, c) in template.facets.iter().zip(&template.facet_caps) {
                if *c != Some(k as u8) {
                    continue;
                }
                for &v in f {
                    let step = sub(
                        flat.volume.vertices[v as usize],
                        pushed.volume.vertices[v as usize],
                    );
                    assert!(
                        norm(cross(step, cap.normal)) <= 1e-3 * norm(step) + 1e-9,
                        "{d} {}: vertex {v} moved across the normal by {step:?}",
                        cap.name
                    );
                    may_move[v as usize] = true;
                }
            }
        }
        let moved_elsewhere = (0..may_move.len())
            .filter(|&v| !may_move[v] && flat.volume.vertices[v] != pushed.volume.vertices[v])
            .count();
        assert_eq!(
            moved_elsewhere, 0,
            "{d}: surface vertices off the caps and walls moved"
        );
        let q = chdmesh::volume::validate::validate_conforming("flat", &flat, &Default::default())
            .unwrap();
        let conf = q.conforming.unwrap();
        assert_eq!((conf.inverted_tets, conf.complex_crossings), (0, 0), "{d}");
        let j = chdmesh::generate::jacobian_report(&template.volume, &flat.volume.vertices);
        assert!(j.min > 1e-3, "{d}: a cell left nearly flat, J {}", j.min);
    }
}

/// The shipped base with every pulmonary vein cut back into the atrium
/// (the LA's voxels in each vein cap's cylinder removed to 12 mm inside its
/// plane), as a segmentation that stops at the chamber: the wall caps
/// asked for land on each side of the LA's back, near where the veins
/// were, and face background only. Asked for where the map shows the
/// vessel's end (the cavae), none is cut.
#[test]
fn veins_cut_back_to_the_atrium_get_wall_caps_where_they_entered() {
    use chdmesh::base::geom::{dot, norm, sub};
    use chdmesh::volume::conforming::caps::{find_caps_with, Vessel};
    let mut map = shipped_base();
    let veins: Vec<_> = find_caps(&map)
        .caps
        .into_iter()
        .filter(|c| c.structure() == Structure::LA)
        .collect();
    assert_eq!(veins.len(), 4, "{veins:?}");
    let la = Structure::LA.label();
    for v in 0..map.data.len() {
        if map.data[v] != la {
            continue;
        }
        let p = map.voxel_world(v);
        let cut = veins.iter().any(|c| {
            let d = sub(p, c.origin);
            let t = dot(d, c.normal);
            let r = norm(sub(d, c.normal.map(|x| x * t)));
            t > -12.0 && r <= c.zone_radius_mm + 2.0
        });
        if cut {
            map.data[v] = 0;
        }
    }
    let reading = chdmesh::diagnose::analyse(&map, 8.0);
    let plain = find_caps_with(&map, &reading, &[]);
    assert!(
        !plain.caps.iter().any(|c| c.structure() == Structure::LA),
        "the cut veins leave no free end: {:?}",
        names(&plain.caps)
    );
    let asked = [Vessel::Lpv, Vessel::Rpv, Vessel::Ivc];
    let report = find_caps_with(&map, &reading, &asked);
    let on_wall: Vec<&str> = report.on_wall.iter().map(|w| w.name.as_str()).collect();
    assert_eq!(on_wall, ["LPV", "RPV"], "{:#?}", report.notes);
    assert!(
        report
            .notes
            .iter()
            .any(|n| n.starts_with("IVC: the map shows")),
        "{:?}",
        report.notes
    );
    let la_centre = {
        let pts: Vec<[f64; 3]> = (0..map.data.len())
            .filter(|&v| map.data[v] == la)
            .map(|v| map.voxel_world(v))
            .collect();
        let n = pts.len() as f64;
        [0, 1, 2].map(|a| pts.iter().map(|p| p[a]).sum::<f64>() / n)
    };
    for (name, left) in [("LPV", true), ("RPV", false)] {
        let cap = report.caps.iter().find(|c| c.name == name).unwrap();
        assert_eq!(cap.origin[0] < la_centre[0], left, "{name} on its side");
        assert!(cap.origin[1] < la_centre[1], "{name} on the back");
        // Within reach of the veins it stands for (their original caps).
        let side: Vec<_> = veins
            .iter()
            .filter(|c| (c.origin[0] < la_centre[0]) == left)
            .collect();
        let nearest = side
            .iter()
            .map(|c| norm(sub(c.origin, cap.origin)))
            .fold(f64::INFINITY, f64::min);
        assert!(
            nearest < 40.0,
            "{name}: {nearest:.1} mm from the nearest vein"
        );
        assert!(cap.radius_mm > 5.0 && cap.radius_mm < 15.0, "{cap:?}");
    }
}

/// `mesh --passages`: closing the arterial valves leaves regions without
/// an outflow or an inflow, which the flow gate names (exit 2, the files
/// written, the regions in info.json); a pair that does not touch is
/// refused before any work.
#[test]
fn the_flow_gate_names_regions_that_cannot_carry_flow() {
    let dir = tempfile::tempdir().unwrap();
    let map_path = crate::util::ellipsoid_phantom(dir.path());
    let map_arg = map_path.to_str().unwrap();
    let out = dir.path().join("closed");
    let args = |out: &std::path::Path, passages: &str| {
        let o = out.to_str().unwrap().to_string();
        vec![
            "mesh".to_string(),
            map_arg.to_string(),
            "-o".into(),
            o,
            "--target-edge".into(),
            "3".into(),
            "--svmp".into(),
            "--passages".into(),
            passages.to_string(),
        ]
    };
    let run = |a: Vec<String>| {
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        crate::util::chdmesh(&a)
    };
    let o = run(args(&out, "LV|LA,RV|RA"));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(o.status.code(), Some(2), "{text}");
    assert!(
        text.contains("FAILED every fluid region has an inflow and an outflow cap"),
        "{text}"
    );
    assert!(
        text.contains("the fluid region of Ao has no inflow cap (it has Ao_outlet)"),
        "{text}"
    );
    assert!(text.contains("has no outflow cap (it has"), "{text}");
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("info.json")).unwrap()).unwrap();
    let regions = info["fluid_regions"].as_array().unwrap();
    assert_eq!(regions.len(), 4, "{regions:?}");
    assert!(out.join("svmp/fluid/mesh-complete.mesh.vtu").is_file());
    // The same map as diagnosed: one region with every cap, the gate passes.
    let open = dir.path().join("open");
    let o = run(args(&open, "auto"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // A pool pair that does not touch in the map cannot be opened.
    let map =
        chdmesh::labelmap::nifti::read_label_map(&map_path, LabelConvention::ImageChd).unwrap();
    let r = chdmesh::diagnose::analyse(&map, 8.0);
    let pools = [
        Structure::LV,
        Structure::RV,
        Structure::LA,
        Structure::RA,
        Structure::Ao,
        Structure::PA,
    ];
    let (a, b) = pools
        .iter()
        .flat_map(|&a| pools.iter().map(move |&b| (a, b)))
        .find(|&(a, b)| a != b && r.contact(a, b) == 0.0)
        .expect("two pools apart");
    let refused = dir.path().join("refused");
    let o = run(args(&refused, &format!("LV|LA,{}|{}", a.name(), b.name())));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("do not touch in the map") && err.contains(map_arg),
        "{err}"
    );
    assert!(!refused.exists());
    every_end_flush_fails_the_flow_gate(dir.path(), &map);
}

/// Every vessel end flush with a neighbour: the heart wrapped in a voxel
/// of myocardium, so no end is free and the flow gate names each region.
fn every_end_flush_fails_the_flow_gate(dir: &std::path::Path, map: &LabelMap) {
    let mut wrapped = map.clone();
    let [nx, ny, nz] = map.dims;
    let pool = |l: u8| l != 0 && l != Structure::Myo.label();
    for k in 1..nz - 1 {
        for j in 1..ny - 1 {
            for i in 1..nx - 1 {
                let near = (0..27).any(|d| {
                    let (di, dj, dk) = (d % 3, d / 3 % 3, d / 9);
                    pool(map.get(i + di - 1, j + dj - 1, k + dk - 1))
                });
                if map.get(i, j, k) == 0 && near {
                    let v = map.index(i, j, k);
                    wrapped.data[v] = Structure::Myo.label();
                }
            }
        }
    }
    let path = dir.join("wrapped.nii.gz");
    chdmesh::labelmap::nifti::write_label_map(&path, &wrapped, LabelConvention::ImageChd).unwrap();
    let flush = dir.join("flush");
    let o = crate::util::chdmesh(&[
        "mesh",
        path.to_str().unwrap(),
        "-o",
        flush.to_str().unwrap(),
        "--target-edge",
        "3",
        "--svmp",
    ]);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(o.status.code(), Some(2), "{text}");
    assert!(text.contains("has no inflow and no outflow cap"), "{text}");
    assert!(
        text.contains("--cap-at LPV,RPV,SVC,IVC cuts them"),
        "{text}"
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(flush.join("report.json")).unwrap()).unwrap();
    let caps = &report["caps"];
    let skipped = caps["skipped"].as_array().unwrap();
    assert!(
        !skipped.is_empty() && caps["caps"].as_array().unwrap().is_empty(),
        "{caps}"
    );
    // The ends touch the wrap (those long enough to have a plane at all).
    assert!(
        skipped.iter().any(|s| s["reason"]["kind"] == "touches"),
        "{caps}"
    );
    for s in skipped {
        let kind = s["reason"]["kind"].as_str().unwrap();
        assert!(["touches", "too-short", "would-cut"].contains(&kind), "{s}");
    }
}

/// The second patient's map (MM-WHS labels: pulmonary veins stopped at
/// the LA, an IVC flush with the RA beside the RV, septum unlabelled) as
/// a CFD model: with the valves only and its veins capped on the wall,
/// the fluid is the left heart and the right, each with an inflow and an
/// outflow; without the wall caps the flow gate says the left heart has
/// no inflow.
#[test]
fn the_second_patient_meshes_into_a_fluid_that_can_carry_flow() {
    let Some(map) = crate::util::real_arg("ct1002.nii.gz") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let mut args = vec![
            "mesh",
            &map,
            "--labels",
            "mmwhs-raw",
            "-o",
            out.to_str().unwrap(),
            "--target-edge",
            "2.5",
            "--svmp",
            "--passages",
            "none",
        ];
        args.extend_from_slice(extra);
        let o = crate::util::chdmesh(&args);
        let info: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("info.json")).unwrap()).unwrap();
        (o, info)
    };
    let (o, info) = run("capped", &["--cap-at", "LPV,RPV,IVC"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let regions = info["fluid_regions"].as_array().unwrap();
    let list = |r: &serde_json::Value, k: &str| -> Vec<String> {
        r[k].as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_str().unwrap().to_string())
            .collect()
    };
    let of = |s: &str| {
        regions
            .iter()
            .find(|r| list(r, "structures").contains(&s.to_string()))
            .unwrap()
    };
    assert_eq!(regions.len(), 2, "{regions:?}");
    let (left, right) = (of("LA"), of("RA"));
    assert_eq!(list(left, "structures"), ["LV", "LA", "Ao"]);
    assert_eq!(list(left, "inflow"), ["LPV", "RPV"]);
    assert_eq!(list(left, "outflow"), ["Ao_outlet"]);
    assert_eq!(list(right, "inflow"), ["SVC", "IVC"]);
    assert_eq!(list(right, "outflow"), ["PA_left", "PA_right"]);
    for cap in info["caps"].as_array().unwrap() {
        assert!(
            cap["max_plane_deviation_mm"].as_f64().unwrap() < 0.02,
            "{cap}"
        );
    }
    let (o, info) = run("uncapped", &[]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(2), "{text}");
    assert!(
        text.contains("the fluid region of LV, LA, Ao has no inflow cap (it has Ao_outlet)"),
        "{text}"
    );
    assert_eq!(info["fluid_regions"].as_array().unwrap().len(), 2);
}

/// A generated VSD+PuA subject exported for CFD (the shipped model): its PA
/// touches no ventricle, so its fluid is two regions, and the PA's takes
/// its inflow through the duct cut on its wall; the flow gate passes, and
/// record.json, the manifest and info.json say so.
#[test]
fn a_pulmonary_atresia_subject_takes_its_pa_inflow_through_the_duct() {
    let dir = tempfile::tempdir().unwrap();
    let cache = concat!(env!("CARGO_MANIFEST_DIR"), "/target/conforming-cache");
    let out = dir.path().join("g");
    crate::util::chdmesh_ok(&[
        "generate",
        "--model",
        crate::util::DEFAULT_MODEL,
        "--type",
        "VSD+PuA",
        "--n",
        "1",
        "--cache",
        cache,
        "-o",
        out.to_str().unwrap(),
        "--svmp",
    ]);
    let subject = out.join("VSD_PuA_0000");
    let record: serde_json::Value =
        serde_json::from_slice(&std::fs::read(subject.join("record.json")).unwrap()).unwrap();
    assert_eq!(record["passed"], true, "{}", record["failures"]);
    let regions = record["fluid_regions"].as_array().unwrap();
    assert_eq!(regions.len(), 2, "{regions:?}");
    let pa = regions
        .iter()
        .find(|r| r["structures"] == serde_json::json!(["PA"]))
        .expect("the PA on its own");
    assert_eq!(pa["inflow"], serde_json::json!(["PDA"]));
    assert_eq!(pa["outflow"], serde_json::json!(["PA_left", "PA_right"]));
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(subject.join("info.json")).unwrap()).unwrap();
    let pda = info["caps"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "PDA")
        .unwrap();
    assert_eq!(
        (pda["flow"].as_str(), pda["tag"].as_i64()),
        (Some("inflow"), Some(241))
    );
    assert!(
        pda["max_plane_deviation_mm"].as_f64().unwrap() < 0.01,
        "{pda}"
    );
    assert!(subject.join("svmp/fluid/mesh-surfaces/pda.vtp").is_file());
}
