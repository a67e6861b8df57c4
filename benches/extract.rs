//! Extraction throughput on a 256^3 grid against skimage's marching cubes on
//! the same grid, in the same run (`cargo bench --bench extract`, or
//! `scripts/bench/bench-extract`, which also installs scikit-image).
//! Prints times, triangles per second and the ratio; asserts nothing.

use std::process::Command;
use std::time::Instant;

use chdmesh::mesh::extract_level_set;
use nalgebra::Matrix4;

const N: usize = 256;

/// A smooth blobby field: signed distance to the union of a few spheres (mm, 1 mm grid).
fn field() -> Vec<f32> {
    let spheres = [
        ([100.0, 110.0, 120.0], 50.0),
        ([160.0, 130.0, 110.0], 40.0),
        ([120.0, 170.0, 150.0], 35.0),
        ([80.0, 90.0, 180.0], 30.0),
        ([180.0, 70.0, 70.0], 28.0),
        ([60.0, 190.0, 60.0], 25.0),
    ];
    let mut v = vec![0f32; N * N * N];
    for k in 0..N {
        for j in 0..N {
            for i in 0..N {
                let p = [i as f64, j as f64, k as f64];
                let d = spheres
                    .iter()
                    .map(|(c, r)| {
                        ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2))
                            .sqrt()
                            - r
                    })
                    .fold(f64::INFINITY, f64::min);
                v[i + N * (j + N * k)] = d as f32;
            }
        }
    }
    v
}

fn median(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() {
    let values = field();
    let affine = Matrix4::identity();
    let mut times = Vec::new();
    let mut faces = 0;
    for _ in 0..3 {
        let t = Instant::now();
        let mesh = extract_level_set(&values, [N, N, N], &affine, 0.0, false).expect("extraction");
        times.push(t.elapsed().as_secs_f64());
        faces = mesh.triangles.len();
    }
    let ours = median(times);
    println!(
        "chdmesh marching tetrahedra, {N}^3: {ours:.3} s, {faces} triangles, {:.2} M triangles/s",
        faces as f64 / ours / 1e6
    );

    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench");
    std::fs::create_dir_all(&dir).unwrap();
    let grid = dir.join("grid256.f32");
    let bytes: Vec<u8> = values.iter().flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(&grid, bytes).unwrap();
    let python = std::env::var("BENCH_PYTHON")
        .unwrap_or_else(|_| format!("{}/.venv-test/bin/python", env!("CARGO_MANIFEST_DIR")));
    let script = format!(
        "import numpy as np, time\nfrom skimage.measure import marching_cubes\n\
         v = np.fromfile('{}', dtype='<f4').reshape(({N},{N},{N}))\nts=[]\n\
         for _ in range(3):\n    t=time.perf_counter(); verts, faces, _, _ = marching_cubes(v, 0.0); ts.append(time.perf_counter()-t)\n\
         ts.sort(); print(ts[1], len(faces))",
        grid.display()
    );
    match Command::new(&python).arg("-c").arg(&script).output() {
        Ok(out) if out.status.success() => {
            let s = String::from_utf8_lossy(&out.stdout);
            let mut it = s.split_whitespace();
            let sk: f64 = it.next().and_then(|x| x.parse().ok()).unwrap_or(f64::NAN);
            let sk_faces: usize = it.next().and_then(|x| x.parse().ok()).unwrap_or(0);
            println!("skimage marching_cubes,     {N}^3: {sk:.3} s, {sk_faces} triangles, {:.2} M triangles/s", sk_faces as f64 / sk / 1e6);
            println!(
                "ratio (skimage time / ours): {:.2}x  (>= 1 means ours is at least as fast)",
                sk / ours
            );
        }
        Ok(out) => println!(
            "skimage baseline failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ),
        Err(e) => {
            println!("skimage baseline not run ({python}: {e}); run scripts/bench/bench-extract")
        }
    }
}
