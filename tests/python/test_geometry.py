"""Cross-checks of the geometry stage against independent tools.

pyvista (VTK) must load what `chdmesh mesh` writes with the documented arrays
and types, and pymeshlab must find the same self-intersecting faces as
`chdmesh validate`. The Rust tests (tests/geometry.rs) write the sample
files into target/geometry-samples/; run `cargo test` first (scripts/test does).
"""
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pymeshlab
import pyvista as pv
import pytest

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "target" / "geometry-samples"
TEMPLATE = ROOT.parent / "shared" / "data" / "real" / "wh_template.vtp"
BIN = os.environ.get("CHDMESH_BIN", str(ROOT / "target" / "release" / "chdmesh"))
STRUCTURES = ["LV", "RV", "LA", "RA", "Myo", "Ao", "PA"]


def sample(*parts):
    p = SAMPLES.joinpath(*parts)
    if not p.exists():
        pytest.fail(f"{p} is missing: run `cargo test --release --test geometry` first")
    return p


def validate_json(path, *args):
    out = subprocess.run([BIN, "validate", str(path), "--json", *args], capture_output=True, text=True)
    assert out.returncode in (0, 2), out.stderr
    return json.loads(out.stdout)[0]


def selected_faces(points, faces):
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(points, dtype=np.float64), face_matrix=np.asarray(faces, dtype=np.int32)))
    ms.compute_selection_by_self_intersections_per_face()
    return ms.current_mesh().selected_face_number()


def triangles(mesh):
    faces = mesh.faces.reshape(-1, 4)
    assert (faces[:, 0] == 3).all()
    return faces[:, 1:]


def test_real_mesh_files_load_with_their_arrays():
    real = sample("real")
    surf = pv.read(real / "surfaces.vtp")
    assert surf.cell_data["StructureId"].dtype == np.int32
    assert surf.point_data["RegionId"].dtype == np.int32
    assert sorted(set(surf.cell_data["StructureId"])) == list(range(1, 8))
    vol = pv.read(real / "volume.vtu")
    assert set(vol.celltypes) == {pv.CellType.TETRA}
    for name, data in [("GlobalNodeID", vol.point_data), ("GlobalElementID", vol.cell_data), ("ModelRegionID", vol.cell_data)]:
        assert data[name].dtype == np.int32, name
    assert (vol.point_data["GlobalNodeID"] == np.arange(1, vol.n_points + 1)).all()
    assert sorted(set(vol.cell_data["ModelRegionID"])) == list(range(1, 8))
    sj = vol.cell_quality("scaled_jacobian").cell_data["scaled_jacobian"]
    assert sj.min() > 0, sj.min()
    for s in STRUCTURES:
        m = pv.read(real / f"{s}.vtp")
        assert m.n_cells > 1000 and m.is_manifold, s


def test_svmultiphysics_faces_name_their_parent_tets():
    lv = sample("real", "svmp", "LV")
    vol = pv.read(lv / "mesh-complete.mesh.vtu")
    cells = vol.cells.reshape(-1, 5)[:, 1:]
    for f in sorted((lv / "mesh-surfaces").glob("*.vtp")) + [lv / "mesh-complete.exterior.vtp"]:
        face = pv.read(f)
        gid = face.point_data["GlobalNodeID"]
        eid = face.cell_data["GlobalElementID"]
        assert gid.dtype == np.int32 and eid.dtype == np.int32, f
        # Coordinates are the volume's, bit for bit.
        assert np.array_equal(face.points, vol.points[gid - 1]), f
        for tri, e in zip(triangles(face), eid):
            assert set(gid[tri] - 1) <= set(cells[e - 1]), f


def test_template_intersections_match_pymeshlab_per_region_and_pair():
    report = validate_json(TEMPLATE, "--labels", "mmwhs")
    mesh = pv.read(TEMPLATE)
    tris = triangles(mesh)
    # RegionId r is MMWHS label r: 1 Myo 2 LA 3 LV 4 RA 5 RV 6 Ao 7 PA.
    mmwhs = {1: "Myo", 2: "LA", 3: "LV", 4: "RA", 5: "RV", 6: "Ao", 7: "PA"}
    region = mesh.point_data["RegionId"][tris[:, 0]].astype(int)
    by_name = {s["name"]: s for s in report["structures"]}
    for r, name in mmwhs.items():
        sel = selected_faces(mesh.points, tris[region == r])
        assert sel == by_name[name]["faces_involved"] == 0, name
    inv = {v: k for k, v in mmwhs.items()}
    checked = 0
    for pair in report["between"]:
        if pair["intersecting_pairs"] == 0:
            continue
        both = np.isin(region, [inv[pair["a"]], inv[pair["b"]]])
        assert selected_faces(mesh.points, tris[both]) == pair["faces_involved"], pair
        checked += 1
    assert checked == 6


def test_overlapping_spheres_match_pymeshlab():
    f = sample("spheres", "two_spheres.vtp")
    report = validate_json(f)
    s = report["structures"][0]
    mesh = pv.read(f)
    assert s["intersecting_pairs"] == 176
    assert selected_faces(mesh.points, triangles(mesh)) == s["faces_involved"]
