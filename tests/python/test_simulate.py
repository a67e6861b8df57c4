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
    assert run.returncode == 2 and "unknown demonstration" in run.stderr, run.stderr
