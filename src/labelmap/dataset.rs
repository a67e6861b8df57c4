//! The cohort folder, the one place that knows its layout: label maps in
//! `labels/<subject>.nii.gz` (ImageCHD labels) and the diagnosis table
//! `diagnosis.csv` (columns `subject`, the six defects as 0/1 or weights in
//! [0, 1], and optionally `split`, in any order). The phantom cohort writes
//! this layout; training, evaluation and `diagnose --cohort` read it. Also
//! the cohort's foreground boxes, its one mm <-> cube mapping, and the
//! cohort diagnosis report (`diagnose --cohort`).

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use nalgebra::Vector4;
use serde::Serialize;

use crate::base::anatomy::{CubeMapping, Defect, Diagnosis, LabelConvention};
use crate::base::error::{Error, Result};
use crate::labelmap::{nifti, LabelMap};

/// The diagnosis table's file name.
pub const DIAGNOSIS_TABLE: &str = "diagnosis.csv";
/// The label maps' folder.
pub const LABELS_DIR: &str = "labels";
/// Synthetic images of the label maps (`phantom --image`), same names.
pub const IMAGES_DIR: &str = "images";
/// Margin added to the cohort box's half side ([`cohort_mapping`]).
pub const MAPPING_MARGIN: f64 = 0.05;

/// The ImageCHD splits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Validation,
    Test,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::Validation, Split::Test];

    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Validation => "validation",
            Split::Test => "test",
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Split {
    type Err = Error;
    fn from_str(s: &str) -> Result<Split> {
        Split::ALL
            .into_iter()
            .find(|x| x.name() == s)
            .ok_or_else(|| {
                Error::Parse(format!(
                    "unknown split '{s}' (expected train, validation or test)"
                ))
            })
    }
}

/// One row of the diagnosis table.
#[derive(Clone, Debug, PartialEq)]
pub struct CohortRow {
    pub subject: String,
    pub diagnosis: Diagnosis,
    /// `None` when the table has no `split` column (or the cell is empty).
    pub split: Option<Split>,
}

/// A cohort folder.
#[derive(Clone, Debug)]
pub struct CohortDir {
    root: PathBuf,
}

impl CohortDir {
    pub fn new(root: &Path) -> CohortDir {
        CohortDir {
            root: root.to_path_buf(),
        }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn table_path(&self) -> PathBuf {
        self.root.join(DIAGNOSIS_TABLE)
    }

    pub fn labels_dir(&self) -> PathBuf {
        self.root.join(LABELS_DIR)
    }

    pub fn images_dir(&self) -> PathBuf {
        self.root.join(IMAGES_DIR)
    }

    /// The synthetic image of `subject` (same grid as its label map).
    pub fn image_path(&self, subject: &str) -> PathBuf {
        self.images_dir().join(format!("{subject}.nii.gz"))
    }

    /// The label map file of `subject`.
    pub fn label_path(&self, subject: &str) -> PathBuf {
        self.labels_dir().join(format!("{subject}.nii.gz"))
    }

    /// Reads `subject`'s label map (ImageCHD labels).
    pub fn read_subject(&self, subject: &str) -> Result<LabelMap> {
        nifti::read_label_map(&self.label_path(subject), LabelConvention::ImageChd)
    }

    /// Every row of the diagnosis table, in file order.
    pub fn read_table(&self) -> Result<Vec<CohortRow>> {
        read_diagnosis_table(&self.table_path())
    }
}

/// Reads a diagnosis table (see the module docs).
pub fn read_diagnosis_table(path: &Path) -> Result<Vec<CohortRow>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .unwrap_or("")
        .split(',')
        .map(str::trim)
        .collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let columns = TableColumns {
        subject: col("subject").ok_or_else(|| Error::format(path, "no 'subject' column"))?,
        split: col("split"),
        defects: Defect::ALL
            .iter()
            .map(|d| {
                col(d.name())
                    .map(|c| (*d, c))
                    .ok_or_else(|| Error::format(path, format!("no '{d}' column")))
            })
            .collect::<Result<_>>()?,
    };
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(n, line)| {
            columns
                .row(line)
                .map_err(|e| Error::format(path, format!("line {}: {e}", n + 2)))
        })
        .collect()
}

/// Where the diagnosis table's columns are.
struct TableColumns {
    subject: usize,
    split: Option<usize>,
    defects: Vec<(Defect, usize)>,
}

impl TableColumns {
    fn row(&self, line: &str) -> std::result::Result<CohortRow, String> {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let get = |c: usize| {
            f.get(c)
                .copied()
                .ok_or_else(|| "the line is short".to_string())
        };
        let mut v = [0.0f32; Defect::COUNT];
        for (d, c) in &self.defects {
            v[d.index()] = get(*c)?.parse().map_err(|_| format!("{d} is not 0/1"))?;
        }
        let diagnosis = Diagnosis::from_weights(v).map_err(|e| e.to_string())?;
        let split = match self.split.map(get).transpose()? {
            None | Some("") => None,
            Some(s) => Some(s.parse::<Split>().map_err(|e| e.to_string())?),
        };
        Ok(CohortRow {
            subject: get(self.subject)?.to_string(),
            diagnosis,
            split,
        })
    }
}

/// The diagnosis table of `rows`: 0/1 flags in vector order, then the split.
pub fn diagnosis_csv<'a>(
    rows: impl IntoIterator<Item = (&'a str, &'a Diagnosis, Split)>,
) -> String {
    let mut s = String::from("subject");
    for d in Defect::ALL {
        s.push(',');
        s.push_str(d.name());
    }
    s.push_str(",split\n");
    for (name, diagnosis, split) in rows {
        s.push_str(name);
        for d in Defect::ALL {
            s.push_str(if diagnosis.has(d) { ",1" } else { ",0" });
        }
        s.push(',');
        s.push_str(split.name());
        s.push('\n');
    }
    s
}

/// World bounding box (min, max) of the labelled voxel centres of `map`;
/// `None` for an all-background map.
pub fn foreground_box(map: &LabelMap) -> Option<([f64; 3], [f64; 3])> {
    let [lo, hi] = foreground_index_box(map)?;
    let (mut wmin, mut wmax) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for corner in 0..8 {
        let ijk: Vec<f64> = (0..3)
            .map(|a| if (corner >> a) & 1 == 1 { hi[a] } else { lo[a] } as f64)
            .collect();
        let w = map.affine * Vector4::new(ijk[0], ijk[1], ijk[2], 1.0);
        for a in 0..3 {
            wmin[a] = wmin[a].min(w[a]);
            wmax[a] = wmax[a].max(w[a]);
        }
    }
    Some((wmin, wmax))
}

/// Voxel index box (min, max corner) of the labelled voxels.
fn foreground_index_box(map: &LabelMap) -> Option<[[usize; 3]; 2]> {
    let [nx, ny, nz] = map.dims;
    let (mut lo, mut hi) = ([usize::MAX; 3], [0usize; 3]);
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                if map.data[i + nx * (j + ny * k)] != 0 {
                    for (a, x) in [i, j, k].into_iter().enumerate() {
                        lo[a] = lo[a].min(x);
                        hi[a] = hi[a].max(x);
                    }
                }
            }
        }
    }
    (lo[0] != usize::MAX).then_some([lo, hi])
}

/// The cohort's cube mapping from per-subject boxes: the centre of their
/// union box, half-extent = half its largest side plus [`MAPPING_MARGIN`].
pub fn cohort_mapping(boxes: &[([f64; 3], [f64; 3])]) -> Result<CubeMapping> {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for (a, b) in boxes {
        for ax in 0..3 {
            lo[ax] = lo[ax].min(a[ax]);
            hi[ax] = hi[ax].max(b[ax]);
        }
    }
    let centre = [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a]));
    let side = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    CubeMapping::new(centre, 0.5 * side * (1.0 + MAPPING_MARGIN))
}
