//! Dev tool: how `diagnose` reads the septa of a real map under the
//! label-style and defect corpora: the map as it is, its atrial septum and
//! the RV wall at the aortic root unlabelled (`unlabel_septum`, gaps up to
//! 4-10 mm, breaks of 0-8 mm) and openings of 3-20 mm cut through its
//! atrial and ventricular septa (`cut_septal_opening`). One line per case:
//! the reading and the septal rims' evidence.
//! With SPACING_MM, every case is resampled to that grid before it is read.
//! Usage: septum_corpus MAP [LABELS [SPACING_MM]]
use chdmesh::base::anatomy::{LabelConvention, Structure};
use chdmesh::diagnose::{analyse, DEFAULT_MIN_CONTACT_MM2};
use chdmesh::labelmap::messy::{cut_septal_opening, unlabel_septum};
use chdmesh::labelmap::{nifti, resample, Crop, LabelMap};

fn line(name: &str, m: &LabelMap) {
    let spacing: Option<f64> = std::env::args()
        .nth(3)
        .map(|s| s.parse().expect("SPACING_MM"));
    let resampled = spacing.map(|s| resample::resample_isotropic(m, s));
    let m = resampled.as_ref().unwrap_or(m);
    let r = analyse(m, DEFAULT_MIN_CONTACT_MM2);
    let rim = |p: &chdmesh::diagnose::PairWhy| match p.rim {
        Some(x) => format!(
            "{:.1}mm2 thin {:.2}/{} {:?}",
            p.contact_mm2, x.thin_share, x.rim_voxels, x.reading
        ),
        None => format!("{:.1}mm2", p.contact_mm2),
    };
    println!(
        "{name:<34} {:<24} ASD[{}] VSD[{}] Ao-RV {:.1} share {:.2}",
        r.diagnosis_text(),
        rim(&r.why.asd),
        rim(&r.why.vsd),
        r.why.aorta.rv.contact_mm2,
        r.why.aorta.rv_share
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let labels: LabelConvention = args
        .get(2)
        .map_or(Ok(LabelConvention::Mmwhs), |l| l.parse())
        .unwrap_or_else(|e| panic!("LABELS: {e}"));
    let map = nifti::read_label_map(std::path::Path::new(&args[1]), labels)
        .unwrap_or_else(|e| panic!("{}: {e}", args[1]));
    let map = Crop::around(&map, |l| l != 0, [8; 3])
        .unwrap()
        .extract(&map);
    use Structure::*;
    line("as it is", &map);
    for gap in [4.0, 6.0, 10.0] {
        for brk in [0.0, 2.0, 4.0, 8.0] {
            let m = unlabel_septum(&map, LA, RA, gap, brk);
            let m = unlabel_septum(&m, Ao, RV, gap, brk);
            line(&format!("unlabelled gap {gap} break {brk}"), &m);
        }
    }
    for d in [3.0, 5.0, 8.0, 12.0, 20.0] {
        for (a, b, what) in [(LA, RA, "ASD"), (LV, RV, "VSD")] {
            match cut_septal_opening(&map, a, b, d / 2.0, 12.0) {
                Some(m) => line(&format!("{what} {d} mm"), &m),
                None => println!("{what} {d} mm: no septum to cut"),
            }
        }
    }
}
