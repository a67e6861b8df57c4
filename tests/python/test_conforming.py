"""Independent checks of the conforming volumes (src/volume/conforming/).

pyvista (VTK's cell quality) must find no inverted tet and the same
smallest scaled Jacobian as our validation; pymeshlab must find no
self-intersecting face in the patch complex or in any structure's surface;
neighbouring structures' surfaces must share their interface vertices
bit for bit. The Rust tests (tests/conforming.rs) write the samples into
target/conforming-samples/: `mesh/` (the real map through `chdmesh mesh`)
and `messy-<defect>/` (messy variants of it).
"""
import json
import os
from pathlib import Path

import numpy as np
import pymeshlab
import pyvista as pv
import pytest

ROOT = Path(__file__).resolve().parents[2]
# scripts/checks/check-messy points this at its own folder of `chdmesh mesh` outputs.
OTHER = os.environ.get("CHDMESH_CONFORMING_SAMPLES")
SAMPLES = Path(OTHER) if OTHER else ROOT / "target" / "conforming-samples"
DEFECTS = ["boundary_flips", "bridges", "edge_fragments", "islands", "vessel_crop"]
CASES = (sorted(p.name for p in SAMPLES.iterdir()) if OTHER
         else ["mesh"] + [f"messy-{d}" for d in DEFECTS])


def case(name):
    p = SAMPLES / name
    if not (p / "volume.vtu").is_file():
        pytest.fail(f"{p} is missing: run `cargo test --release --test all conforming::` first")
    return p


def report(dir):
    r = json.loads((dir / "report.json").read_text())
    return r.get("validation", r)


def triangles(mesh):
    faces = mesh.faces.reshape(-1, 4)
    assert (faces[:, 0] == 3).all()
    return faces[:, 1:]


def intersecting_faces(mesh):
    """Faces pymeshlab finds self-intersecting, less the pairs of exactly
    coplanar faces it flags that are disjoint in double precision: on the
    flat vessel caps (every corner on the cap's plane to 1e-15 mm) its
    test, which does not compute in our doubles, reports neighbouring
    coplanar faces that do not overlap (seen on the real map's caps:
    faces 1 mm apart)."""
    points = np.asarray(mesh.points, dtype=np.float64)
    faces = triangles(mesh)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=points, face_matrix=np.asarray(faces, dtype=np.int32)))
    ms.compute_selection_by_self_intersections_per_face()
    flagged = np.nonzero(ms.current_mesh().face_selection_array())[0]
    def apart(i, j):
        a, b = points[faces[i]], points[faces[j]]
        boxes_apart = (a.max(0) < b.min(0) - 1e-9).any() or (b.max(0) < a.min(0) - 1e-9).any()
        return boxes_apart or disjoint_coplanar(points, faces[i], faces[j])
    return sum(1 for i in flagged if any(not apart(i, j) for j in flagged if j != i))


def disjoint_coplanar(points, a, b):
    """Whether triangles a and b (vertex indices) lie in one plane (to
    1e-9 mm) and their interiors are disjoint there (a separating axis
    among their edge normals; touching along a shared edge or vertex is
    disjoint). False when they are not coplanar."""
    A, B = points[a], points[b]
    n = np.cross(A[1] - A[0], A[2] - A[0])
    n /= np.linalg.norm(n)
    if np.abs((np.vstack([A, B]) - A[0]) @ n).max() > 1e-9:
        return False
    u = A[1] - A[0]
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    P, Q = (A - A[0]) @ np.c_[u, w], (B - A[0]) @ np.c_[u, w]
    for T in (P, Q):
        for k in range(3):
            e = T[(k + 1) % 3] - T[k]
            axis = np.array([-e[1], e[0]])
            p, q = P @ axis, Q @ axis
            if p.max() <= q.min() + 1e-12 or q.max() <= p.min() + 1e-12:
                return True
    return False


@pytest.mark.parametrize("name", CASES)
def test_cell_quality_agrees_with_pyvista(name):
    dir = case(name)
    vol = pv.read(dir / "volume.vtu")
    assert set(vol.celltypes) == {pv.CellType.TETRA}
    sj = vol.cell_quality("scaled_jacobian").cell_data["scaled_jacobian"]
    ours = report(dir)["conforming"]
    assert int((sj <= 0).sum()) == ours["inverted_tets"] == 0
    assert sj.min() == pytest.approx(ours["quality"]["scaled_jacobian"]["min"], rel=1e-6, abs=1e-9)
    # Every node is used by a cell (nothing for a solver to trip over).
    cells = vol.cells.reshape(-1, 5)[:, 1:]
    assert len(np.unique(cells)) == vol.n_points


@pytest.mark.parametrize("name", CASES)
def test_no_intersections_for_pymeshlab(name):
    dir = case(name)
    complex_ = pv.read(dir / "surfaces.vtp")
    assert intersecting_faces(complex_) == report(dir)["conforming"]["complex_crossings"] == 0
    for f in sorted(dir.glob("*.vtp")):
        if f.name != "surfaces.vtp":
            s = pv.read(f)
            assert intersecting_faces(s) == 0, f.name
            assert s.is_manifold, f.name


@pytest.mark.parametrize("name", CASES)
def test_interfaces_share_their_vertices(name):
    dir = case(name)
    vol = pv.read(dir / "volume.vtu")
    complex_ = pv.read(dir / "surfaces.vtp")
    # One node per position: shared, not duplicated.
    assert len(np.unique(vol.points, axis=0)) == vol.n_points
    points = {s: {tuple(p) for p in pv.read(dir / f"{s}.vtp").points}
              for s in ["LV", "RV", "LA", "RA", "Myo", "Ao", "PA"]}
    names = {1: "LV", 2: "RV", 3: "LA", 4: "RA", 5: "Myo", 6: "Ao", 7: "PA"}
    # Each interface face of LV|Myo, say, has its corners on both surfaces.
    region = vol.cell_data["StructureId"]
    cells = vol.cells.reshape(-1, 5)[:, 1:]
    faces = np.sort(np.concatenate([cells[:, [1, 2, 3]], cells[:, [0, 2, 3]],
                                    cells[:, [0, 1, 3]], cells[:, [0, 1, 2]]]), axis=1)
    owner = np.tile(np.arange(len(cells)), 4)
    order = np.lexsort(faces.T[::-1])
    f, o = faces[order], owner[order]
    same = (f[1:] == f[:-1]).all(axis=1)
    a, b = region[o[:-1][same]], region[o[1:][same]]
    differ = a != b
    shared = f[:-1][same][differ]
    assert len(shared) > 100
    for tri, la, lb in zip(shared, a[differ], b[differ]):
        for v in tri:
            p = tuple(vol.points[v])
            assert p in points[names[la]] and p in points[names[lb]]
    # And the complex is exactly the boundary and interface faces.
    boundary = (~np.concatenate([same, [False]])) & (~np.concatenate([[False], same]))
    assert complex_.n_cells == len(shared) + int(boundary.sum())
