"""scripts/simulate on a generated subject as exported: an EP activation
(viscous anisotropic eikonal in DOLFINx, .venv-fem) on svmp/solid with our
fibres, stimulated at the apex; and the clear errors for a folder it
cannot use."""
import json
import os
import shutil
import subprocess
from pathlib import Path

import meshio
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
BIN = os.environ.get("CHDMESH_BIN", str(ROOT / "target" / "release" / "chdmesh"))
CACHE = ROOT / "target" / "conforming-cache"
SIMULATE = ROOT / "scripts" / "simulate"


def generate(out, *exports):
    run = subprocess.run([BIN, "generate", "--model", str(ROOT / "models" / "default-model"),
                          "--type", "Normal", "--out", str(out), "--cache", str(CACHE), *exports],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    return out / "Normal_0000"


def test_ep_activates_the_solid_from_the_apex_faster_along_the_fibres(tmp_path):
    subject = generate(tmp_path / "g", "--svmp", "--fibres")
    run = subprocess.run(["bash", str(SIMULATE), "ep", str(subject)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads((subject / "simulation" / "ep" / "ep.json").read_text())
    assert report["converged"] and report["solves"][-1]["snes_reason"] > 0, report
    # A ventricle stimulated at one point, no Purkinje system: some 100-400 ms.
    assert 100.0 < report["total_activation_ms"] < 400.0, report
    # Along the fibres faster than across (prescribed 3:1; the 2 mm mesh
    # resolves the fibres' 120-degree turn through the wall with a few cells).
    assert report["anisotropy"] > 1.5, report
    assert 0.3 < report["apparent_cv_along_mm_per_ms"] < 0.7, report
    act = meshio.read(subject / "simulation" / "ep" / "activation.vtu")
    t = act.point_data["activation_ms"]
    assert t.min() == 0.0 and np.isclose(t.max(), report["total_activation_ms"])
    solid = meshio.read(subject / "svmp" / "solid" / "mesh-complete.mesh.vtu")
    assert np.array_equal(act.points, solid.points)


def test_a_folder_it_cannot_use_is_a_clear_error(tmp_path):
    bare = generate(tmp_path / "bare")
    run = subprocess.run(["bash", str(SIMULATE), "ep", str(bare)], capture_output=True, text=True)
    assert run.returncode == 2 and "no svmp/ folder" in run.stderr, run.stderr
    svmp_only = generate(tmp_path / "svmp", "--svmp")
    run = subprocess.run(["bash", str(SIMULATE), "ep", str(svmp_only)], capture_output=True, text=True)
    assert run.returncode == 2 and "no fibres.vtu" in run.stderr, run.stderr
    shutil.rmtree(svmp_only / "svmp" / "solid")
    (svmp_only / "fibres.vtu").write_text("")
    run = subprocess.run(["bash", str(SIMULATE), "ep", str(svmp_only)], capture_output=True, text=True)
    assert run.returncode == 2 and "mesh-complete" in run.stderr, run.stderr
    run = subprocess.run(["bash", str(SIMULATE), "cfd", str(bare)], capture_output=True, text=True)
    assert run.returncode == 2 and "no svmp/ folder" in run.stderr, run.stderr
    run = subprocess.run(["bash", str(SIMULATE), "flow", str(bare)], capture_output=True, text=True)
    assert run.returncode == 2 and "unknown demonstration" in run.stderr, run.stderr


def test_cfd_keeps_a_normal_hearts_circulations_apart_and_a_vsd_exchanges_flow(tmp_path):
    """Stokes on svmp/fluid as exported, with outlet resistances: every solve
    converges and conserves mass; the Normal heart's fluid is two regions
    with no shunt and Qp/Qs 1; the VSD's is one region whose defect carries
    flow from left to right."""
    reports = {}
    for kind in ["Normal", "VSD"]:
        out = tmp_path / kind
        run = subprocess.run([BIN, "generate", "--model", str(ROOT / "models" / "default-model"),
                              "--type", kind, "--out", str(out), "--cache", str(CACHE), "--svmp"],
                             capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        subject = next(out.glob("*_0000"))
        run = subprocess.run(["bash", str(SIMULATE), "cfd", str(subject)], capture_output=True, text=True)
        assert run.returncode == 0, run.stderr[-3000:]
        r = json.loads((subject / "simulation" / "cfd" / "cfd.json").read_text())
        assert r["converged"] and r["mass_imbalance"] < 1e-6, r
        assert abs(r["wall_flow_ml_per_s"]) < 1e-6 * r["inflow_ml_per_s"], r
        flow = meshio.read(subject / "simulation" / "cfd" / "flow.vtu")
        assert np.isfinite(flow.point_data["velocity_mm_per_s"]).all()
        reports[kind] = r
    normal, vsd = reports["Normal"], reports["VSD"]
    assert len(normal["regions"]) == 2 and abs(normal["shunt_fraction"]) < 1e-6, normal
    assert abs(normal["qp_qs"] - 1.0) < 1e-6, normal
    # The outlets' resistances: 90 mmHg (12 kPa) in the aorta at 5 L/min.
    assert abs(normal["outlet_pressures_pa"]["Ao_outlet"] - 12000.0) < 100.0, normal
    # Pulmonary resistance a sixth of the systemic: the VSD shunts left to right.
    assert len(vsd["regions"]) == 1 and vsd["shunt_fraction"] > 0.01 and vsd["qp_qs"] > 1.0, vsd


def test_cfd_refuses_a_cap_without_a_flow_direction(tmp_path):
    subject = generate(tmp_path / "g", "--svmp")
    info = json.loads((subject / "info.json").read_text())
    del info["caps"][0]["flow"]
    (subject / "info.json").write_text(json.dumps(info))
    run = subprocess.run(["bash", str(SIMULATE), "cfd", str(subject)], capture_output=True, text=True)
    assert run.returncode == 2 and "has no flow direction" in run.stderr, run.stderr
