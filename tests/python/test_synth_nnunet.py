"""Cross-checks synthetic image-segmentation pairs with nibabel.

A 100-case nnU-Net export of a phantom cohort (made here, 64^3 at 2.5 mm so
that it takes seconds): nibabel loads every image and label map in full;
each pair has bit-identical affines and headers' geometry; the labels are
the dataset.json's consecutive integers; dataset.json has nnU-Net v2's
required keys (channel_names, labels, numTraining, file_ending) with the
values nnU-Net expects; the images are int16 HU with air, fat, myocardium
and contrast where the labels say. The same seed gives the same bytes.

The binary is $CHDMESH_BIN if set, else <repo>/target/release/chdmesh.
"""

import csv
import hashlib
import json
import os
import subprocess
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
N_CASES = 100
LABELS = {"background": 0, "LV": 1, "RV": 2, "LA": 3, "RA": 4, "Myo": 5, "Ao": 6, "PA": 7}


def chdmesh_bin():
    path = Path(os.environ.get("CHDMESH_BIN") or ROOT / "target" / "release" / "chdmesh")
    if not path.is_file():
        pytest.fail(f"{path} not found: run `cargo build --release` or set CHDMESH_BIN")
    return str(path)


def run(*args):
    cmd = [chdmesh_bin(), *map(str, args)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr}"
    return proc


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    root = tmp_path_factory.mktemp("nnunet")
    cohort = root / "cohort"
    run("phantom", "--out", cohort, "--n", N_CASES, "--size", 64, "--spacing", 2.5, "--seed", 3)
    ds = root / "nnUNet_raw" / "Dataset042_CHD"
    run("nnunet-export", "--out", ds, "--phantoms", cohort, "--seed", 11)
    return root, cohort, ds


def test_dataset_json_has_the_nnunet_v2_keys(export):
    _, _, ds = export
    meta = json.loads((ds / "dataset.json").read_text())
    for key in ("channel_names", "labels", "numTraining", "file_ending"):
        assert key in meta, key
    assert meta["channel_names"] == {"0": "CT"}
    assert meta["labels"] == LABELS
    assert meta["numTraining"] == N_CASES
    assert meta["file_ending"] == ".nii.gz"
    assert len(meta["chd_types"]) == N_CASES
    images = sorted(p.name for p in (ds / "imagesTr").iterdir())
    labels = sorted(p.name for p in (ds / "labelsTr").iterdir())
    assert len(images) == len(labels) == N_CASES
    assert [n.replace("_0000.nii.gz", "") for n in images] == [n.replace(".nii.gz", "") for n in labels]
    with open(ds / "cases.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == N_CASES and all(r["source"] == "phantom" for r in rows)
    assert {r["type"] for r in rows} == set(meta["chd_types"].values())


def test_nibabel_loads_every_pair_with_identical_geometry(export):
    _, _, ds = export
    meta = json.loads((ds / "dataset.json").read_text())
    for case in meta["chd_types"]:
        img = nib.load(str(ds / "imagesTr" / f"{case}_0000.nii.gz"))
        lab = nib.load(str(ds / "labelsTr" / f"{case}.nii.gz"))
        image = np.asarray(img.dataobj)  # every voxel decoded
        labels = np.asarray(lab.dataobj)
        assert image.shape == labels.shape == lab.shape
        assert image.dtype == np.int16, image.dtype
        assert np.array_equal(img.affine, lab.affine), case  # bit-identical
        assert np.array_equal(img.header.get_sform(), lab.header.get_sform()), case
        assert np.array_equal(img.header.get_qform(), lab.header.get_qform()), case
        assert set(np.unique(labels)) <= set(LABELS.values())
        # Air outside the body, contrast in the pools, myocardium between.
        assert image.min() <= -900, case
        pools = np.isin(labels, [1, 2, 3, 4, 6, 7])
        myo = labels == 5
        assert np.median(image[pools]) > np.median(image[myo]) + 100, case
        assert np.median(image[labels == 0]) < np.median(image[myo]), case


def test_same_seed_same_bytes(export):
    root, cohort, ds = export
    again = root / "again" / "Dataset042_CHD"
    # Ten cases are enough to compare; --limit keeps their ids and streams.
    run("nnunet-export", "--out", again, "--phantoms", cohort, "--seed", 11, "--limit", 10)

    def digest(path):
        return hashlib.sha256(path.read_bytes()).hexdigest()

    for name in ("case_0000_0000.nii.gz", "case_0009_0000.nii.gz"):
        assert digest(ds / "imagesTr" / name) == digest(again / "imagesTr" / name), name
