"""Cross-checks of generated subjects (tests/generate.rs writes two subjects
of one type into target/generate-samples/; run `cargo test` first).

- pymeshlab finds the same self-intersecting faces within every structure,
  and between every intersecting pair, as `chdmesh validate --engine tetgen`
  and as the subject's own record (CGAL);
- pyvista loads the surfaces and volumes, and the two subjects share their
  surface and tet connectivity exactly while their points differ;
- nibabel loads the rasterised label map with a proper mm affine.
"""
import json
import os
import subprocess
from pathlib import Path

import nibabel as nib
import numpy as np
import pymeshlab
import pytest
import pyvista as pv

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "target" / "generate-samples"
BIN = os.environ.get("CHDMESH_BIN", str(ROOT / "target" / "release" / "chdmesh"))
STRUCTURES = ["LV", "RV", "LA", "RA", "Myo", "Ao", "PA"]


def subjects():
    if not SAMPLES.is_dir():
        pytest.fail(f"{SAMPLES} is missing: run `cargo test --release --test generate` first")
    found = sorted(p for p in SAMPLES.iterdir() if (p / "record.json").is_file())
    assert len(found) == 2, found
    return found


def triangles(mesh):
    faces = mesh.faces.reshape(-1, 4)
    assert (faces[:, 0] == 3).all()
    return faces[:, 1:]


def selected_faces(points, faces):
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(points, dtype=np.float64), face_matrix=np.asarray(faces, dtype=np.int32)))
    ms.compute_selection_by_self_intersections_per_face()
    return ms.current_mesh().selected_face_number()


def test_intersections_agree_with_pymeshlab_and_tetgen():
    for subject in subjects():
        record = json.loads((subject / "record.json").read_text())
        out = subprocess.run([BIN, "validate", str(subject / "surfaces.vtp"), "--json", "--engine", "tetgen"], capture_output=True, text=True)
        assert out.returncode in (0, 2), out.stderr
        report = json.loads(out.stdout)[0]
        ours = {s["name"]: s for s in report["structures"]}
        mesh = pv.read(subject / "surfaces.vtp")
        tris = triangles(mesh)
        sid = mesh.cell_data["StructureId"]
        for rec in record["structures"]:
            name = rec["name"]
            label = STRUCTURES.index(name) + 1
            sel = selected_faces(mesh.points, tris[sid == label])
            assert sel == ours[name]["faces_involved"], (subject.name, name)
            assert rec["intersecting_pairs"] == ours[name]["intersecting_pairs"], (subject.name, name)
        checked = 0
        for pair in report["between"]:
            if pair["intersecting_pairs"] == 0:
                continue
            both = np.isin(sid, [STRUCTURES.index(pair["a"]) + 1, STRUCTURES.index(pair["b"]) + 1])
            # Faces of the pair = faces meeting the other structure, plus any
            # within either structure (zero here when the within counts are).
            within = sum(ours[n]["faces_involved"] for n in (pair["a"], pair["b"]))
            if within == 0:
                assert selected_faces(mesh.points, tris[both]) == pair["faces_involved"], pair
                checked += 1
        assert checked >= 1, "no intersecting pair between structures was compared"


def test_subjects_share_connectivity_and_load():
    a, b = subjects()
    sa, sb = pv.read(a / "surfaces.vtp"), pv.read(b / "surfaces.vtp")
    assert np.array_equal(sa.faces, sb.faces)
    assert not np.array_equal(sa.points, sb.points)
    va, vb = pv.read(a / "volume.vtu"), pv.read(b / "volume.vtu")
    assert set(va.celltypes) == {pv.CellType.TETRA}
    assert np.array_equal(va.cells, vb.cells)
    assert va.cell_data["ModelRegionID"].dtype == np.int32
    rec = json.loads((a / "record.json").read_text())
    assert va.n_cells == sum(s["tets"] for s in rec["structures"])
    img = nib.load(a / "labels.nii.gz")
    data = np.asarray(img.dataobj)
    assert set(np.unique(data)) <= set(range(8)) and (data > 0).sum() > 100
    assert abs(abs(np.linalg.det(img.affine[:3, :3])) - 1.25 ** 3) < 1e-3


def test_generated_image_pairs_with_its_label_map():
    for d in subjects():
        lab = nib.load(d / "labels.nii.gz")
        img = nib.load(d / "image.nii.gz")
        labels, image = np.asarray(lab.dataobj), np.asarray(img.dataobj)
        assert image.dtype == np.int16 and image.shape == labels.shape
        assert np.array_equal(img.affine, lab.affine)  # bit-identical
        pools = np.isin(labels, [1, 2, 3, 4, 6, 7])
        assert np.median(image[pools]) > 200  # contrast-enhanced blood (HU)
