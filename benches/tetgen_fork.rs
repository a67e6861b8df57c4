//! The cost of one forked TetGen call (`cargo bench --bench tetgen_fork`):
//! a trivial input, where fork + pipe + waitpid dominate, and the input on
//! which TetGen 1.5 crashes in its child, each against spawning `/bin/true`
//! in the same run (the price of any child process on this machine).
//! Prints medians and ratios; asserts nothing.

use std::process::Command;
use std::time::Instant;

use chdmesh::ffi::tetgen::{tetrahedralize, TetOptions};

const CALLS: usize = 50;

/// Median milliseconds per call of `f` over 5 rounds of [`CALLS`] calls.
fn per_call_ms(mut f: impl FnMut()) -> f64 {
    let mut rounds: Vec<f64> = (0..5)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..CALLS {
                f();
            }
            t.elapsed().as_secs_f64() * 1e3 / CALLS as f64
        })
        .collect();
    rounds.sort_by(f64::total_cmp);
    rounds[rounds.len() / 2]
}

/// A tetrahedron's surface.
fn tetrahedron() -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let v = vec![
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ];
    (v, vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
}

/// Two overlapping octahedra: a self-intersecting surface, the failing path.
fn crossing_octahedra() -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let one = |c: [f64; 3]| -> Vec<[f64; 3]> {
        let d = [
            [1.0, 0.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.0, 0.0, -1.0],
        ];
        d.iter()
            .map(|p| [c[0] + p[0], c[1] + p[1], c[2] + p[2]])
            .collect()
    };
    let faces = [
        [0, 2, 4],
        [2, 1, 4],
        [1, 3, 4],
        [3, 0, 4],
        [2, 0, 5],
        [1, 2, 5],
        [3, 1, 5],
        [0, 3, 5],
    ];
    let mut v = one([0.0; 3]);
    v.extend(one([0.5, 0.1, 0.05]));
    let mut f: Vec<[u32; 3]> = faces.to_vec();
    f.extend(faces.iter().map(|t| t.map(|i| i + 6)));
    (v, f)
}

fn main() {
    let opts = TetOptions::default();
    let (v, f) = tetrahedron();
    let (cv, cf) = crossing_octahedra();
    let spawn = per_call_ms(|| {
        Command::new("/bin/true")
            .status()
            .expect("spawning /bin/true");
    });
    let ok = per_call_ms(|| {
        tetrahedralize(&v, &f, &opts).expect("one tetrahedron");
    });
    let crash = per_call_ms(|| {
        let _ = tetrahedralize(&cv, &cf, &opts);
    });
    println!("spawn /bin/true:        {spawn:.3} ms per call (baseline)");
    println!(
        "tetgen, one tet:        {ok:.3} ms per call, {:.2}x the baseline",
        ok / spawn
    );
    println!(
        "tetgen, crashing input: {crash:.3} ms per call, {:.2}x the baseline",
        crash / spawn
    );
}
