//! Synthetic image time per 128^3 map (`cargo bench --bench synth`, or
//! `scripts/bench/bench-synth`): `ct` and `random` with all cores and with one,
//! against two baselines measured in the same run on the same map: building
//! the phantom's label map, and writing it as `.nii.gz`. Prints times and
//! ratios (and the ratio to the 1 s target); the only check is that the
//! thread count does not change a byte.

use std::time::Instant;

use chdmesh::base::anatomy::{Diagnosis, LabelConvention};
use chdmesh::labelmap::dataset::Split;
use chdmesh::labelmap::nifti;
use chdmesh::phantom::{generate_subject, CohortOptions, SubjectPlan};
use chdmesh::synth::{synthesize, ImageMode, SynthOptions};

const REPEATS: usize = 5;

/// Median wall time of `f` over [`REPEATS`] runs (s).
fn median(mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..REPEATS)
        .map(|_| {
            let c = Instant::now();
            f();
            c.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[REPEATS / 2]
}

fn main() {
    let plan = SubjectPlan {
        name: "bench".into(),
        index: 0,
        diagnosis: Diagnosis::NORMAL,
        split: Split::Train,
    };
    let opts = CohortOptions::default();
    let map = generate_subject(&plan, &opts).unwrap().1;
    let dir = tempfile::tempdir().unwrap();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let build = median(|| drop(generate_subject(&plan, &opts).unwrap()));
    let write = median(|| {
        nifti::write_label_map(
            &dir.path().join("l.nii.gz"),
            &map,
            LabelConvention::ImageChd,
        )
        .unwrap()
    });
    println!(
        "synthetic image of a {:?} phantom (1.25 mm), median of {REPEATS}",
        map.dims
    );
    println!("  baseline: build the label map {build:.3} s; write it (.nii.gz) {write:.3} s");
    for mode in [ImageMode::Ct, ImageMode::Random] {
        let o = SynthOptions {
            mode,
            ..SynthOptions::default()
        };
        let all = median(|| drop(synthesize(&map, &o, "b").unwrap()));
        let single = one.install(|| median(|| drop(synthesize(&map, &o, "b").unwrap())));
        let same = synthesize(&map, &o, "b").unwrap().data
            == one.install(|| synthesize(&map, &o, "b").unwrap().data);
        assert!(same, "{mode}: the thread count changed the image");
        println!(
            "  {:<6}: {all:.3} s with {cores} threads, {single:.3} s with 1 (speed-up {:.2}x); {:.2}x the label map's build, {:.2}x its write; {:.2} of the 1 s target",
            mode.name(),
            single / all,
            all / build,
            all / write,
            all
        );
    }
}
