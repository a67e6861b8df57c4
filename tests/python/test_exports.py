"""The readers solver users go through open what we write (src/export/).

meshio (FEniCS, scikit-fem and SfePy read through it) must read the default
`volume.vtu` with integer cells, and `mesh.msh`; the `gmsh` wheel's API must
open `mesh.msh` and list the physical groups that `info.json` names. The
sample is the real map through `chdmesh mesh --gmsh`, written by the Rust
test `conforming::mesh_writes_a_conforming_volume` into
target/conforming-samples/mesh/, and the messy variants beside it (volume
and info.json only).
"""
import json
from pathlib import Path

import gmsh
import meshio
import numpy as np
import pytest
import pyvista as pv

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "target" / "conforming-samples"
STRUCTURES = {1: "LV", 2: "RV", 3: "LA", 4: "RA", 5: "Myo", 6: "Ao", 7: "PA"}


def case(name="mesh"):
    p = SAMPLES / name
    if not (p / "info.json").is_file():
        pytest.fail(f"{p} is missing: run `cargo test --release --test all conforming::` first")
    return p


def info(dir):
    return json.loads((dir / "info.json").read_text())


@pytest.mark.parametrize("name", ["mesh", "messy-islands", "messy-bridges"])
def test_meshio_reads_the_volume_as_vtk_does(name):
    dir = case(name)
    m = meshio.read(dir / "volume.vtu")
    ref = pv.read(dir / "volume.vtu")
    assert [c.type for c in m.cells] == ["tetra"]
    tets = m.cells[0].data
    assert np.issubdtype(tets.dtype, np.integer), tets.dtype
    assert np.array_equal(tets, ref.cells.reshape(-1, 5)[:, 1:])
    assert np.array_equal(m.points.view(np.uint64), np.asarray(ref.points).view(np.uint64))
    region = m.cell_data["StructureId"][0]
    assert region.dtype == np.int32
    # The label table lives in info.json, with the units.
    i = info(dir)
    assert i["units"]["length"] == "mm"
    cells = {name: tag for name, (tag, dim) in i["markers"].items() if dim == 3}
    assert cells == {STRUCTURES[t]: t for t in np.unique(region)}


def test_meshio_reads_the_gmsh_file_with_its_groups():
    dir = case()
    vol = meshio.read(dir / "volume.vtu")
    msh = meshio.read(dir / "mesh.msh")
    assert np.array_equal(msh.points.view(np.uint64), vol.points.view(np.uint64))
    # Cells by structure: each group holds exactly that structure's tets.
    region = vol.cell_data["StructureId"][0]
    for tag, name in STRUCTURES.items():
        want = vol.cells[0].data[region == tag]
        got = np.concatenate([b.data for b, p in zip(msh.cells, msh.cell_data["gmsh:physical"])
                              if b.type == "tetra" and p[0] == tag])
        assert np.array_equal(np.sort(got, axis=1), np.sort(want, axis=1)), name
    assert sum(len(b.data) for b in msh.cells if b.type == "tetra") == len(vol.cells[0].data)


def test_gmsh_lists_the_physical_groups_info_json_names():
    dir = case()
    markers = info(dir)["markers"]
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(dir / "mesh.msh"))
        groups = {gmsh.model.getPhysicalName(d, t): [t, d] for d, t in gmsh.model.getPhysicalGroups()}
        assert groups == markers
        # Facets of a patch: as many as surfaces.vtp has with its tag.
        complex_ = pv.read(dir / "surfaces.vtp")
        face_ids = np.asarray(complex_.cell_data["ModelFaceID"])
        for name, (tag, dim) in markers.items():
            if dim != 2:
                continue
            entities = gmsh.model.getEntitiesForPhysicalGroup(2, tag)
            n = sum(len(gmsh.model.mesh.getElements(2, e)[1][0]) for e in entities)
            assert n == int((face_ids == tag).sum()) > 0, name
    finally:
        gmsh.finalize()


def test_patch_tags_are_the_fixed_numbering():
    for name in ["mesh", "messy-islands"]:
        i = info(case(name))
        for p in i["patches"]:
            outside = 0 if p["outside"] == "background" else \
                [t for t, n in STRUCTURES.items() if n == p["outside"]][0]
            inside = [t for t, n in STRUCTURES.items() if n == p["inside"]][0]
            assert p["tag"] == 10 * inside + outside
            assert i["markers"][p["name"]] == [p["tag"], 2]
