"""Cross-checks chdmesh's VTK/STL writers (src/mesh/io/, src/export/mesh_complete.rs) with pyvista (VTK 9).

The files are written by the Rust test `samples_for_pyvista` in tests/vtk.rs
into <repo>/target/vtk-samples/ (deterministic content). Run `cargo test
--release --test vtk` first; scripts/test does, before pytest. Missing samples
are a failure, not a skip.

Checks: array names and dtypes (GlobalNodeID / GlobalElementID / ModelRegionID
int32), point and cell counts, tetra cells with positive volumes and scaled
Jacobians, field data on surfaces (none on volumes), and that every mesh-surfaces file's GlobalNodeID maps
to volume points with bit-identical coordinates and its GlobalElementID to a
tet holding the face's nodes.
"""

import json
from pathlib import Path

import numpy as np
import pytest
import pyvista as pv

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "target" / "vtk-samples"
MC = SAMPLES / "mesh-complete"
SIDES = ["wall_xmin", "wall_xmax", "wall_ymin", "wall_ymax", "wall_zmin", "cap_zmax"]
VTK_TETRA = 10


def sample(name):
    path = SAMPLES / name
    if not path.exists():
        pytest.fail(f"{path} not found: run `cargo test --release --test vtk` first (it writes target/vtk-samples/)")
    return path


def expected():
    return json.loads(sample("expected.json").read_text())


def field_string(mesh, name):
    value = mesh.field_data[name]
    return value[0] if isinstance(value, (list, np.ndarray)) else value


def check_int32(data, name):
    assert name in data, f"missing {name}: {list(data.keys())}"
    assert data[name].dtype == np.int32, f"{name} is {data[name].dtype}"


def test_volume():
    exp = expected()
    m = pv.read(sample("grid.vtu"))
    assert isinstance(m, pv.UnstructuredGrid)
    assert (m.n_points, m.n_cells) == tuple(exp["grid"])
    assert np.all(m.celltypes == VTK_TETRA)
    assert m.points.dtype == np.float64
    for name in ["GlobalElementID", "ModelRegionID", "StructureId"]:
        check_int32(m.cell_data, name)
    check_int32(m.point_data, "GlobalNodeID")
    assert np.array_equal(m.point_data["GlobalNodeID"], np.arange(1, m.n_points + 1))
    assert np.array_equal(m.cell_data["GlobalElementID"], np.arange(1, m.n_cells + 1))
    assert set(np.unique(m.cell_data["ModelRegionID"])) == {1, 5}
    assert np.array_equal(m.cell_data["ModelRegionID"], m.cell_data["StructureId"])
    vol = m.compute_cell_sizes(length=False, area=False, volume=True).cell_data["Volume"]
    assert np.all(vol > 0), "negative or zero tet volume"
    # The grid is a box of 4 x 4 x 4 cubes of edge 2.5 mm.
    assert abs(vol.sum() - 10.0**3) < 1e-9
    q = m.cell_quality("scaled_jacobian").cell_data["scaled_jacobian"]
    assert np.all(q > 0), "non-positive scaled Jacobian"
    # No string field data on volumes: meshio refuses it (units and labels
    # are in the folder's info.json, tests/python/test_exports.py).
    assert len(m.field_data.keys()) == 0


def test_surface():
    exp = expected()
    m = pv.read(sample("surface.vtp"))
    assert isinstance(m, pv.PolyData)
    assert m.n_cells == exp["surface_faces"]
    assert m.is_all_triangles
    assert m.points.dtype == np.float64
    for name in ["StructureId", "ModelFaceID"]:
        check_int32(m.cell_data, name)
    check_int32(m.point_data, "RegionId")
    assert field_string(m, "Units") == "mm"
    assert field_string(m, "Labels") == "1 LV,2 RV,3 LA,4 RA,5 Myo,6 Ao,7 PA"
    assert m.n_open_edges == 0


def test_template_rewritten():
    exp = expected()
    m = pv.read(sample("template.vtp"))
    assert (m.n_points, m.n_cells) == tuple(exp["template"])
    orig = pv.read(ROOT.parent / "shared" / "data" / "real" / "wh_template.vtp")
    # Same points, bit for bit, in the same order.
    assert np.array_equal(m.points.view(np.uint64), np.asarray(orig.points, dtype=np.float64).view(np.uint64))
    assert np.array_equal(m.regular_faces, orig.regular_faces)
    # MMWHS RegionId (point, float) -> internal StructureId (cell).
    mmwhs_to_internal = {1: 5, 2: 3, 3: 1, 4: 4, 5: 2, 6: 6, 7: 7}
    region = orig.point_data["RegionId"].astype(int)[orig.regular_faces[:, 0]]
    want = np.array([mmwhs_to_internal[r] for r in region])
    assert np.array_equal(m.cell_data["StructureId"], want)
    counts = np.bincount(m.cell_data["StructureId"], minlength=8)[1:]
    assert np.all(counts == 6518)


def test_stl():
    m = pv.read(sample("template_lv.stl"))
    assert m.n_cells == 6518
    m = m.clean()
    assert m.n_points == 3261
    assert m.n_open_edges == 0


def test_mesh_complete():
    vol = pv.read(sample("mesh-complete/mesh-complete.mesh.vtu"))
    check_int32(vol.point_data, "GlobalNodeID")
    pts = np.asarray(vol.points)
    tets = vol.cells_dict[VTK_TETRA]
    faces = [MC / "mesh-surfaces" / f"{s}.vtp" for s in SIDES]
    faces += [MC / "mesh-complete.exterior.vtp", MC / "walls_combined.vtp"]
    n_total = 0
    for path in faces:
        f = pv.read(sample(path.relative_to(SAMPLES)))
        assert f.is_all_triangles, path
        check_int32(f.point_data, "GlobalNodeID")
        check_int32(f.cell_data, "GlobalElementID")
        check_int32(f.cell_data, "ModelFaceID")
        gnid = f.point_data["GlobalNodeID"]
        assert gnid.min() >= 1 and gnid.max() <= vol.n_points, path
        # Coordinates bit-identical to the volume's.
        assert np.array_equal(
            np.asarray(f.points).view(np.uint64), pts[gnid - 1].view(np.uint64)
        ), f"{path}: coordinates differ from the volume"
        geid = f.cell_data["GlobalElementID"]
        assert geid.min() >= 1 and geid.max() <= vol.n_cells, path
        for tri, e in zip(f.regular_faces, geid):
            nodes = set((gnid[tri] - 1).tolist())
            assert nodes <= set(tets[e - 1].tolist()), f"{path}: face not in tet {e}"
        if path.parent.name == "mesh-surfaces":
            n_total += f.n_cells
    ext = pv.read(MC / "mesh-complete.exterior.vtp")
    assert ext.n_cells == n_total
    assert ext.n_open_edges == 0
    assert sorted(np.unique(ext.cell_data["ModelFaceID"]).tolist()) == list(range(1, len(SIDES) + 1))
    walls = pv.read(MC / "walls_combined.vtp")
    cap = pv.read(MC / "mesh-surfaces" / "cap_zmax.vtp")
    assert walls.n_cells == n_total - cap.n_cells
    # The exterior surface bounds the whole volume.
    surf = vol.extract_surface(algorithm="dataset_surface")
    assert surf.n_cells == ext.n_cells
