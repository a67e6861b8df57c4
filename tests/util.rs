//! What the test modules share: the `chdmesh` binary runner, the real data
//! (one skip policy), a tiny cohort and a tiny model trained once per
//! process, the lock on libtorch's global generator, NIfTI-1 files assembled
//! field by field (so tests can break any part of them) and icospheres.

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Mutex, MutexGuard, OnceLock};

use chdmesh::base::anatomy::LabelConvention;
use chdmesh::base::geom::{cross, dot, sub};
use chdmesh::labelmap::{nifti, LabelMap};
use chdmesh::model::checkpoint::{self, LoadedModel};
use chdmesh::model::config::NetworkConfig;
use chdmesh::model::train::{self, TrainOptions};
use chdmesh::phantom::{self, CohortOptions};

// ---------------------------------------------------------------------------
// The binary

/// The `chdmesh` binary that Cargo built for these tests.
pub const BIN: &str = env!("CARGO_BIN_EXE_chdmesh");

/// The shipped model (`models/default-model`).
pub const DEFAULT_MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/default-model");

/// Runs `chdmesh args...` to completion and captures its output.
pub fn chdmesh(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().expect("run chdmesh")
}

/// [`chdmesh`] that must succeed (its stderr is the failure message).
#[track_caller]
pub fn chdmesh_ok(args: &[&str]) -> Output {
    let out = chdmesh(args);
    assert!(
        out.status.success(),
        "chdmesh {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

// ---------------------------------------------------------------------------
// The real data

/// Set to `1` to skip the tests that need the real data when it is absent.
pub const SKIP_REAL_DATA: &str = "CHDMESH_SKIP_REAL_DATA";

/// The real segmentation (MMWHS labels) and the real template surface.
pub const WH_MAP: &str = "wh.nii.gz";
pub const WH_TEMPLATE: &str = "wh_template.vtp";

/// `name` in the workplace's real data, `../shared/data/real/` beside the
/// checkout (where CI places its clone too).
///
/// The one skip policy: the data is part of the workplace, so a missing file
/// fails the test, naming the path, unless `CHDMESH_SKIP_REAL_DATA=1`; then
/// this says so on stderr and gives `None`, and the test returns early:
/// `let Some(path) = real_data(WH_MAP) else { return };`.
#[track_caller]
pub fn real_data(name: &str) -> Option<PathBuf> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/real")
        .join(name);
    if path.is_file() {
        return Some(path);
    }
    if std::env::var(SKIP_REAL_DATA).as_deref() == Ok("1") {
        eprintln!(
            "skipping: {} not found ({SKIP_REAL_DATA}=1)",
            path.display()
        );
        return None;
    }
    panic!(
        "{} not found: the real data is part of the workplace (set {SKIP_REAL_DATA}=1 to skip the tests that need it)",
        path.display()
    );
}

/// [`real_data`] as a command-line argument.
#[track_caller]
pub fn real_arg(name: &str) -> Option<String> {
    real_data(name).map(|p| p.to_str().expect("a UTF-8 path").to_string())
}

/// The real map read with the MMWHS convention, once per process.
#[track_caller]
pub fn real_map() -> Option<&'static LabelMap> {
    static MAP: OnceLock<LabelMap> = OnceLock::new();
    let path = real_data(WH_MAP)?;
    Some(MAP.get_or_init(|| nifti::read_label_map(&path, LabelConvention::Mmwhs).unwrap()))
}

// ---------------------------------------------------------------------------
// libtorch's generator

/// libtorch's default generator is global and every test runs on a thread of
/// one process: a test that seeds it or draws from it (directly, or through
/// `Sdf4chd::new`, `checkpoint::load` or `train::train`, which build a
/// network) holds this lock, so that seeded runs are reproducible.
///
/// Not reentrant: take it after [`tiny_model`], which takes it to train.
pub fn torch_rng() -> MutexGuard<'static, ()> {
    static RNG: Mutex<()> = Mutex::new(());
    RNG.lock().unwrap_or_else(|e| e.into_inner())
}

// ---------------------------------------------------------------------------
// A tiny cohort and a tiny model

/// Writes the 14-subject phantom cohort (48^3 voxels of 3.5 mm, seed 1) the
/// training tests use.
pub fn tiny_cohort(dir: &Path) {
    phantom::write_cohort(
        dir,
        &CohortOptions {
            n: 14,
            types: vec![],
            seed: 1,
            size: 48,
            spacing_mm: 3.5,
            image: None,
            ..CohortOptions::ellipsoid()
        },
        &|_, _| {},
    )
    .unwrap();
}

/// One ellipsoid phantom (48^3 voxels of 3 mm) written by `chdmesh
/// phantom` into `dir/c`; returns its label map's path.
pub fn ellipsoid_phantom(dir: &Path) -> PathBuf {
    let cohort = dir.join("c");
    chdmesh_ok(&[
        "phantom",
        "--out",
        cohort.to_str().unwrap(),
        "--n",
        "1",
        "--size",
        "48",
        "--spacing",
        "3",
        "--style",
        "ellipsoid",
    ]);
    cohort.join("labels/phantom_0001.nii.gz")
}

/// A tiny model and the cohort it was trained on.
pub struct TinyModel {
    /// The model directory (read it, do not write into it).
    pub dir: PathBuf,
    /// The cohort folder ([`tiny_cohort`]).
    pub cohort: PathBuf,
}

/// A tiny model whose type network was pretrained long enough on a Normal
/// phantom to produce all seven structures, trained once per process into a
/// temporary folder that is removed at exit. Shared: tests must not write
/// into it.
pub fn tiny_model() -> &'static TinyModel {
    static MODEL: OnceLock<TinyModel> = OnceLock::new();
    MODEL.get_or_init(|| {
        let root = tempfile::Builder::new()
            .prefix("chdmesh-tiny-model-")
            .tempdir()
            .unwrap()
            .keep();
        remove_at_exit(&root);
        let m = TinyModel {
            dir: root.join("model"),
            cohort: root.join("cohort"),
        };
        tiny_cohort(&m.cohort);
        let mut o = TrainOptions::new(&m.cohort, &m.dir, "small").unwrap();
        o.network = NetworkConfig {
            preset: "tiny".into(),
            width: 48,
            type_mlp_layers: 2,
            flow_mlp_layers: 2,
            correction_mlp_layers: 2,
            ..NetworkConfig::small()
        };
        o.train.steps = 30;
        o.train.points = 1024;
        o.train.lr = 2e-3;
        o.train.pretrain_steps = 400;
        o.train.alter_period = 5;
        o.train.joint_after = 15;
        o.checkpoint_every = 30;
        o.progress = false;
        o.command_line = vec!["test".into()];
        let _rng = torch_rng();
        train::train(&o).unwrap();
        m
    })
}

impl TinyModel {
    /// The model, loaded under [`torch_rng`] (loading builds a network).
    pub fn load(&self) -> LoadedModel {
        let _rng = torch_rng();
        checkpoint::load(&self.dir).unwrap()
    }
}

/// Removes `dir` when the test process exits (statics are never dropped).
fn remove_at_exit(dir: &Path) {
    static DIRS: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());
    extern "C" fn remove_all() {
        if let Ok(dirs) = DIRS.lock() {
            for d in dirs.iter() {
                let _ = fs::remove_dir_all(d);
            }
        }
    }
    let mut dirs = DIRS.lock().unwrap_or_else(|e| e.into_inner());
    if dirs.is_empty() {
        // SAFETY: `remove_all` is a plain `extern "C"` function that does not
        // unwind.
        unsafe { libc::atexit(remove_all) };
    }
    dirs.push(dir.to_path_buf());
}

// ---------------------------------------------------------------------------
// NIfTI-1 files

/// A NIfTI-1 file assembled field by field, so tests can break any part.
#[derive(Clone)]
pub struct RawNifti {
    pub big: bool,
    pub sizeof_hdr: i32,
    pub dim: [i16; 8],
    pub datatype: i16,
    pub pixdim: [f32; 8],
    pub vox_offset: f32,
    pub scl: (f32, f32),
    pub xyzt_units: u8,
    pub qform_code: i16,
    pub sform_code: i16,
    pub quatern: [f32; 3],
    pub qoffset: [f32; 3],
    pub srow: [[f32; 4]; 3],
    pub magic: [u8; 4],
    /// Bytes between the header's 348 and `vox_offset` (extension flag etc.).
    pub gap: Vec<u8>,
    pub data: Vec<u8>,
}

impl RawNifti {
    /// A 3-D image with no orientation (both codes 0, unit pixdim).
    pub fn new(dims: [i16; 3], datatype: i16, data: Vec<u8>, big: bool) -> RawNifti {
        RawNifti {
            big,
            sizeof_hdr: 348,
            dim: [3, dims[0], dims[1], dims[2], 1, 1, 1, 1],
            datatype,
            pixdim: [1.0; 8],
            vox_offset: 352.0,
            scl: (1.0, 0.0),
            xyzt_units: 2,
            qform_code: 0,
            sform_code: 0,
            quatern: [0.0; 3],
            qoffset: [0.0; 3],
            srow: [[0.0; 4]; 3],
            magic: *b"n+1\0",
            gap: vec![0; 4],
            data,
        }
    }

    pub fn bytes(&self) -> Vec<u8> {
        let mut h = vec![0u8; 348];
        let big = self.big;
        let mut put = |at: usize, b: Vec<u8>| h[at..at + b.len()].copy_from_slice(&b);
        let i16b = |v: i16| {
            if big {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            }
            .to_vec()
        };
        let f32b = |v: f32| {
            if big {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            }
            .to_vec()
        };
        put(
            0,
            if big {
                self.sizeof_hdr.to_be_bytes()
            } else {
                self.sizeof_hdr.to_le_bytes()
            }
            .to_vec(),
        );
        for (i, d) in self.dim.iter().enumerate() {
            put(40 + 2 * i, i16b(*d));
        }
        put(70, i16b(self.datatype));
        put(72, i16b(bitpix(self.datatype)));
        for (i, p) in self.pixdim.iter().enumerate() {
            put(76 + 4 * i, f32b(*p));
        }
        put(108, f32b(self.vox_offset));
        put(112, f32b(self.scl.0));
        put(116, f32b(self.scl.1));
        put(123, vec![self.xyzt_units]);
        put(252, i16b(self.qform_code));
        put(254, i16b(self.sform_code));
        for (i, v) in self.quatern.iter().chain(&self.qoffset).enumerate() {
            put(256 + 4 * i, f32b(*v));
        }
        for (r, row) in self.srow.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                put(280 + 16 * r + 4 * c, f32b(*v));
            }
        }
        put(344, self.magic.to_vec());
        let mut out = h;
        out.extend_from_slice(&self.gap);
        out.extend_from_slice(&self.data);
        out
    }

    pub fn write(&self, dir: &Path, name: &str) -> PathBuf {
        let path = dir.join(name);
        fs::write(&path, self.bytes()).unwrap();
        path
    }
}

pub fn bitpix(code: i16) -> i16 {
    match code {
        2 | 256 => 8,
        4 | 512 => 16,
        8 | 16 | 768 => 32,
        1024 | 1280 | 64 | 32 => 64,
        128 => 24,
        _ => 0,
    }
}

/// Encodes `values` as datatype `code` in the given byte order.
pub fn encode(code: i16, values: &[f64], big: bool) -> Vec<u8> {
    macro_rules! enc {
        ($t:ty) => {
            values
                .iter()
                .flat_map(|&v| {
                    if big {
                        (v as $t).to_be_bytes()
                    } else {
                        (v as $t).to_le_bytes()
                    }
                })
                .collect()
        };
    }
    match code {
        2 => enc!(u8),
        256 => enc!(i8),
        4 => enc!(i16),
        512 => enc!(u16),
        8 => enc!(i32),
        768 => enc!(u32),
        1024 => enc!(i64),
        1280 => enc!(u64),
        16 => enc!(f32),
        64 => enc!(f64),
        _ => panic!("no encoder for {code}"),
    }
}

pub const INT_CODES: [i16; 8] = [2, 256, 4, 512, 8, 768, 1024, 1280];

/// 3x2x2 voxels holding every internal label.
pub const DIMS: [i16; 3] = [3, 2, 2];
pub const LABELS: [u8; 12] = [0, 1, 2, 3, 4, 5, 6, 7, 0, 7, 3, 1];

pub fn labels_f64() -> Vec<f64> {
    LABELS.iter().map(|&l| l as f64).collect()
}

pub fn gzip(bytes: &[u8]) -> Vec<u8> {
    use std::io::Write;
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

pub type V = [f64; 3];

// ---------------------------------------------------------------------------
// Icospheres

/// Unit icosphere: `subdivisions` midpoint subdivisions of the icosahedron
/// (3 -> 642 vertices, 5 -> 10,242), triangles oriented outwards.
pub fn icosphere(subdivisions: u32) -> (Vec<V>, Vec<[u32; 3]>) {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<V> = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ]
    .iter()
    .map(|&p| normalize(p))
    .collect();
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..subdivisions {
        let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
        let mut next = Vec::with_capacity(f.len() * 4);
        for &[a, b, c] in &f {
            let mut m = |i: u32, j: u32| {
                let key = (i.min(j), i.max(j));
                *mid.entry(key).or_insert_with(|| {
                    let (p, q) = (v[i as usize], v[j as usize]);
                    v.push(normalize([p[0] + q[0], p[1] + q[1], p[2] + q[2]]));
                    (v.len() - 1) as u32
                })
            };
            let (ab, bc, ca) = (m(a, b), m(b, c), m(c, a));
            next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = next;
    }
    for t in &f {
        let (a, b, c) = (v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]);
        assert!(
            dot(cross(sub(b, a), sub(c, a)), a) > 0.0,
            "icosphere face not outward"
        );
    }
    (v, f)
}

/// Two unit icospheres, the second shifted by `d`, as one surface.
///
/// A shift along x alone is degenerate: the icosphere is symmetric under
/// x -> -x, so the second sphere is the mirror image of the first in the
/// plane x = dx/2 and every crossing is an exact edge-edge contact on that
/// plane (TetGen then counts 270 touching pairs at 642 vertices, which no
/// f64 brute force can confirm). `SHIFT` adds a small y, z component that
/// breaks the symmetry.
pub fn two_spheres(subdivisions: u32, d: V) -> (Vec<V>, Vec<[u32; 3]>) {
    let (v, f) = icosphere(subdivisions);
    let n = v.len() as u32;
    let mut verts = v.clone();
    verts.extend(v.iter().map(|p| [p[0] + d[0], p[1] + d[1], p[2] + d[2]]));
    let mut tris = f.clone();
    tris.extend(f.iter().map(|t| t.map(|k| k + n)));
    (verts, tris)
}

/// The unit vector of `p` (the icospheres' vertices are never at 0).
pub fn normalize(p: V) -> V {
    chdmesh::base::geom::normalize(p).expect("a non-zero vector")
}

/// The conforming type template of `d` at the default options for `model`,
/// from the tests' shared template cache (target/conforming-cache).
pub fn conforming_template(
    model: &LoadedModel,
    d: &chdmesh::base::anatomy::Diagnosis,
) -> chdmesh::generate::TypeTemplate {
    let cache = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/conforming-cache");
    let opts = chdmesh::generate::TemplateOptions {
        conforming: Some(chdmesh::volume::conforming::ConformingOptions::template(
            2.0,
        )),
        ..Default::default()
    };
    chdmesh::generate::type_template(model, d, &opts, &cache).unwrap()
}
