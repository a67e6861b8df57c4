"""Our rule-based fibres against an independent LDRB: fenicsx-ldrb 0.2 on
DOLFINx 0.11 (.venv-fem, from scripts/setup), through
scripts/checks/fibres-vs-ldrb, on the exported solid of a generated Normal
subject of the shipped model, with our face files as its markers and the
same angles.

- `--fibre-rule bayer` is Bayer et al.'s algorithm as written, which
  fenicsx-ldrb follows: the two agree cell by cell (median within 5
  degrees; the tail is where the algorithm's bi-slerp jumps between members
  of the fibre's sign class).
- `linear` (the default) follows the rule as stated, linear helix in depth
  (tests/fibres.rs, on an analytic shell); it differs from the algorithm
  mid-wall by about 30 degrees, which this measures too.
"""
import os
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BIN = os.environ.get("CHDMESH_BIN", str(ROOT / "target" / "release" / "chdmesh"))
CACHE = ROOT / "target" / "conforming-cache"


def compare(tmp_path, rule):
    out = tmp_path / rule
    run = subprocess.run([BIN, "generate", "--model", str(ROOT / "models" / "default-model"),
                          "--type", "Normal", "--out", str(out), "--svmp", "--fibres",
                          "--fibre-rule", rule, "--cache", str(CACHE)],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    check = subprocess.run(["bash", str(ROOT / "scripts" / "checks" / "fibres-vs-ldrb"),
                            str(out / "Normal_0000")], capture_output=True, text=True)
    assert check.returncode == 0, check.stderr[-3000:]
    line = check.stdout.strip().splitlines()[-1]
    m = re.search(r"median ([\d.]+) deg, 90th ([\d.]+); endo ([\d.]+)/([\d.]+); "
                  r"mid ([\d.]+)/([\d.]+); epi ([\d.]+)/([\d.]+)", line)
    assert m, line
    v = [float(x) for x in m.groups()]
    print(rule, line)
    return {"median": v[0], "p90": v[1], "endo": v[2:4], "mid": v[4:6], "epi": v[6:8]}


def test_bayer_rule_matches_fenicsx_ldrb_and_linear_differs_by_the_rule(tmp_path):
    bayer = compare(tmp_path, "bayer")
    assert bayer["median"] <= 5.0, bayer
    assert bayer["endo"][0] <= 5.0 and bayer["epi"][0] <= 5.0, bayer
    linear = compare(tmp_path, "linear")
    # Mid-wall, the stated rule (helix 0) and the algorithm (helix 30 for
    # +60/-60) are 30 degrees apart.
    assert 20.0 <= linear["mid"][0] <= 45.0, linear
    assert linear["median"] > bayer["median"], (linear, bayer)
