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
    kinds = {p["name"]: p["kind"] for p in info(case())["patches"]}
    assert kinds["LV_Myo"] == "endocardium" and kinds["Myo_background"] == "epicardium"
    assert kinds["LV_LA"] == kinds["LV_Ao"] == kinds["RV_PA"] == "valve-plane"
    # The real map's atria and great arteries touch where the wall between
    # them is too thin to segment.
    assert kinds["RA_Ao"] == kinds["Ao_PA"] == "contact"
    assert kinds["LA_RA"] == "septal-opening"
    assert kinds["Ao_background"] == "wall"


def test_the_solid_faces_partition_its_boundary_and_include_a_base():
    """svMultiPhysics' solid faces, read as a user reads them: every boundary
    triangle of the solid in exactly one of lv_endocardium, rv_endocardium,
    epicardium and base; the base with the area info.json gives, and in
    mesh.msh as the group `base` and in openCARP as base.surf and base.vtx."""
    dir = case()
    solid = meshio.read(dir / "svmp" / "solid" / "mesh-complete.mesh.vtu")
    tets = solid.cells_dict["tetra"]
    faces = np.sort(np.concatenate([tets[:, [0, 1, 2]], tets[:, [0, 1, 3]],
                                    tets[:, [0, 2, 3]], tets[:, [1, 2, 3]]]), axis=1)
    uniq, count = np.unique(faces, axis=0, return_counts=True)
    boundary = {tuple(f) for f in uniq[count == 1]}
    named, areas = {}, {}
    for f in sorted((dir / "svmp" / "solid" / "mesh-surfaces").glob("*.vtp")):
        s = pv.read(f)
        ids = np.asarray(s.point_data["GlobalNodeID"]) - 1
        tri = ids[s.faces.reshape(-1, 4)[:, 1:]]
        named[f.stem] = [tuple(t) for t in np.sort(tri, axis=1)]
        areas[f.stem] = s.area
    assert set(named) == {"lv_endocardium", "rv_endocardium", "epicardium", "base"}
    every = [t for ts in named.values() for t in ts]
    assert len(every) == len(set(every)), "a triangle in two faces"
    assert set(every) == boundary, "the faces do not cover the solid's boundary"
    i = info(dir)
    by_name = {f["name"]: f for f in i["solid_faces"]}
    assert set(by_name) == set(named)
    for name, f in by_name.items():
        assert f["facets"] == len(named[name]), name
        assert abs(f["area_mm2"] - areas[name]) < 1e-6 * areas[name], name
    assert areas["base"] > 100.0, areas
    assert i["markers"]["base"] == [90, 2]
    msh = (dir / "mesh.msh").read_text()
    assert '2 90 "base"' in msh
    carp = dir / "opencarp"
    surf = (carp / "base.surf").read_text().split("\n")
    vtx = (carp / "base.vtx").read_text().split()
    assert int(surf[0]) > 0 and vtx[1] == "intra" and int(vtx[0]) == len(vtx) - 2


def face_nodes(dir, face):
    """0-based solid-mesh nodes of a svMultiPhysics face file."""
    f = pv.read(dir / "svmp" / "solid" / "mesh-surfaces" / f"{face}.vtp")
    ids = np.asarray(f.point_data["GlobalNodeID"])
    assert ids.dtype == np.int32
    return ids - 1


def test_scikit_fem_solves_the_fibres_laplace_problem_as_we_do():
    """A real FE code on the exported solid: LV endocardium 1, epicardium and
    RV endocardium 0 (the fibres' phi_lv, LV endo winning where faces meet)."""
    import skfem
    from skfem.models.poisson import laplace
    dir = case()
    m = meshio.read(dir / "svmp" / "solid" / "mesh-complete.mesh.vtu")
    p, t = m.points, m.cells_dict["tetra"]
    basis = skfem.Basis(skfem.MeshTet(p.T.copy(), t.T.copy()), skfem.ElementTetP1())
    A = laplace.assemble(basis)
    x = np.zeros(len(p))
    fixed = []
    for face, value in [("epicardium", 0.0), ("rv_endocardium", 0.0), ("lv_endocardium", 1.0)]:
        n = face_nodes(dir, face)
        x[n] = value
        fixed.append(n)
    u = skfem.solve(*skfem.condense(A, x=x, D=np.unique(np.concatenate(fixed))))
    ours = meshio.read(dir / "fibres.vtu")
    assert np.array_equal(ours.points.view(np.uint64), p.view(np.uint64))
    phi = ours.point_data["phi_lv"]
    # Both solve the same discrete problem; ours stops at relative residual 1e-10.
    assert np.abs(u - phi).max() < 1e-6
    # P1 on tets keeps the discrete maximum principle exactly only without
    # obtuse dihedral angles; Mesh_3's cells have some, so a slight
    # undershoot is expected (-0.004 on this mesh). An inverted tet gives
    # far more (the issue saw -0.029 on a subject with 3).
    assert -0.01 < u.min() and u.max() < 1.01, (u.min(), u.max())


def test_fibres_are_orthonormal_and_one_per_solid_element():
    dir = case()
    solid = meshio.read(dir / "svmp" / "solid" / "mesh-complete.mesh.vtu")
    n = len(solid.cells_dict["tetra"])
    dirs = {}
    for family in ["fibre", "sheet", "normal"]:
        f = meshio.read(dir / "svmp" / "solid" / f"{family}.vtu")
        d = f.cell_data["FIB_DIR"][0]
        assert d.shape == (n, 3) and d.dtype == np.float64
        assert np.array_equal(f.points.view(np.uint64), solid.points.view(np.uint64))
        dirs[family] = d
    for d in dirs.values():
        assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-9)
    assert np.abs((dirs["fibre"] * dirs["sheet"]).sum(axis=1)).max() < 1e-9
    # Right-handed: fibre x sheet = normal.
    assert np.allclose(np.cross(dirs["fibre"], dirs["sheet"]), dirs["normal"], atol=1e-9)


@pytest.mark.parametrize("domain", ["fluid", "solid"])
def test_svmp_domain_folders_follow_the_loader_rules(domain):
    dir = case() / "svmp" / domain
    vol = pv.read(dir / "mesh-complete.mesh.vtu")
    cells = vol.cells.reshape(-1, 5)[:, 1:]
    # The loader hashes node coordinates and refuses a mesh where two coincide
    # (the fluid's split contacts keep their two sides apart).
    points = np.ascontiguousarray(vol.points, dtype=np.float64)
    assert len(np.unique(points.view(np.uint64).reshape(-1, 3), axis=0)) == len(points)
    for f in sorted((dir / "mesh-surfaces").glob("*.vtp")):
        s = pv.read(f)
        gid = np.asarray(s.point_data["GlobalNodeID"])
        eid = np.asarray(s.cell_data["GlobalElementID"])
        assert gid.dtype == np.int32 and eid.dtype == np.int32, f.name
        # Coordinates bit-identical to the volume's nodes they name.
        assert np.array_equal(np.asarray(s.points).view(np.uint64),
                              np.asarray(vol.points)[gid - 1].view(np.uint64)), f.name
        # Each triangle's parent tet holds its three nodes.
        tri = gid[s.faces.reshape(-1, 4)[:, 1:]] - 1
        parent = cells[eid - 1]
        assert all(set(a) <= set(b) for a, b in zip(tri, parent)), f.name
    domain_ids = meshio.read(dir.parent / "domains.vtu").cell_data["DOMAIN_ID"][0]
    assert set(np.unique(domain_ids)) == {1, 2}
    xml = (dir.parent / "solver.xml").read_text()
    for f in (dir / "mesh-surfaces").glob("*.vtp"):
        assert f'name="{f.stem}"' in xml


def test_opencarp_files_match_the_volume():
    dir = case()
    vol = meshio.read(dir / "volume.vtu")
    oc = dir / "opencarp"
    pts = np.loadtxt(oc / "heart.pts", skiprows=1)
    assert np.allclose(pts, vol.points * 1000.0, rtol=0, atol=1e-9)  # micrometres
    lines = (oc / "heart.elem").read_text().split("\n")
    assert int(lines[0]) == len(vol.cells[0].data)
    elem = [l.split() for l in lines[1:] if l]
    assert all(e[0] == "Tt" for e in elem)
    assert np.array_equal(np.array([e[1:5] for e in elem], dtype=np.int64), vol.cells[0].data)
    assert np.array_equal(np.array([e[5] for e in elem], dtype=np.int32), vol.cell_data["StructureId"][0])
    lon = (oc / "heart.lon").read_text().split("\n")
    assert lon[0] == "2" and len([l for l in lon[1:] if l]) == len(elem)
    apex = (oc / "apex.vtx").read_text().split()
    assert apex[:2] == ["1", "intra"] and 0 <= int(apex[2]) < len(pts)


def test_scikit_fem_solves_a_laplace_problem_on_the_exported_fluid():
    """Each ventricle's endocardium 1, the great arteries' walls and caps 0
    on the fluid domain (every pool, cut open along the closed contacts:
    two pieces, left and right heart), against our solution
    (tests/conforming.rs writes it from the volume read back, where the
    caps are still part of ao_background and pa_background)."""
    import skfem
    from skfem.models.poisson import laplace
    dir = case()
    m = meshio.read(dir / "svmp" / "fluid" / "mesh-complete.mesh.vtu")
    p, t = m.points, m.cells_dict["tetra"]
    A = laplace.assemble(skfem.Basis(skfem.MeshTet(p.T.copy(), t.T.copy()), skfem.ElementTetP1()))
    x, fixed = np.zeros(len(p)), []
    faces = dir / "svmp" / "fluid" / "mesh-surfaces"
    info = json.loads((dir / "info.json").read_text())
    caps = [c["name"].lower() for c in info["caps"] if c["structure"] in ("Ao", "PA")]
    assert "ao_outlet" in caps and "pa_left" in caps, caps
    walls = [("ao_background", 0.0), ("pa_background", 0.0), ("lv_myo", 1.0), ("rv_myo", 1.0)]
    for face, value in walls + [(c, 0.0) for c in caps]:
        f = pv.read(faces / f"{face}.vtp")
        n = np.asarray(f.point_data["GlobalNodeID"]) - 1
        x[n] = value
        fixed.append(n)
    # The closed LA|RA contact is a wall on each side, not a passage.
    assert (faces / "la_ra.vtp").is_file() and (faces / "ra_la.vtp").is_file()
    u = skfem.solve(*skfem.condense(A, x=x, D=np.unique(np.concatenate(fixed))))
    ours = meshio.read(dir / "fluid-laplace.vtu")
    assert np.array_equal(ours.points.view(np.uint64), p.view(np.uint64))
    assert np.abs(u - ours.point_data["u"]).max() < 1e-6
    assert -0.01 < u.min() and u.max() < 1.01, (u.min(), u.max())
