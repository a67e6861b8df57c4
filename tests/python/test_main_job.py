"""The README's first command (scripts/run-default) on the shipped model:
it sets itself up, generates and validates a small cohort, and what it
writes loads in pyvista and nibabel with the documented arrays. One subject
per type (CHDMESH_DEFAULT_N=1) to keep CI short."""
import csv
import json
import os
import subprocess
from pathlib import Path

import nibabel as nib
import numpy as np
import pyvista as pv

ROOT = Path(__file__).resolve().parents[2]
TYPES = ["Normal", "VSD", "VSD+ToF", "VSD+TGA", "VSD+PuA"]


def test_run_default_output_loads_in_pyvista(tmp_path):
    out = tmp_path / "cohort"
    env = dict(os.environ, CHDMESH_DEFAULT_N="1")
    run = subprocess.run(["bash", str(ROOT / "scripts" / "run-default"), str(out)], capture_output=True, text=True, env=env)
    assert run.returncode in (0, 2), run.stderr[-2000:]
    assert "Done (exit" in run.stdout
    rows = list(csv.DictReader(open(out / "manifest.csv")))
    assert [r["type"] for r in rows] == TYPES
    assert (out / "contact-sheet.png").read_bytes()[1:4] == b"PNG"
    for r in rows:
        d = out / r["subject"]
        rec = json.loads((d / "record.json").read_text())
        assert rec["passed"] == (r["passed"] == "true")
        surf = pv.read(d / "surfaces.vtp")
        assert sorted(set(surf.cell_data["StructureId"])) == list(range(1, 8))
        assert surf.cell_data["StructureId"].dtype == np.int32
        vol = pv.read(d / "volume.vtu")
        assert set(vol.celltypes) == {pv.CellType.TETRA}
        assert vol.n_cells == sum(s["tets"] for s in rec["structures"])
        assert (vol.point_data["GlobalNodeID"] == np.arange(1, vol.n_points + 1)).all()
        for s in rec["structures"]:
            m = pv.read(d / f"{s['name']}.vtp")
            assert m.n_points == s["vertices"] and m.n_cells == s["faces"]
            # Zero intersections within a structure is the gate the record reports.
            assert (s["intersecting_pairs"] == 0) or not rec["passed"]
        # The volume is one conforming mesh: pyvista finds no inverted tet
        # in a subject that passed, as the record's gate says.
        v = rec["volume"]
        sj = vol.cell_quality("scaled_jacobian").cell_data["scaled_jacobian"]
        assert int((sj <= 0).sum()) == v["quality_after"]["non_positive_volumes"]
        assert (v["complex_crossings"] == 0 and (sj > 0).all()) or not rec["passed"]
        assert len(np.unique(vol.points, axis=0)) == vol.n_points, "shared, not duplicated, vertices"
        check_caps_lie_where_the_push_put_them(json.loads((d / "info.json").read_text()), surf)
        img = nib.load(d / "labels.nii.gz")
        assert set(np.unique(np.asarray(img.dataobj))) <= set(range(8))


def check_caps_lie_where_the_push_put_them(info, surf):
    """Each cap's plane in info.json is the subject's, not the template's:
    its origin at the cap faces' area-weighted centroid, its normal their
    mean outward normal, every cap point within the recorded plane deviation
    of the plane and the radius of the origin; and the caps are flat (moved
    onto their planes after the push): within 0.01 mm, read from the file."""
    face_id = np.asarray(surf.cell_data["ModelFaceID"])
    tri = surf.faces.reshape(-1, 4)[:, 1:]
    assert info["caps"], "the shipped model's templates have caps"
    for cap in info["caps"]:
        x = surf.points[tri[face_id == cap["tag"]]]
        assert len(x), cap["name"]
        n = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]) / 2
        area = np.linalg.norm(n, axis=1)
        centroid = (x.mean(axis=1) * area[:, None]).sum(0) / area.sum()
        mean_normal = n.sum(0) / np.linalg.norm(n.sum(0))
        origin, normal = np.array(cap["origin_mm"]), np.array(cap["normal"])
        assert np.linalg.norm(centroid - origin) < 0.5 + cap["max_plane_deviation_mm"], cap
        assert np.degrees(np.arccos(min(1.0, mean_normal @ normal))) < 10, cap
        d = x.reshape(-1, 3) - origin
        t = d @ normal
        assert np.abs(t).max() <= 2 * cap["max_plane_deviation_mm"] + 1e-6, cap
        assert np.abs(t).max() <= 0.01, cap
        assert np.linalg.norm(d - t[:, None] * normal, axis=1).max() <= cap["radius_mm"] + 1e-6, cap
