#!/usr/bin/env python3
"""The bad-input corpus: hostile and broken inputs for every reader and
command, each with the outcome it must have.

    python3 tests/corpus/make_corpus.py OUT_DIR

writes the input files under OUT_DIR and OUT_DIR/cases.json. Each case:

- `name`, `reader` (what it attacks: nifti, vtk, stl, safetensors,
  model-config, sweep-toml, options, outputs) and `command` (the
  subcommand);
- `args`: the chdmesh arguments; `{dir}` is the case's own folder, `{model}`
  the shipped model, `{fuzz}` the fuzz regression inputs;
- `exit`: the exit code it must end with (1 for a usage or input error, 2
  only for a failed gate, 141 for a closed stdout, 0 for a success);
- `stderr`: substrings the error must contain (the file's name and the
  cause); `once`: substrings it must contain exactly once (an OS error is
  printed once, not once per layer);
- `stdout_closed`: stdout is a pipe whose reader has gone;
- `keep`: files (relative to the case folder) that must still hold the
  bytes they had before the run; `exists`: files the run must have written.

The harness (tests/corpus.rs) runs every case under /usr/bin/time -v and
fails on a panic, a signal, an abort, a wrong exit code or an RSS over 2 GB.
Standard library only; the output is the same bytes on every run.
"""

import gzip
import json
import math
import os
import struct
import sys
import zlib

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MODEL = os.path.join(ROOT, "models", "default-model")

CASES = []


def case(name, reader, args, exit, stderr=(), **extra):
    CASES.append(
        dict(name=name, reader=reader, command=args[0], args=args, exit=exit,
             stderr=list(stderr), **extra)
    )


def put(rel, data):
    path = os.path.join(OUT, rel)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        f.write(data)
    return path


def gz(data):
    """gzip with a fixed mtime, so the bytes do not depend on the clock."""
    return gzip.compress(data, compresslevel=6, mtime=0)


# ---------------------------------------------------------------------------
# NIfTI-1, field by field

def nifti(dims=(16, 16, 16), pixdim=(1.0, 1.0, 1.0), datatype=2, bitpix=8,
          data=None, sform=None, vox_offset=352.0, sizeof_hdr=348,
          magic=b"n+1\0", units=2, slope=0.0, inter=0.0, ndim=None):
    """A NIfTI-1 header and data; `sform` is three rows (None: the pixdim
    diagonal); `data` defaults to a box of LV (1) in the middle."""
    h = bytearray(352)
    struct.pack_into("<i", h, 0, sizeof_hdr)
    nd = len(dims) if ndim is None else ndim
    struct.pack_into("<8h", h, 40, nd, *(list(dims) + [1] * (7 - len(dims))))
    struct.pack_into("<hh", h, 70, datatype, bitpix)
    struct.pack_into("<8f", h, 76, 1.0, *(list(pixdim) + [1.0] * (7 - len(pixdim))))
    struct.pack_into("<f", h, 108, vox_offset)
    struct.pack_into("<ff", h, 112, slope, inter)
    h[123] = units
    if sform is None:
        sform = [[pixdim[0], 0, 0, 0], [0, pixdim[1], 0, 0], [0, 0, pixdim[2], 0]]
    struct.pack_into("<hh", h, 252, 0, 1)
    struct.pack_into("<12f", h, 280, *[v for row in sform for v in row])
    h[344:348] = magic
    if data is None:
        n = 1
        for d in dims:
            n *= d
        vox = bytearray(n * max(bitpix // 8, 1))
        if datatype == 2 and len(dims) == 3:
            nx, ny, nz = dims
            for k in range(nz // 4, 3 * nz // 4):
                for j in range(ny // 4, 3 * ny // 4):
                    for i in range(nx // 4, 3 * nx // 4):
                        vox[i + nx * (j + ny * k)] = 1
        data = bytes(vox)
    return bytes(h) + data


def nifti_cases():
    good = nifti()
    put("nifti/good.nii.gz", gz(good))
    bad = {
        "empty": (b"", ["empty"]),
        "short-header": (good[:100], ["header"]),
        "bad-sizeof-hdr": (nifti(sizeof_hdr=123), ["sizeof_hdr"]),
        "bad-magic": (nifti(magic=b"xyz\0"), ["magic"]),
        "dims-lie-huge": (nifti(dims=(30000, 30000, 30000), data=b"\0" * 64), ["voxels"]),
        "dim-negative": (nifti(dims=(16, -16, 16), data=b"\0" * 64), ["dim"]),
        "dim-zero": (nifti(dims=(16, 0, 16), data=b""), ["dim"]),
        "ndim-nine": (nifti(ndim=9), ["dim"]),
        "datatype-complex": (nifti(datatype=32, bitpix=64, data=b"\0" * 16), ["datatype"]),
        "pixdim-nan": (nifti(pixdim=(float("nan"), 1.0, 1.0)), ["pixdim"]),
        "pixdim-zero": (nifti(pixdim=(0.0, 1.0, 1.0), sform=[[0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]), ["affine"]),
        "vox-offset-beyond": (nifti(vox_offset=1e9), ["offset"]),
        "vox-offset-nan": (nifti(vox_offset=float("nan")), ["vox_offset"]),
        "data-truncated": (nifti()[:2000], ["truncated"]),
        "label-out-of-range": (nifti(data=bytes([9]) * 4096), ["9"]),
        "float-fractional-labels": (nifti(datatype=16, bitpix=32, data=struct.pack("<f", 1.5) * 4096), ["1.5"]),
        "float-nan-labels": (nifti(datatype=16, bitpix=32, data=struct.pack("<f", float("nan")) * 4096), ["NaN"]),
        "sform-nan": (nifti(sform=[[float("nan"), 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]), ["affine"]),
    }
    for name, (data, why) in sorted(bad.items()):
        put(f"nifti/{name}.nii", data)
        case(f"nifti-{name}", "nifti", ["diagnose", f"{{dir}}/nifti/{name}.nii"], 1,
             [f"{name}.nii"] + why)
        case(f"nifti-info-{name}", "nifti", ["info", f"{{dir}}/nifti/{name}.nii"], 1,
             [f"{name}.nii"] + why)
    # gzip: not gzip, truncated, garbage, and a bomb (a small map followed
    # by 512 MiB of zeros inside the stream: 0.5 MB on disk).
    compressed = gz(good)
    put("nifti/truncated.nii.gz", compressed[: len(compressed) // 2])
    put("nifti/garbage.nii.gz", b"\x1f\x8b\x08\x00" + bytes(range(256)) * 4)
    zeros = zlib.compressobj(9, zlib.DEFLATED, 31)
    bomb = zeros.compress(good)
    chunk = b"\0" * (1 << 20)
    for _ in range(512):
        bomb += zeros.compress(chunk)
    bomb += zeros.flush()
    put("nifti/gzip-bomb.nii.gz", bomb)
    for name, why in [("truncated", ["truncated"]),
                      ("garbage", ["gzip"]), ("gzip-bomb", ["bytes"])]:
        case(f"nifti-{name}", "nifti", ["diagnose", f"{{dir}}/nifti/{name}.nii.gz"], 1,
             [f"{name}.nii.gz"] + why)
    # Accepted as other readers accept them: the datatype decides the voxel
    # size (bitpix is redundant), a NaN scl_slope means no scaling (NIfTI-1:
    # only a finite non-zero slope scales), and a .nii.gz name on plain bytes
    # is read by its magic.
    put("nifti/bitpix-mismatch.nii", nifti(datatype=2, bitpix=16))
    put("nifti/scl-slope-nan.nii", nifti(slope=float("nan")))
    put("nifti/not-gzip.nii.gz", good)
    for name in ("bitpix-mismatch.nii", "scl-slope-nan.nii", "not-gzip.nii.gz"):
        case(f"nifti-accepted-{name}", "nifti", ["info", f"{{dir}}/nifti/{name}"], 0)
    # A readable map that is not a heart: never passes --expect.
    put("nifti/all-zero.nii.gz", gz(nifti(data=bytes(4096))))
    case("nifti-all-zero-expect", "nifti",
         ["diagnose", "{dir}/nifti/all-zero.nii.gz", "--expect", "Normal"], 2,
         ["not a heart"])
    # Geometry that collapses or explodes the meshes.
    put("nifti/sform-1e20.nii.gz", gz(nifti(sform=[[1, 0, 0, 1e20], [0, 1, 0, 1e20], [0, 0, 1, 1e20]])))
    put("nifti/pixdim-1e3.nii.gz", gz(nifti(pixdim=(1e3, 1e3, 1e3))))
    put("nifti/pixdim-1e30.nii.gz", gz(nifti(pixdim=(1e30, 1e30, 1e30))))
    put("nifti/pixdim-1e-4.nii.gz", gz(nifti(pixdim=(1e-4, 1e-4, 1e-4))))
    for name, why, extra in [
        ("sform-1e20", ["sform-1e20.nii.gz", "coordinates"], []),
        ("pixdim-1e3", ["pixdim-1e3.nii.gz", "triangles", "pixdim"], []),
        ("pixdim-1e30", ["pixdim-1e30.nii.gz", "pixdim"], []),
        ("pixdim-1e-4", ["pixdim-1e-4.nii.gz", "voxels"], ["--volume", "per-structure", "--smooth-mm", "1"]),
    ]:
        case(f"mesh-{name}", "nifti",
             ["mesh", f"{{dir}}/nifti/{name}.nii.gz", "-o", f"{{dir}}/out/mesh-{name}"] + extra, 1, why)
    for cmd in (["preview", "{dir}/nifti/{n}", "-o", "{dir}/out/p.png"],
                ["resample", "{dir}/nifti/{n}", "{dir}/out/r.nii.gz", "--spacing", "1"],
                ["relabel", "--from", "imagechd", "--to", "mmwhs", "{dir}/nifti/{n}", "{dir}/out/l.nii.gz"],
                ["synth-image", "{dir}/nifti/{n}", "-o", "{dir}/out/i.nii.gz"],
                ["fit", "--model", "{model}", "--diagnosis", "Normal", "--out", "{dir}/out/fit", "{dir}/nifti/{n}"]):
        for n, why in [("gzip-bomb.nii.gz", "bytes"), ("dims-lie-huge.nii", "voxels")]:
            args = [a.replace("{n}", n) for a in cmd]
            case(f"{cmd[0]}-{n}", "nifti", args, 1, [n, why])


# ---------------------------------------------------------------------------
# VTK XML

def vtp(points="0 0 0 1 0 0 0 1 0 0 0 1", conn="0 1 2 0 1 3 0 2 3 1 2 3",
        offsets="3 6 9 12", npoints=4, npolys=4, compressor="", points_array=None):
    pts = points_array or (
        f'<DataArray type="Float64" Name="Points" NumberOfComponents="3" format="ascii">{points}</DataArray>')
    comp = f' compressor="{compressor}"' if compressor else ""
    return (f'<?xml version="1.0"?>\n<VTKFile type="PolyData" version="0.1" byte_order="LittleEndian" '
            f'header_type="UInt32"{comp}><PolyData><Piece NumberOfPoints="{npoints}" NumberOfPolys="{npolys}">'
            f'<Points>{pts}</Points><Polys>'
            f'<DataArray type="Int64" Name="connectivity" format="ascii">{conn}</DataArray>'
            f'<DataArray type="Int64" Name="offsets" format="ascii">{offsets}</DataArray>'
            f'</Polys></Piece></PolyData></VTKFile>\n').encode()


def zlib_points(declared_block, real_bytes, npoints=4):
    """A binary zlib Points array whose one block header says
    `declared_block` bytes and whose data inflates to `real_bytes` zeros."""
    import base64
    data = zlib.compress(b"\0" * real_bytes, 9)
    header = struct.pack("<4I", 1, declared_block, declared_block, len(data))
    text = base64.b64encode(header).decode() + base64.b64encode(data).decode()
    return (f'<DataArray type="Float64" Name="Points" NumberOfComponents="3" format="binary">'
            f'{text}</DataArray>')


def vtk_cases():
    bad = {
        "empty.vtp": (b"", ["empty"]),
        "not-xml.vtp": (b"solid x\nendsolid\n" * 3, ["XML"]),
        "truncated.vtp": (vtp()[:150], ["truncated"]),
        "no-points.vtp": (vtp(npoints=0, points=""), ["no points"]),
        "npoints-lie.vtp": (vtp(npoints=10**12), ["point"]),
        "index-out-of-range.vtp": (vtp(conn="0 1 2 0 1 3 0 2 3 1 2 9"), ["out of range"]),
        "offset-decreasing.vtp": (vtp(offsets="3 6 2 12"), ["offset"]),
        "nan-coordinate.vtp": (vtp(points="nan 0 0 1 0 0 0 1 0 0 0 1"), ["non-finite"]),
        "unknown-compressor.vtp": (vtp(compressor="vtkLZMADataCompressor",
                                       points_array=zlib_points(96, 96)), ["compressor"]),
        # A zlib header that announces 4 GiB for 4 points, and one whose data
        # really inflates to 64 MiB (64 KiB on disk).
        "zlib-header-4gib.vtp": (vtp(compressor="vtkZLibDataCompressor",
                                     points_array=zlib_points(0xFFFFFFF0, 96)), ["announces"]),
        "zlib-bomb-64mib.vtp": (vtp(compressor="vtkZLibDataCompressor",
                                    points_array=zlib_points(1 << 26, 1 << 26)), ["announces"]),
        "zlib-npoints-lie.vtp": (vtp(compressor="vtkZLibDataCompressor", npoints=10**9,
                                     points_array=zlib_points(1 << 30, 1 << 20)), ["announces"]),
        "huge-coordinates.vtp": (vtp(points="1e300 0 0 1 0 0 0 1 0 0 0 1"), ["coordinate"]),
        "base64-garbage.vtp": (vtp(compressor="vtkZLibDataCompressor",
                                   points_array='<DataArray type="Float64" Name="Points" NumberOfComponents="3" format="binary">!!!!</DataArray>'),
                               ["base64"]),
    }
    for name, (data, why) in sorted(bad.items()):
        put(f"vtk/{name}", data)
        case(f"vtk-{name}", "vtk", ["validate", f"{{dir}}/vtk/{name}"], 1, [name] + why)
    vtu = (b'<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid" version="0.1" byte_order="LittleEndian">'
           b'<UnstructuredGrid><Piece NumberOfPoints="4" NumberOfCells="1"><Points>'
           b'<DataArray type="Float64" Name="Points" NumberOfComponents="3" format="ascii">0 0 0 1 0 0 0 1 0 0 0 1</DataArray>'
           b'</Points><Cells><DataArray type="Int64" Name="connectivity" format="ascii">0 1 2 3</DataArray>'
           b'<DataArray type="Int64" Name="offsets" format="ascii">4</DataArray>'
           b'<DataArray type="UInt8" Name="types" format="ascii">TYPE</DataArray></Cells></Piece>'
           b'</UnstructuredGrid></VTKFile>\n')
    put("vtk/not-tets.vtu", vtu.replace(b"TYPE", b"12"))
    put("vtk/cell-type-300.vtu", vtu.replace(b"TYPE", b"300"))
    for name, why in [("not-tets.vtu", "tet"), ("cell-type-300.vtu", "300")]:
        case(f"vtk-{name}", "vtk", ["validate", f"{{dir}}/vtk/{name}"], 1, [name, why])


# ---------------------------------------------------------------------------
# STL

def stl_cases():
    tri = struct.pack("<12fH", 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0)
    bad = {
        "empty.stl": (b"", ["empty"]),
        "short-header.stl": (b"\0" * 50, ["header"]),
        "count-too-big.stl": (b"\0" * 80 + struct.pack("<I", 1000) + tri, ["1000"]),
        "count-too-small.stl": (b"\0" * 80 + struct.pack("<I", 1) + tri * 3, ["1 triangle"]),
        "count-max.stl": (b"\0" * 80 + struct.pack("<I", 0xFFFFFFFF) + tri, ["4294967295"]),
        "nan-vertex.stl": (b"\0" * 80 + struct.pack("<I", 1)
                           + struct.pack("<12fH", 0, 0, 1, float("nan"), 0, 0, 1, 0, 0, 0, 1, 0, 0), ["finite"]),
        "ascii-garbage.stl": (b"solid x\nfacet normal banana\nendsolid\n", ["stl"]),
        # Many exporters start a binary header with "solid"; its count still decides.
        "solid-header-count-lies.stl": (b"solid exported".ljust(80, b" ") + struct.pack("<I", 5) + tri * 320,
                                        ["5 triangles", "320 triangles"]),
    }
    for name, (data, why) in sorted(bad.items()):
        put(f"stl/{name}", data)
        case(f"stl-{name}", "stl", ["validate", f"{{dir}}/stl/{name}"], 1, [name] + why)


# ---------------------------------------------------------------------------
# Model folders: weights.safetensors and config.json

def model_dir(rel, config=None, weights=None):
    d = os.path.join(OUT, rel)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(MODEL, "config.json")) as f:
        cfg = json.load(f)
    if config:
        config(cfg)
    with open(os.path.join(d, "config.json"), "w") as f:
        json.dump(cfg, f, indent=1)
    if weights is None:
        os.symlink(os.path.join(MODEL, "weights.safetensors"), os.path.join(d, "weights.safetensors"))
    elif weights is not False:
        with open(os.path.join(d, "weights.safetensors"), "wb") as f:
            f.write(weights)
    return d


def set_net(key, value):
    def edit(cfg):
        cfg["network"][key] = value
    return edit


def model_cases():
    header = b'{"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}}'
    weights = {
        "empty": (b"", ["too small"]),
        "header-len-huge": (struct.pack("<Q", 1 << 62) + b"{}", ["header length"]),
        "header-not-json": (struct.pack("<Q", 8) + b"{garbage", ["JSON"]),
        "offsets-beyond": (struct.pack("<Q", len(header)) + header + b"\0" * 4, ["safetensors"]),
        "wrong-tensors": (struct.pack("<Q", len(header)) + header + b"\0" * 8, ["do not fit"]),
    }
    for name, (data, why) in sorted(weights.items()):
        model_dir(f"model/weights-{name}", weights=data)
        case(f"safetensors-{name}", "safetensors",
             ["type-template", "--model", f"{{dir}}/model/weights-{name}", "--type", "Normal",
              "-o", f"{{dir}}/out/t-{name}.nii.gz", "--size", "8"], 1,
             ["weights.safetensors"] + why)
    configs = {
        # The network is checked against the weights before it is built.
        "width-20000": (set_net("width", 20000), ["4096"]),
        "width-4000": (set_net("width", 4000), ["do not fit"]),
        "latent-res-2000": (set_net("latent_res", 2000), ["latent_res"]),
        "latent-res-64": (set_net("latent_res", 64), ["do not fit"]),
        "euler-steps-2e9": (set_net("euler_steps", 2_000_000_000), ["euler_steps"]),
        "layers-negative": (set_net("type_mlp_layers", -3), ["type_mlp_layers"]),
        "half-extent-negative": (lambda c: c["mapping"].update(half_extent_mm=-80.0), ["half extent"]),
        "half-extent-nan": (lambda c: c["mapping"].update(half_extent_mm=None), ["config.json"]),
        # A cube of 1e30 mm once sized the template stage's grids: 150 s without a word.
        "half-extent-1e30": (lambda c: c["mapping"].update(half_extent_mm=1e30), ["half extent", "5 to 1000 mm"]),
        "centre-1e20": (lambda c: c["mapping"].update(center_mm=[1e20, 0.0, 0.0]), ["centre", "from the origin"]),
        "not-a-model": (lambda c: c.clear(), ["config.json"]),
    }
    for name, (edit, why) in sorted(configs.items()):
        model_dir(f"model/config-{name}", config=edit)
        case(f"model-config-{name}", "model-config",
             ["type-template", "--model", f"{{dir}}/model/config-{name}", "--type", "Normal",
              "-o", f"{{dir}}/out/c-{name}.nii.gz", "--size", "8"], 1, ["config.json"] + why
             if name not in ("width-4000", "latent-res-64") else why)
    model_dir("model/no-weights", weights=False)
    case("model-no-weights", "safetensors",
         ["sample", "--model", "{dir}/model/no-weights", "--types", "Normal", "--n", "1",
          "-o", "{dir}/out/s"], 1, ["no-weights", "weights.safetensors"])


# ---------------------------------------------------------------------------
# Sweep configs

SWEEP = """model = "{model}"
out = "out/{name}"
seed = 0
code = "{code}"
{extra}
[[types]]
type = "Normal"
n = {n}
"""


def sweep_cases():
    def sweep(name, n=1, code="training-stats", extra="", body=None, why=(), exit=1):
        text = body if body is not None else SWEEP.format(model=MODEL, name=name, code=code,
                                                          extra=extra, n=n)
        put(f"sweep/{name}.toml", text.encode())
        case(f"sweep-{name}", "sweep-toml", ["cohort", f"{{dir}}/sweep/{name}.toml"], exit,
             [f"{name}.toml"] + list(why))
    sweep("not-toml", body="model = [unclosed\n", why=["TOML"])
    sweep("empty", body="", why=["model"])
    sweep("n-1e12", n=10**12, why=["subjects"])
    sweep("n-zero", n=0, why=["n must be"])
    sweep("code-unknown-subject", code="subject:NOPE", why=["NOPE"])
    sweep("code-garbage", code="banana", why=["banana"])
    sweep("unknown-key", extra="colour = 3", why=["colour"])
    sweep("jacobian-nan", extra="[gates]\nmin_scaled_jacobian = nan\n", why=["min_scaled_jacobian"])
    sweep("raster-spacing-tiny", extra="[outputs]\nraster_spacing_mm = 0.0001\n", why=["raster"])
    sweep("edge-negative", extra="[template]\ntarget_edge_mm = -2.0\n", why=["target_edge_mm"])
    sweep("edge-0.05", extra="[template]\ntarget_edge_mm = 0.05\n", why=["target_edge_mm", "0.1 to 50"])
    sweep("gmsh-per-structure", extra='[template]\nvolume = "per-structure"\n[outputs]\ngmsh = true\n',
          why=["gmsh", "per-structure"])
    sweep("type-twice", body=SWEEP.format(model=MODEL, name="t", code="prior", extra="", n=1)
          + '[[types]]\ntype = "Normal"\nn = 1\n', why=["twice"])
    sweep("type-unknown", body=SWEEP.format(model=MODEL, name="t", code="prior", extra="", n=1)
          .replace('"Normal"', '"Banana"'), why=["Banana"])


# ---------------------------------------------------------------------------
# Options, exit codes, output folders, closed stdout

def option_cases():
    g = "{dir}/nifti/good.nii.gz"
    cases = [
        ("min-contact-nan", ["diagnose", g, "--min-contact-mm2", "nan"], ["min-contact-mm2"]),
        ("min-contact-negative", ["diagnose", g, "--min-contact-mm2=-1"], ["min-contact-mm2"]),
        ("unknown-flag", ["diagnose", g, "--banana"], ["--banana"]),
        ("no-such-file", ["diagnose", "{dir}/nope.nii.gz"], ["nope.nii.gz"]),
        ("no-such-model", ["generate", "--model", "{dir}/nope", "--type", "Normal", "-o", "{dir}/out/g4"],
         ["nope"]),
        ("expect-not-a-type", ["diagnose", g, "--expect", "Banana"], ["Banana"]),
        ("phantom-size-100000", ["phantom", "-o", "{dir}/out/ph", "--size", "100000"], ["voxels"]),
        ("phantom-real-grid-too-small", ["phantom", "-o", "{dir}/out/ph", "--size", "64"], ["150 mm", "--style ellipsoid"]),
        ("phantom-real-voxels-too-coarse", ["phantom", "-o", "{dir}/out/ph", "--size", "64", "--spacing", "4"],
         ["at most 2.5 mm", "--spacing 4"]),
        ("phantom-base-without-structures", ["phantom", "-o", "{dir}/out/ph", "--base", "{dir}/nifti/good.nii.gz"],
         ["good.nii.gz", "all seven structures", "RV, LA, RA, Myo, Ao, PA missing"]),
        ("phantom-base-for-ellipsoids", ["phantom", "-o", "{dir}/out/ph", "--style", "ellipsoid", "--base",
                                         "{dir}/nifti/good.nii.gz"], ["--base", "--style real"]),
        ("phantom-spacing-nan", ["phantom", "-o", "{dir}/out/ph", "--spacing", "nan"], ["spacing"]),
        ("phantom-base-labels-mismatch", ["phantom", "-o", "{dir}/out/ph", "--base", "{dir}/nifti/good.nii.gz",
                                          "--base", "{dir}/nifti/good.nii.gz", "--base-labels", "mmwhs",
                                          "--base-labels", "imagechd", "--base-labels", "mmwhs"],
         ["--base-labels", "3 times for 2"]),
        ("phantom-clinical-labels-2", ["phantom", "-o", "{dir}/out/ph", "--clinical-labels", "2"],
         ["--clinical-labels", "0 to 1"]),
        ("resample-spacing-0.05", ["resample", g, "{dir}/out/r.nii.gz", "--spacing", "0.0001"], ["voxels"]),
        ("mesh-edge-0.01", ["mesh", g, "-o", "{dir}/out/m", "--target-edge", "0.01"], ["--target-edge"]),
        ("mesh-smooth-1e6", ["mesh", g, "-o", "{dir}/out/m", "--smooth-mm", "1e6"], ["--smooth-mm"]),
        ("preview-jpg", ["preview", g, "-o", "{dir}/out/x.jpg"], [".png"]),
        ("generate-first-overflow", ["generate", "--model", "{model}", "--type", "Normal",
                                     "--first", "18446744073709551615", "--n", "2", "-o", "{dir}/out/g"],
         ["--first"]),
        ("generate-raster-tiny", ["generate", "--model", "{model}", "--type", "Normal", "--n", "1",
                                  "--raster-spacing", "0.0001", "-o", "{dir}/out/g2"], ["--raster-spacing"]),
        ("generate-type-unknown", ["generate", "--model", "{model}", "--type", "Banana", "-o", "{dir}/out/g3"],
         ["Banana"]),
        ("sample-n-huge", ["sample", "--model", "{model}", "--types", "Normal", "--n", "99999999999",
                           "-o", "{dir}/out/s"], ["--n"]),
        ("type-template-size-huge", ["type-template", "--model", "{model}", "--type", "Normal",
                                     "-o", "{dir}/out/t.nii.gz", "--size", "100000"], ["--size"]),
        ("synth-noise-negative", ["synth-image", g, "-o", "{dir}/out/i.nii.gz", "--noise=-5"], ["noise"]),
        # Exports the chosen volume cannot give are refused before any work.
        ("mesh-fibres-no-volume", ["mesh", g, "-o", "{dir}/out/m", "--volume", "per-structure", "--no-volume",
                                   "--fibres", "--opencarp"], ["--fibres", "conforming volume", "surfaces only"]),
        ("mesh-svmp-no-volume", ["mesh", g, "-o", "{dir}/out/m", "--volume", "per-structure", "--no-volume",
                                 "--svmp"], ["--svmp", "a volume"]),
        ("mesh-gmsh-per-structure", ["mesh", g, "-o", "{dir}/out/m", "--volume", "per-structure", "--gmsh",
                                     "--fibres"], ["--gmsh", "per-structure volumes"]),
        # Passages and wall caps: names checked as given, conforming volumes only.
        ("mesh-passages-not-pools", ["mesh", g, "-o", "{dir}/out/m", "--passages", "LA|Myo"],
         ["--passages", "LA|Myo", "blood pools"]),
        ("mesh-cap-at-unknown", ["mesh", g, "-o", "{dir}/out/m", "--cap-at", "LPV,Aorta"],
         ["--cap-at", "Aorta", "LPV, RPV, SVC or IVC"]),
        ("mesh-passages-per-structure", ["mesh", g, "-o", "{dir}/out/m", "--volume", "per-structure",
                                         "--passages", "none"], ["--passages", "conforming volume"]),
        ("generate-gmsh-per-structure", ["generate", "--model", "{model}", "--type", "Normal", "--volume",
                                         "per-structure", "--gmsh", "-o", "{dir}/out/g5"], ["--gmsh", "per-structure"]),
        # The template stage's edge has mesh's one range.
        ("generate-edge-0.05", ["generate", "--model", "{model}", "--type", "Normal", "--target-edge", "0.05",
                                "-o", "{dir}/out/g6"], ["--target-edge", "0.1 to 50"]),
        ("template-edge-1e-9", ["template", "--model", "{model}", "--type", "Normal", "--target-edge", "1e-9",
                                "-o", "{dir}/out/t6"], ["--target-edge", "0.1 to 50"]),
        ("generate-coarse-1e6", ["generate", "--model", "{model}", "--type", "Normal", "--coarse", "1000000",
                                 "-o", "{dir}/out/g7"], ["--coarse"]),
    ]
    fit = ["fit", "--model", "{model}", "--diagnosis", "Normal", "--out", "{dir}/out/fit", g]
    train = ["train", "--data", "{dir}/cohort", "--out", "{dir}/out/train"]
    put("cohort/diagnosis.csv", b"subject,split,ASD,VSD,DORV,PuA,ToF,TGA\ns1,train,0,0,0,0,0,0\n")
    put("cohort/labels/s1.nii.gz", gz(nifti()))
    cases += [
        ("fit-iterations-1e11", fit + ["--iterations", "100000000000"], ["iterations"]),
        ("fit-points-1e11", fit + ["--points", "100000000000"], ["points"]),
        ("fit-code-res-1e5", fit + ["--code-res", "100000"], ["code resolution"]),
        ("fit-lr-nan", fit + ["--lr", "nan"], ["lr"]),
        ("mesh-taubin-1e9", ["mesh", g, "-o", "{dir}/out/m", "--taubin", "1000000000"], ["--taubin"]),
        ("train-batch-1e9", train + ["--batch", "1000000000"], ["--batch"]),
        ("train-points-1e10", train + ["--points", "10000000000"], ["--points"]),
        ("train-steps-1e14", train + ["--steps", "100000000000000"], ["steps"]),
        ("train-pretrain-1e11", train + ["--pretrain-steps", "100000000000"], ["pretrain_steps"]),
        ("train-pad-1e8", train + ["--pad-per-type", "100000000"], ["pad_per_type"]),
        ("train-lr-nan", train + ["--lr", "nan"], ["learning rate"]),
    ]
    # Refused before any work leaves no output folder behind.
    absent = {"generate-gmsh-per-structure": ["out/g5"], "generate-edge-0.05": ["out/g6"],
              "generate-coarse-1e6": ["out/g7"]}
    for name, args, why in cases:
        once = ["No such file or directory"] if name == "no-such-file" else []
        case(f"option-{name}", "options", args, 1, why, once=once, absent=absent.get(name, []))
    # A fit's codes put the subject in the fitted map's frame, from the
    # placement.json beside them; codes without one are refused, not meshed
    # in the model's frame without a word.
    put("fit-old/codes.safetensors", b"\0" * 16)
    case("option-generate-codes-without-placement", "options",
         ["generate", "--model", "{model}", "--type", "Normal", "--code", "file:{dir}/fit-old/codes.safetensors",
          "-o", "{dir}/out/g9"], 1, ["codes.safetensors", "placement.json", "--model-frame"], absent=["out/g9"])
    case("option-generate-model-frame-without-file", "options",
         ["generate", "--model", "{model}", "--type", "Normal", "--model-frame", "-o", "{dir}/out/g10"], 1,
         ["--model-frame", "file:"], absent=["out/g10"])
    case("option-generate-subject-unknown", "options", ["generate", "--model", "{model}", "--type", "Normal",
                                                         "--code", "subject:nobody", "-o", "{dir}/out/g8"], 1,
         ["nobody"], absent=["out/g8"])
    # An output that is an input (the same path or a hard link) is refused.
    put("out/own.nii.gz", gz(nifti()))
    os.link(os.path.join(OUT, "out/own.nii.gz"), os.path.join(OUT, "out/own-link.nii.gz"))
    own = "{dir}/out/own.nii.gz"
    for name, args in [
        ("synth-image-onto-input", ["synth-image", own, "-o", own]),
        ("synth-image-onto-hard-link", ["synth-image", own, "-o", "{dir}/out/own-link.nii.gz"]),
        ("synth-record-onto-input", ["synth-image", own, "-o", "{dir}/out/own-image.nii.gz", "--record", own]),
        ("relabel-onto-input", ["relabel", "--from", "imagechd", "--to", "mmwhs", own, own]),
        ("resample-onto-input", ["resample", own, own, "--spacing", "2"]),
    ]:
        case(f"output-{name}", "outputs", args, 1, ["own", "is the input"],
             keep=["out/own.nii.gz", "out/own-link.nii.gz"])
    # fit's similarity placement scales x0.2 to x5; a heart beyond (a wrong
    # pixdim) is refused, not capped: seven boxes of labels at 0.05 mm and 60 mm.
    vox = bytearray(16 ** 3)
    for k in range(4, 12):
        for j in range(4, 12):
            for i in range(1, 15):
                vox[i + 16 * (j + 16 * k)] = 1 + (i - 1) // 2
    for name, h in [("fit-heart-0.05mm", 0.05), ("fit-heart-60mm", 60.0)]:
        put(f"nifti/{name}.nii.gz", gz(nifti(pixdim=(h, h, h), data=bytes(vox))))
        case(name, "options", ["fit", "--model", "{model}", f"{{dir}}/nifti/{name}.nii.gz", "--diagnosis",
                                "Normal", "-o", f"{{dir}}/out/{name}"], 1,
             [f"{name}.nii.gz", "x0.2 to x5", "voxel spacing"], absent=[f"out/{name}"])
    # A map that is not a heart is a failed gate for mesh, before any meshing;
    # --allow-partial meshes it and says what it lacks.
    put("nifti/slab.nii.gz", gz(nifti(dims=(16, 16, 1))))
    case("mesh-not-a-heart", "nifti", ["mesh", g, "-o", "{dir}/out/m-nh"], 2,
         ["good.nii.gz", "not a heart", "--allow-partial"], absent=["out/m-nh"])
    case("mesh-a-slab", "nifti", ["mesh", "{dir}/nifti/slab.nii.gz", "-o", "{dir}/out/m-slab"], 2,
         ["slab.nii.gz", "not a heart"], absent=["out/m-slab"])
    # An LV in two equal pieces: the mesh keeps one, which a gate says.
    vox = bytearray(24 * 16 * 16)
    for k in range(4, 12):
        for j in range(4, 12):
            for i in list(range(2, 9)) + list(range(14, 21)):
                vox[i + 24 * (j + 16 * k)] = 1
    put("nifti/lv-halved.nii.gz", gz(nifti(dims=(24, 16, 16), data=bytes(vox))))
    case("mesh-structure-halved", "nifti", ["mesh", "{dir}/nifti/lv-halved.nii.gz", "-o", "{dir}/out/m-half",
                                            "--allow-partial", "--target-edge", "2"], 2,
         ["LV: the mesh lacks", "largest component"], exists=["out/m-half/report.json"])
    case("mesh-structure-halved-per-structure", "nifti", ["mesh", "{dir}/nifti/lv-halved.nii.gz", "-o",
                                                          "{dir}/out/m-half-ps", "--allow-partial", "--target-edge",
                                                          "2", "--volume", "per-structure"], 2,
         ["LV: the mesh lacks", "largest component"], exists=["out/m-half-ps/report.json"])
    case("mesh-not-a-heart-allowed", "nifti", ["mesh", g, "-o", "{dir}/out/m-nh2", "--allow-partial",
                                               "--target-edge", "2"], 0,
         ["not a heart", "allow-partial"], exists=["out/m-nh2/report.json", "out/m-nh2/info.json"])
    # A closed stdout ends the run quietly and whole.
    case("stdout-closed-diagnose", "outputs", ["diagnose", g, "--json"], 141, [], stdout_closed=True)
    case("stdout-closed-info", "outputs", ["info", g], 141, [], stdout_closed=True)
    case("stdout-closed-phantom", "outputs", ["phantom", "-o", "{dir}/out/closed-ph", "--n", "2", "--size", "48",
                                               "--spacing", "3", "--style", "ellipsoid"], 141, [], stdout_closed=True,
         exists=["out/closed-ph/subjects.json", "out/closed-ph/diagnosis.csv"])
    case("stdout-closed-generate", "outputs", ["generate", "--model", "{model}", "--type", "Normal", "--n", "1",
                                               "-o", "{dir}/out/closed-gen"], 141, [], stdout_closed=True,
         exists=["out/closed-gen/manifest.json", "out/closed-gen/Normal_0000/record.json"])
    # Folders holding a user's files are never silently replaced.
    put("out/users-mesh/notes.txt", b"my notes\n")
    put("out/users-mesh/surfaces.vtp", b"the user's own surfaces\n")
    case("output-mesh-foreign", "outputs", ["mesh", g, "-o", "{dir}/out/users-mesh", "--volume",
                                            "per-structure", "--no-volume"], 1, ["users-mesh"],
         keep=["out/users-mesh/notes.txt", "out/users-mesh/surfaces.vtp"])
    put("out/users-gen/Normal_0000/notes.txt", b"my notes\n")
    case("output-generate-foreign", "outputs", ["generate", "--model", "{model}", "--type", "Normal", "--n", "1",
                                                "-o", "{dir}/out/users-gen"], 1, ["Normal_0000", "notes.txt"],
         keep=["out/users-gen/Normal_0000/notes.txt"])
    # A user's own cohort (real labels and their table) is not a phantom's.
    put("out/users-ph/diagnosis.csv", b"subject,type\nreal_001,Normal\n")
    put("out/users-ph/labels/real_001.nii.gz", gz(nifti()))
    case("output-phantom-foreign", "outputs", ["phantom", "-o", "{dir}/out/users-ph", "--n", "1", "--size",
                                               "48", "--spacing", "3", "--style", "ellipsoid"], 1, ["users-ph", "diagnosis.csv"],
         keep=["out/users-ph/diagnosis.csv", "out/users-ph/labels/real_001.nii.gz"])


# ---------------------------------------------------------------------------
# Regression inputs the fuzzer found (tests/corpus/fuzz/<target>/...)

FUZZ_READERS = {
    "nifti": (".nii", lambda p: ["info", p]),
    "vtk": (".vtp", lambda p: ["validate", p]),
    "stl": (".stl", lambda p: ["validate", p]),
    "sweep_toml": (".toml", lambda p: ["cohort", p]),
}


def fuzz_cases():
    here = os.path.join(os.path.dirname(os.path.abspath(__file__)), "fuzz")
    if not os.path.isdir(here):
        return
    for target in sorted(os.listdir(here)):
        if target not in FUZZ_READERS:
            continue
        ext, args = FUZZ_READERS[target]
        for f in sorted(os.listdir(os.path.join(here, target))):
            with open(os.path.join(here, target, f), "rb") as src:
                data = src.read()
            e = ".nii.gz" if target == "nifti" and data[:2] == b"\x1f\x8b" else ext
            rel = f"fuzz/{target}/{f}{e}"
            put(rel, data)
            case(f"fuzz-{target}-{f}", target.replace("_", "-"), args("{dir}/" + rel), 1,
                 [f"{f}{e}"])


def main():
    global OUT
    OUT = os.path.abspath(sys.argv[1])
    os.makedirs(OUT, exist_ok=True)
    for make in (nifti_cases, vtk_cases, stl_cases, model_cases, sweep_cases, option_cases,
                 fuzz_cases):
        make()
    names = [c["name"] for c in CASES]
    assert len(names) == len(set(names)), "case names must be unique"
    with open(os.path.join(OUT, "cases.json"), "w") as f:
        json.dump(CASES, f, indent=1)
    counts = {}
    for c in CASES:
        counts[c["reader"]] = counts.get(c["reader"], 0) + 1
    print(json.dumps({"cases": len(CASES), "per_reader": counts}))


if __name__ == "__main__":
    main()
