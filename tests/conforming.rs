//! The conforming multi-domain mesher (CGAL Mesh_3) on the real CT map, on
//! the shipped model's templates, and on bad input.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use chdmesh::base::anatomy::{Diagnosis, Structure};
use chdmesh::labelmap::{resample, LabelMap};
use chdmesh::volume::conforming::domains::{domain_mesh, Domain};
use chdmesh::volume::conforming::{mesh_label_map, ConformingMesh, ConformingOptions};
use chdmesh::volume::validate;

use crate::util::{self, real_map};

/// The real map at 1.25 mm (the model grid's spacing), once per process.
fn real_coarse() -> Option<&'static LabelMap> {
    static MAP: std::sync::OnceLock<LabelMap> = std::sync::OnceLock::new();
    let map = real_map()?;
    Some(MAP.get_or_init(|| resample::resample_isotropic(map, 1.25)))
}

fn options() -> ConformingOptions {
    ConformingOptions {
        edge_mm: 2.5,
        ..ConformingOptions::default()
    }
}

/// Every check a solver-ready conforming mesh must pass, with `tolerance`
/// the largest relative volume difference allowed against the voxels
/// (`voxel_ml`, by label).
fn assert_simulation_ready(what: &str, voxel_ml: &[f64; 8], mesh: &ConformingMesh, tolerance: f64) {
    let report = validate::validate_conforming(what, mesh, &Default::default()).unwrap();
    let c = report.conforming.as_ref().unwrap();
    assert_eq!(c.inverted_tets, 0, "{what}: inverted tets");
    assert_eq!(
        c.complex_crossings, 0,
        "{what}: crossings in the patch complex"
    );
    for s in &report.structures {
        assert!(
            s.closed && s.consistently_oriented && s.outward && s.edge_manifold,
            "{what}: {} surface",
            s.name
        );
    }
    assert!(report.passed, "{what}: {:?}", report.gates);
    // Conforming: each interface's vertices belong to both structures'
    // surfaces, index for index (shared, not duplicated).
    let on: Vec<BTreeSet<u32>> = Structure::ALL
        .iter()
        .map(|s| {
            mesh.surface_over_volume(*s)
                .triangles
                .iter()
                .flatten()
                .copied()
                .collect()
        })
        .collect();
    let mut interfaces = 0;
    for (f, p) in mesh.facets.iter().zip(&mesh.patches) {
        if let Some(o) = p.outside {
            interfaces += 1;
            for v in f {
                assert!(on[p.inside.label() as usize - 1].contains(v), "{what}");
                assert!(on[o.label() as usize - 1].contains(v), "{what}");
            }
        }
    }
    assert!(interfaces > 0, "{what}: no interface between structures");
    assert!(
        chdmesh::volume::conforming::pinches(&mesh.volume).is_empty(),
        "{what}: pinches"
    );
    let ml = mesh.structure_volumes_ml();
    for s in Structure::ALL {
        let want = voxel_ml[s.label() as usize];
        let got = ml[s.label() as usize];
        assert!(
            (got / want - 1.0).abs() <= tolerance,
            "{what}: {s} mesh {got:.2} mL vs voxels {want:.2} mL"
        );
    }
}

#[test]
fn the_real_map_meshes_into_one_conforming_volume() {
    let Some(map) = real_coarse() else { return };
    let c = mesh_label_map(map, &options()).unwrap();
    assert!(c.lost.is_empty(), "{:?}", c.lost);
    assert_eq!(c.mesh.structures(), Structure::ALL.to_vec());
    assert_simulation_ready("wh.nii.gz at 1.25 mm", &c.voxel_ml, &c.mesh, 0.02);
    // Its nine openings, each flat to 0.02 mm, and a fluid that can carry
    // flow in each of its regions.
    assert_eq!(c.mesh.caps.len(), 9, "{:#?}", c.caps);
    for shape in chdmesh::volume::conforming::caps::planarity(&c.mesh) {
        assert!(shape.max_plane_deviation_mm <= 0.02, "{shape:?}");
    }
    let flow = validate::flow_gate(&c.mesh);
    assert!(flow.passed, "{flow:?}");
    // The sliver pass leaves no cell under its 10 degrees here (Mesh_3
    // alone leaves hundreds, the worst near 6 degrees at this edge length).
    let s = c.slivers;
    eprintln!("slivers: {s:?}");
    assert!(s.below_before > 100 && s.min_before_deg < 8.0, "{s:?}");
    assert_eq!(s.below_after, 0, "{s:?}");
    let q = validate::validate_conforming("wh", &c.mesh, &Default::default()).unwrap();
    let min = q.conforming.unwrap().quality.min_dihedral_deg.min;
    assert!(min >= 10.0, "smallest dihedral angle {min}");
    // The real heart's interfaces: endocardium, valves' planes, great
    // arteries' roots.
    let areas = c.mesh.patch_areas();
    let names: Vec<String> = areas.keys().map(|p| p.name()).collect();
    for want in [
        "LV|Myo",
        "RV|Myo",
        "LV|LA",
        "RV|RA",
        "LV|Ao",
        "RV|PA",
        "Ao|background",
    ] {
        assert!(
            names.iter().any(|n| n == want),
            "{want} missing from {names:?}"
        );
    }
    // Same input and seed, same mesh.
    let again = mesh_label_map(map, &options()).unwrap();
    assert_eq!(again.mesh, c.mesh);
}

/// One variant of the real map per defect (islands, bridges, fragments
/// joined through voxel edges, boundary noise, a vessel cut by the field of
/// view), each meshed into a valid conforming volume within 2 % of its
/// cleaned voxels (`scripts/checks/check-messy` runs 20 with independent checks).
#[test]
fn messy_variants_of_the_real_map_mesh_into_valid_volumes() {
    use chdmesh::labelmap::messy::{messy_variant, Defect};
    use rand::SeedableRng;
    let Some(map) = real_coarse() else { return };
    for (i, defect) in Defect::ALL.into_iter().enumerate() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17 + i as u64);
        let messy = messy_variant(map, defect, &mut rng);
        assert_ne!(&messy, map, "{}: a defect was made", defect.name());
        let c = mesh_label_map(&messy, &options()).unwrap();
        assert!(c.lost.is_empty(), "{}: lost {:?}", defect.name(), c.lost);
        assert_simulation_ready(defect.name(), &c.voxel_ml, &c.mesh, 0.02);
        let s = c.slivers;
        assert!(
            s.below_after * 20 <= s.below_before && s.min_after_deg >= s.min_before_deg,
            "{}: {s:?}",
            defect.name()
        );
        // For the independent checks (tests/python/test_conforming.py).
        let dir = samples_dir().join(format!("messy-{}", defect.name()));
        let _ = std::fs::remove_dir_all(&dir);
        let provenance = chdmesh::export::Provenance::Segmentation {
            input: format!("messy variant of wh.nii.gz ({})", defect.name()),
            labels: "imagechd".into(),
            missing: vec![],
            passages: vec![],
        };
        chdmesh::export::write_conforming(&dir, &c.mesh, &Default::default(), &provenance).unwrap();
        let report = validate::validate_conforming("messy", &c.mesh, &Default::default()).unwrap();
        std::fs::write(
            dir.join("report.json"),
            serde_json::to_vec(&report).unwrap(),
        )
        .unwrap();
    }
}

/// Where these tests leave their files for the Python cross-checks.
fn samples_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/conforming-samples")
}

#[test]
fn mesh_writes_a_conforming_volume() {
    let Some(map) = real_coarse() else { return };
    let dir = samples_dir();
    std::fs::create_dir_all(&dir).unwrap();
    let input = dir.join("wh125.nii.gz");
    chdmesh::labelmap::nifti::write_label_map(
        &input,
        map,
        chdmesh::base::anatomy::LabelConvention::ImageChd,
    )
    .unwrap();
    let out = dir.join("mesh");
    let _ = std::fs::remove_dir_all(&out);
    util::chdmesh_ok(&[
        "mesh",
        input.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--target-edge",
        "3",
        "--svmp",
        "--gmsh",
        "--fibres",
        "--opencarp",
    ]);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["engine"], "conforming");
    assert_eq!(report["validation"]["passed"], true);
    assert_eq!(report["validation"]["conforming"]["complex_crossings"], 0);
    let volume = chdmesh::mesh::io::read_volume(&out.join("volume.vtu")).unwrap();
    let mesh = ConformingMesh::from_volume(volume).unwrap();
    assert_eq!(mesh.structures().len(), 7);
    for s in Structure::ALL {
        assert!(out.join(format!("{}.vtp", s.name())).is_file());
    }
    // svMultiPhysics folders: one face file per patch of the structure.
    let faces: Vec<String> = std::fs::read_dir(out.join("svmp/LV/mesh-surfaces"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    for want in ["lv_myo.vtp", "lv_la.vtp", "lv_ao.vtp"] {
        assert!(faces.iter().any(|f| f == want), "{want} not in {faces:?}");
    }
    // The solver exports (read back in tests/python/test_exports.py).
    for f in [
        "mesh.msh",
        "fibres.vtu",
        "info.json",
        "svmp/fluid/mesh-complete.mesh.vtu",
        "svmp/solid/mesh-surfaces/lv_endocardium.vtp",
        "svmp/solid/mesh-surfaces/epicardium.vtp",
        "svmp/solid/mesh-surfaces/base.vtp",
        "svmp/solid/fibre.vtu",
        "svmp/domains.vtu",
        "svmp/solver.xml",
        "opencarp/heart.pts",
        "opencarp/heart.lon",
        "opencarp/apex.vtx",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    // The volume read back has no passages of its own: they are in info.json.
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("info.json")).unwrap()).unwrap();
    let passages: chdmesh::volume::conforming::domains::Passages =
        serde_json::from_value(info["fluid_passages"].clone()).unwrap();
    assert_eq!(passages.names(), ["LV|LA", "LV|Ao", "RV|RA", "RV|PA"]);
    write_fluid_laplace_reference(&mesh.with_passages(passages), &out);
}

/// Our own solution of a Laplace problem on the fluid domain, over the
/// exported fluid mesh's nodes, for scikit-fem to reproduce from the
/// exported files (tests/python/test_exports.py): each ventricle's
/// endocardium (`lv_myo`, `rv_myo`) 1, the great arteries' walls
/// (`ao_background`, `pa_background`) 0. The normal heart's fluid is two
/// pieces (left and right heart, its contacts closed), each with both.
fn write_fluid_laplace_reference(mesh: &ConformingMesh, out: &Path) {
    use chdmesh::export::fibres::laplace::{solve_dirichlet, Stiffness};
    let fluid = domain_mesh(mesh, Domain::Fluid).unwrap();
    assert!(fluid.closed_facets > 0 && fluid.split_nodes > 0);
    let pieces: Vec<Vec<Structure>> = fluid.pieces().into_iter().map(|p| p.0).collect();
    use Structure::{Ao, LA, LV, PA, RA, RV};
    assert_eq!(pieces.len(), 2, "left and right heart: {pieces:?}");
    assert!(pieces.contains(&vec![LV, LA, Ao]) && pieces.contains(&vec![RV, RA, PA]));
    let faces: std::collections::BTreeMap<_, _> = fluid.faces.iter().cloned().collect();
    let mut fixed = vec![None; fluid.nodes.len()];
    for (face, value) in [
        ("ao_background", 0.0),
        ("pa_background", 0.0),
        ("lv_myo", 1.0),
        ("rv_myo", 1.0),
    ] {
        for v in faces[face].iter().flatten() {
            fixed[*v as usize] = Some(value);
        }
    }
    let k = Stiffness::assemble(&fluid.volume.vertices, &fluid.volume.tets).unwrap();
    let s = solve_dirichlet(&k, &fixed, 1e-10, 100_000).unwrap();
    let arrays = chdmesh::mesh::io::VolumeArrays {
        point_scalars: vec![("u".into(), s.u)],
        ..Default::default()
    };
    chdmesh::mesh::io::write_vtu_with(&out.join("fluid-laplace.vtu"), &fluid.volume, &arrays)
        .unwrap();
}

#[test]
fn vsd_template_has_an_lv_rv_opening_and_normal_two_separate_sides() {
    let model = chdmesh::model::checkpoint::load(Path::new(util::DEFAULT_MODEL)).unwrap();
    let lv_rv = |d: &str| {
        let d: Diagnosis = d.parse().unwrap();
        let t = util::conforming_template(&model, &d);
        // Inside the part of the cube the flow was trained on (no warning).
        let reach = t.cube_reach(&model.config.mapping);
        assert!(
            (0.3..chdmesh::generate::template::CUBE_REACH_WARNING).contains(&reach),
            "{d}: the template reaches {reach} of the cube"
        );
        let mesh = t.conforming.expect("a conforming template");
        let areas = mesh.patch_areas();
        // The fluid: one piece through the VSD, else left and right heart.
        let fluid = domain_mesh(&mesh, Domain::Fluid).unwrap();
        let open = mesh.passages.is_open(Structure::LV, Structure::RV);
        // Every cap listed lies on the mesh (one whose end was dropped with
        // a floating island is gone from the list too).
        for (cap, shape) in mesh
            .caps
            .iter()
            .zip(chdmesh::volume::conforming::caps::planarity(&mesh))
        {
            assert!(shape.facets > 0, "{}: no facet", cap.name);
        }
        let area = areas
            .iter()
            .find(|(p, _)| p.inside == Structure::LV && p.outside == Some(Structure::RV))
            .map(|(_, a)| *a);
        (area, open, fluid.pieces())
    };
    let (vsd, open, pieces) = lv_rv("VSD");
    let vsd = vsd.expect("the VSD template has an LV|RV patch");
    assert!(vsd > 8.0, "VSD opening {vsd} mm^2");
    assert_eq!((open, pieces.len()), (true, 1), "{pieces:?}");
    let (area, open, pieces) = lv_rv("Normal");
    assert_eq!((area, open, pieces.len()), (None, false, 2), "{pieces:?}");
}

#[test]
fn bad_input_gives_clear_errors_or_reported_losses() {
    let empty = LabelMap::isotropic([8, 8, 8], 1.0, [0.0; 3]);
    let e = mesh_label_map(&empty, &options()).unwrap_err().to_string();
    assert!(e.contains("no structure"), "{e}");

    // A one-voxel structure beside a real one: lost by name, not fatal.
    let mut m = LabelMap::isotropic([24, 24, 24], 1.0, [0.0; 3]);
    for k in 4..20 {
        for j in 4..20 {
            for i in 4..14 {
                let v = m.index(i, j, k);
                m.data[v] = Structure::LV.label();
            }
        }
    }
    let v = m.index(18, 12, 12);
    m.data[v] = Structure::Ao.label();
    let c = mesh_label_map(
        &m,
        &ConformingOptions {
            edge_mm: 2.0,
            ..options()
        },
    )
    .unwrap();
    assert_eq!(c.lost, vec![Structure::Ao]);
    assert_eq!(c.mesh.structures(), vec![Structure::LV]);

    // A map one voxel thick: the grid is padded with background, so the
    // sheet is meshed as the 1 mm slab it is, reported lost by name, or
    // (Mesh_3 can crash on a sheet much thinner than its edge length) the
    // call fails naming the crash; the caller goes on either way.
    let mut thin = LabelMap::isotropic([16, 16, 1], 1.0, [0.0; 3]);
    thin.data.iter_mut().take(100).for_each(|x| *x = 1);
    match mesh_label_map(&thin, &options()) {
        Ok(c) if c.lost.is_empty() => {
            assert_eq!(c.mesh.structures(), vec![Structure::LV]);
            let ml = c.mesh.structure_volumes_ml()[1];
            assert!(ml > 0.0 && ml < 0.2, "a 0.1 mL sheet meshed as {ml} mL");
        }
        Ok(c) => assert_eq!(c.lost, vec![Structure::LV]),
        Err(e) => {
            let e = e.to_string();
            assert!(e.contains("no cell") || e.contains("mesh_3 crashed"), "{e}");
        }
    }

    // Mesh_3 stopped by its time limit is an error naming it.
    let Some(map) = real_coarse() else { return };
    let fine = ConformingOptions {
        edge_mm: 0.6,
        time_limit_s: 1.0,
        ..options()
    };
    let e = mesh_label_map(map, &fine).unwrap_err().to_string();
    assert!(e.contains("time limit"), "{e}");
}

/// Every subject of a type has its template's base facets (decided on the
/// template, not on each pushed shape), an epicardial base of some
/// hundreds of mm^2 even where the myocardium does not touch the atria,
/// and its solid's boundary split into exactly the four roles.
#[test]
fn subjects_of_a_type_share_the_templates_base() {
    use chdmesh::generate::{flow, push_template};
    use chdmesh::volume::conforming::domains::SolidFace;
    let model = chdmesh::model::checkpoint::load(Path::new(util::DEFAULT_MODEL)).unwrap();
    let t = util::conforming_template(&model, &"Normal".parse().unwrap());
    let template = t.conforming.as_ref().unwrap();
    let source = chdmesh::generate::GenerateOptions::default().code;
    let subject = |i| {
        let code = flow::shape_code(&model, &source, 0, i).unwrap();
        push_template(&model, &t, &code, &Default::default())
            .unwrap()
            .conforming
            .unwrap()
            .mesh
    };
    let (a, b) = (subject(0), subject(1));
    assert_ne!(a.volume.vertices, b.volume.vertices);
    assert_eq!(a.base(), template.base());
    assert_eq!(b.base(), template.base());
    let mut area = std::collections::BTreeMap::new();
    for (f, tri) in a.facets.iter().enumerate() {
        let p = a.patches[f];
        let on_solid = p.inside == Structure::Myo || p.outside == Some(Structure::Myo);
        let role = SolidFace::of_facet(&a, f);
        assert_eq!(role.is_some(), on_solid, "facet {f} of {p:?}");
        if let Some(role) = role {
            let [x, y, z] = tri.map(|i| a.volume.vertices[i as usize]);
            *area.entry(role).or_insert(0.0) += chdmesh::base::geom::triangle_area(x, y, z);
        }
    }
    assert_eq!(area.len(), 4, "{area:?}");
    assert!(
        (200.0..3000.0).contains(&area[&SolidFace::Base]),
        "{area:?}"
    );
}
