"""Cross-checks chdmesh's NIfTI reader against nibabel.

Runs `chdmesh info FILE --labels mmwhs --json` and compares dims, spacing,
affine and per-structure voxel counts with what nibabel reads from the same
file: the real MMWHS map, and files nibabel writes itself with rotated,
flipped and permuted orientations and float32 labels.

The binary is $CHDMESH_BIN if set, else <repo>/target/release/chdmesh.
Run with: .venv-test/bin/python -m pytest tests/python
"""

import json
import os
import subprocess
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
REAL_MAP = ROOT.parent / "shared" / "data" / "real" / "wh.nii.gz"

# MMWHS file value -> internal structure name (the JSON's count keys).
MMWHS = {1: "Myo", 2: "LA", 3: "LV", 4: "RA", 5: "RV", 6: "Ao", 7: "PA"}


def chdmesh_bin():
    path = Path(os.environ.get("CHDMESH_BIN") or ROOT / "target" / "release" / "chdmesh")
    if not path.is_file():
        pytest.fail(f"{path} not found: run `cargo build --release` or set CHDMESH_BIN")
    return str(path)


def info(path, labels="mmwhs"):
    cmd = [chdmesh_bin(), "info", str(path), "--labels", labels, "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr}"
    return json.loads(proc.stdout)


def nibabel_counts(img):
    """Voxel counts by structure name, from nibabel's (scaled) data."""
    data = np.asarray(img.dataobj)
    values = np.rint(data).astype(np.int64)
    assert np.array_equal(values, data), "test data must be integral"
    assert values.min() >= 0 and values.max() <= 7, "test data must use MMWHS labels"
    per_value = np.bincount(values.ravel(), minlength=8)
    counts = {"background": int(per_value[0])}
    counts.update({name: int(per_value[v]) for v, name in MMWHS.items()})
    return counts


def assert_matches_nibabel(report, path):
    img = nib.load(str(path))
    assert report["dims"] == list(img.shape[:3])
    zooms = np.asarray(img.header.get_zooms()[:3], dtype=float)
    assert np.allclose(report["spacing"], zooms, rtol=1e-6, atol=1e-6), (report["spacing"], zooms)
    affine = np.asarray(report["affine"], dtype=float)
    assert affine.shape == (4, 4)
    assert np.allclose(affine, img.affine, rtol=0, atol=1e-4), f"chdmesh:\n{affine}\nnibabel:\n{img.affine}"
    assert report["counts"] == nibabel_counts(img)


def test_real_map_matches_nibabel():
    assert REAL_MAP.is_file(), f"missing test data {REAL_MAP}"
    report = info(REAL_MAP)
    assert Path(report["file"]).name == REAL_MAP.name
    assert_matches_nibabel(report, REAL_MAP)


def rotation(axis, angle):
    """Rotation matrix about `axis` by `angle` (Rodrigues)."""
    axis = np.asarray(axis, dtype=float)
    x, y, z = axis / np.linalg.norm(axis)
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def oriented_affine(rot, zooms, offset):
    """Voxel axes permuted against RAS (i -> -y, j -> +z, k -> +x: left-handed,
    so the qform needs qfac -1), then rotated."""
    permute_flip = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    affine = np.eye(4)
    affine[:3, :3] = rot @ permute_flip @ np.diag(zooms)
    affine[:3, 3] = offset
    return affine


def block_labels(shape):
    """Every MMWHS label, in blocks of different sizes, plus background."""
    i, j, k = np.indices(shape)
    labels = (i // 3 + 2 * (j // 4) + 3 * (k // 5)) % 8
    labels[: shape[0] // 4] = 0
    return labels


ZOOMS = (0.8, 1.2, 0.5)


@pytest.mark.parametrize("case", ["sform_over_qform", "qform_only"])
def test_file_written_by_nibabel(tmp_path, case):
    shape = (19, 23, 17)
    data = block_labels(shape).astype(np.float32)
    sform = oriented_affine(rotation([1.0, -0.5, 0.3], 0.7), ZOOMS, [-31.5, 12.25, 80.0])
    # A different orientation with the same voxel sizes, so that the zooms
    # (pixdim, set from the qform) agree with the sform's column norms.
    qform = oriented_affine(rotation([0.2, 1.0, 0.1], -1.9), ZOOMS, [5.0, -6.0, 7.0])
    img = nib.Nifti1Image(data, None)
    if case == "sform_over_qform":
        img.set_qform(qform, code=1)
        img.set_sform(sform, code=1)
        expected = sform
    else:
        img.set_sform(sform, code=0)
        img.set_qform(qform, code=1)
        expected = qform
    path = tmp_path / f"{case}.nii.gz"
    nib.save(img, str(path))

    saved = nib.load(str(path))
    assert saved.get_data_dtype() == np.float32
    assert np.allclose(saved.affine, expected, atol=1e-5), "nibabel kept the intended affine"
    if case == "qform_only":
        assert saved.header["pixdim"][0] == -1
    assert_matches_nibabel(info(path), path)
