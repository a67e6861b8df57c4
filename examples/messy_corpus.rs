//! Dev tool: a corpus of messy variants of a label map for
//! `scripts/checks/check-messy` and `caps-report`: `N` variants, the
//! defects in turn (`chdmesh::labelmap::messy`), variant `i` drawn from
//! seed `i`, resampled to SPACING_MM first, written as ImageCHD-labelled
//! `.nii.gz`. LABELS is the map's convention (default mmwhs).
//! Usage: messy_corpus MAP SPACING_MM N OUT_DIR [LABELS]
use chdmesh::base::anatomy::LabelConvention;
use chdmesh::labelmap::messy::{messy_variant, Defect};
use chdmesh::labelmap::{nifti, resample};
use rand::SeedableRng;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 5 && args.len() != 6 {
        eprintln!("usage: messy_corpus MAP SPACING_MM N OUT_DIR [LABELS]");
        std::process::exit(1);
    }
    let labels: LabelConvention = args
        .get(5)
        .map_or(Ok(LabelConvention::Mmwhs), |l| l.parse())
        .unwrap_or_else(|e| panic!("LABELS: {e}"));
    let map = nifti::read_label_map(std::path::Path::new(&args[1]), labels)
        .unwrap_or_else(|e| panic!("{}: {e}", args[1]));
    let map = resample::resample_isotropic(&map, args[2].parse().expect("SPACING_MM"));
    let n: usize = args[3].parse().expect("N");
    let out = std::path::Path::new(&args[4]);
    std::fs::create_dir_all(out).expect("OUT_DIR");
    for i in 0..n {
        let defect = Defect::ALL[i % Defect::ALL.len()];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(i as u64);
        let messy = messy_variant(&map, defect, &mut rng);
        let f = out.join(format!("{i:02}-{}.nii.gz", defect.name()));
        nifti::write_label_map(&f, &messy, LabelConvention::ImageChd).expect("written");
        println!("{}", f.display());
    }
}
