//! Training samples: the exact distance transform against brute force, the
//! sign convention, point sampling, targets and the distance-field cache.

use std::time::Instant;

use chdmesh::base::anatomy::{CubeMapping, Diagnosis, LabelConvention, Structure};
use chdmesh::labelmap::dataset::Split;
use chdmesh::labelmap::distance::{signed_distance, signed_distances};
use chdmesh::labelmap::nifti::{read_label_map, write_label_map};
use chdmesh::labelmap::LabelMap;
use chdmesh::model::samples::{
    cache_path, occupancy_targets_at, prepare, prepare_cached, sample_points, sample_points_mixed,
    SubjectSamples, CHANNELS,
};
use chdmesh::phantom::{generate_subject, CohortOptions, SubjectPlan};
use nalgebra::{Matrix4, Vector4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn phantom(size: usize, spacing_mm: f64) -> LabelMap {
    let opts = CohortOptions {
        n: 1,
        types: vec![],
        seed: 0,
        size,
        spacing_mm,
        image: None,
        ..CohortOptions::ellipsoid()
    };
    let plan = SubjectPlan {
        name: "s".into(),
        index: 0,
        diagnosis: Diagnosis::NORMAL,
        split: Split::Train,
    };
    generate_subject(&plan, &opts).expect("phantom builds").1
}

/// A 12x10x8 map with spacing 0.7 x 1.0 x 1.3 mm and random ellipsoidal
/// blobs of labels 1..=6 (7 is absent).
fn random_blobs(seed: u64) -> LabelMap {
    let dims = [12, 10, 8];
    let mut affine = Matrix4::identity();
    for (a, h) in [0.7, 1.0, 1.3].into_iter().enumerate() {
        affine[(a, a)] = h;
        affine[(a, 3)] = -3.0 + a as f64;
    }
    let mut map = LabelMap::new(dims, affine);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for _ in 0..14 {
        let label = rng.gen_range(1..=6u8);
        let c: [f64; 3] = std::array::from_fn(|a| rng.gen_range(0.0..dims[a] as f64));
        let r: [f64; 3] = std::array::from_fn(|_| rng.gen_range(0.8..3.5));
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let p = [i as f64, j as f64, k as f64];
                    let q: f64 = (0..3).map(|a| ((p[a] - c[a]) / r[a]).powi(2)).sum();
                    if q <= 1.0 {
                        let v = map.index(i, j, k);
                        map.data[v] = label;
                    }
                }
            }
        }
    }
    map
}

/// Signed distance by brute force, summing in the same order (x, y, z).
fn brute_force(map: &LabelMap, s: Structure) -> Vec<f32> {
    let [nx, ny, nz] = map.dims;
    let w = map.spacing().map(|h| h * h);
    let diag = (0..3)
        .map(|a| (map.dims[a] as f64 * map.spacing()[a]).powi(2))
        .sum::<f64>()
        .sqrt();
    let label = s.label();
    let mut out = vec![0.0f32; map.len()];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let inside = map.get(i, j, k) == label;
                let mut best = f64::INFINITY;
                for kk in 0..nz {
                    for jj in 0..ny {
                        for ii in 0..nx {
                            if (map.get(ii, jj, kk) == label) == inside {
                                continue;
                            }
                            let d = [
                                ii as f64 - i as f64,
                                jj as f64 - j as f64,
                                kk as f64 - k as f64,
                            ];
                            let sq =
                                w[0] * (d[0] * d[0]) + w[1] * (d[1] * d[1]) + w[2] * (d[2] * d[2]);
                            best = best.min(sq);
                        }
                    }
                }
                let d = if best.is_finite() { best.sqrt() } else { diag };
                out[map.index(i, j, k)] = (if inside { -d } else { d }) as f32;
            }
        }
    }
    out
}

#[test]
fn distance_transform_equals_brute_force_on_anisotropic_random_blobs() {
    for seed in 0..6 {
        let map = random_blobs(seed);
        let all = signed_distances(&map);
        for s in Structure::ALL {
            let expected = brute_force(&map, s);
            let got = signed_distance(&map, s);
            assert_eq!(
                got,
                all[s.index()],
                "seed {seed} {s}: single and batched fields differ"
            );
            // The band: the outside distance where it is at most max_mm, bit for bit.
            let present = map.count(s) > 0;
            for max_mm in [0.5, 2.0, 4.0] {
                let band = chdmesh::labelmap::distance::distance_within(&map, s, max_mm);
                for v in 0..map.len() {
                    let e = expected[v].max(0.0);
                    let want = if present && f64::from(e) <= max_mm {
                        e
                    } else {
                        f32::INFINITY
                    };
                    assert_eq!(
                        band[v].to_bits(),
                        want.to_bits(),
                        "seed {seed} {s} voxel {v} within {max_mm}"
                    );
                }
            }
            for v in 0..map.len() {
                assert_eq!(
                    got[v].to_bits(),
                    expected[v].to_bits(),
                    "seed {seed} {s} voxel {v}: {} vs brute force {}",
                    got[v],
                    expected[v]
                );
            }
        }
    }
}

#[test]
fn sign_convention_negative_inside_and_antisymmetric() {
    // A 3x3x3 LV block in a 9^3 grid, everything else RV (the complement).
    let mut map = LabelMap::isotropic([9, 9, 9], 1.5, [0.0; 3]);
    for k in 0..9 {
        for j in 0..9 {
            for i in 0..9 {
                let inside = (3..6).contains(&i) && (3..6).contains(&j) && (3..6).contains(&k);
                let v = map.index(i, j, k);
                map.data[v] = if inside {
                    Structure::LV.label()
                } else {
                    Structure::RV.label()
                };
            }
        }
    }
    let lv = signed_distance(&map, Structure::LV);
    let rv = signed_distance(&map, Structure::RV);
    let at = |i, j, k| lv[map.index(i, j, k)];
    assert_eq!(
        at(4, 4, 4),
        -3.0,
        "centre: two voxels to the nearest outside centre"
    );
    assert_eq!(at(3, 4, 4), -1.5, "inside contour voxel: -1 voxel");
    assert_eq!(at(2, 4, 4), 1.5, "outside face neighbour: +1 voxel");
    assert_eq!(at(0, 4, 4), 4.5);
    assert_eq!(
        at(2, 2, 4),
        (2.0f64 * 1.5 * 1.5).sqrt() as f32,
        "diagonal neighbour"
    );
    for v in 0..map.len() {
        assert!(lv[v] != 0.0);
        assert_eq!(lv[v] < 0.0, map.data[v] == Structure::LV.label());
        assert_eq!(lv[v], -rv[v], "complement's field is the negation");
    }
    // An absent structure is at the grid diagonal everywhere.
    let pa = signed_distance(&map, Structure::PA);
    let diag = (3.0f64 * (9.0 * 1.5f64).powi(2)).sqrt() as f32;
    assert!(pa.iter().all(|&x| x == diag));
}

#[test]
fn sphere_distance_is_radius_offset_within_a_voxel() {
    let n = 41;
    let h = 1.0;
    let r = 12.3;
    let c = -(n as f64 - 1.0) / 2.0 * h;
    let mut map = LabelMap::isotropic([n; 3], h, [c; 3]);
    for v in 0..map.len() {
        let p = map.world([(v % n) as f64, ((v / n) % n) as f64, (v / (n * n)) as f64]);
        let d = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        if d <= r {
            map.data[v] = Structure::Ao.label();
        }
    }
    let sdf = signed_distance(&map, Structure::Ao);
    let mut worst = 0.0f64;
    for (v, &s) in sdf.iter().enumerate() {
        let p = map.world([(v % n) as f64, ((v / n) % n) as f64, (v / (n * n)) as f64]);
        let d = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - r;
        worst = worst.max((s as f64 - d).abs());
        assert!(
            (s as f64 - d).abs() <= h,
            "voxel {v}: sdf {s} vs |x| - r = {d}"
        );
    }
    eprintln!("sphere: max | sdf - (|x| - r) | = {worst:.3} mm (voxel {h} mm)");
}

/// Trilinear interpolation of one distance channel at a fractional index.
fn sdf_at(s: &SubjectSamples, c: usize, p: [f64; 3]) -> f64 {
    let [nx, ny, _] = s.dims;
    let mut base = [0usize; 3];
    let mut t = [0.0; 3];
    for a in 0..3 {
        let x = p[a].clamp(0.0, (s.dims[a] - 1) as f64);
        base[a] = (x.floor() as usize).min(s.dims[a] - 2);
        t[a] = x - base[a] as f64;
    }
    let mut acc = 0.0;
    for corner in 0..8 {
        let mut w = 1.0;
        let mut idx = [0; 3];
        for a in 0..3 {
            let hi = (corner >> a) & 1 == 1;
            idx[a] = base[a] + hi as usize;
            w *= if hi { t[a] } else { 1.0 - t[a] };
        }
        acc += w * s.sdf[c][idx[0] + nx * (idx[1] + ny * idx[2])] as f64;
    }
    acc
}

/// Share of `points` farther than `mm` from every structure's surface.
fn far_share(
    s: &SubjectSamples,
    map: &LabelMap,
    mapping: &CubeMapping,
    points: &[[f32; 3]],
    mm: f64,
) -> f64 {
    let inv = map.affine.try_inverse().unwrap();
    let far = points
        .iter()
        .filter(|p| {
            let w = mapping.to_mm(p.map(|x| x as f64));
            let q = inv * Vector4::new(w[0], w[1], w[2], 1.0);
            (0..CHANNELS).all(|c| sdf_at(s, c, [q[0], q[1], q[2]]).abs() > mm)
        })
        .count();
    far as f64 / points.len() as f64
}

#[test]
fn a_uniform_share_reaches_the_far_background_the_reference_weights_never_draw() {
    let map = phantom(64, 2.5);
    let s = prepare(&map);
    let mapping = CubeMapping::new([0.0; 3], 80.0).unwrap();
    let n = 8192;
    let draw = |k| sample_points_mixed(&s, &mapping, n, k, &mut ChaCha8Rng::seed_from_u64(5));
    // No uniform share is exactly the reference's scheme, draw for draw.
    assert_eq!(
        draw(0),
        sample_points(&s, &mapping, n, &mut ChaCha8Rng::seed_from_u64(5))
    );
    let (base, _) = draw(0);
    let (mixed, targets) = draw(n / 8);
    assert_eq!(mixed.len(), n);
    // Voxels farther than 25 mm from every surface: the uniform eighth
    // brings a share of them in proportion to their volume, the
    // exponential weights about none.
    let (b, m) = (
        far_share(&s, &map, &mapping, &base, 25.0),
        far_share(&s, &map, &mapping, &mixed, 25.0),
    );
    let tail = far_share(&s, &map, &mapping, &mixed[n - n / 8..], 25.0);
    eprintln!("points > 25 mm from any surface: reference {:.2} %, with a uniform eighth {:.2} % (of that eighth {:.1} %)", 100.0 * b, 100.0 * m, 100.0 * tail);
    assert!(b < 0.002, "the reference weights drew {b} far points");
    assert!(tail > 0.1, "the uniform eighth is not uniform: {tail} far");
    assert!(m > 10.0 * b.max(1e-4));
    // Far points are background in every channel.
    for (p, t) in mixed.iter().zip(&targets).skip(n - n / 8) {
        if far_share(&s, &map, &mapping, &[*p], 25.0) == 1.0 {
            assert!(t.iter().all(|&x| x == 0.0), "{t:?}");
        }
    }
    // The share never exceeds the whole-grid quarter it is taken from.
    let (all, _) = draw(n);
    assert_eq!(all.len(), n);
    assert!(far_share(&s, &map, &mapping, &all, 25.0) < 0.25 + 1e-9 + b);
}

#[test]
fn sampling_is_deterministic_boundary_heavy_and_inside_the_cube() {
    let map = phantom(64, 2.5);
    let s = prepare(&map);
    let h = 2.5;
    // The grid spans +-78.75 mm: it fits the cube.
    let mapping = CubeMapping::new([0.0; 3], 80.0).unwrap();
    let n = 16384;
    let draw = |seed| sample_points(&s, &mapping, n, &mut ChaCha8Rng::seed_from_u64(seed));
    let (p1, t1) = draw(7);
    let (p2, t2) = draw(7);
    let (p3, _) = draw(8);
    assert_eq!(p1.len(), n);
    assert_eq!(t1.len(), n);
    assert_eq!(p1, p2, "same seed, same points");
    assert_eq!(t1, t2, "same seed, same targets");
    assert_ne!(p1, p3, "different seed, different points");
    let mut light = s.clone();
    light.drop_distance_fields();
    assert!(light.sdf.is_empty());
    assert_eq!(
        sample_points(&light, &mapping, n, &mut ChaCha8Rng::seed_from_u64(7)),
        (p1.clone(), t1.clone()),
        "sampling does not need the distance fields"
    );

    let inv = map.affine.try_inverse().unwrap();
    let mut close = 0;
    let mut soft = 0;
    for (p, t) in p1.iter().zip(&t1) {
        assert!(
            p.iter().all(|x| x.abs() <= 1.05),
            "point {p:?} outside the cube"
        );
        assert!(
            t.iter().all(|x| (0.0..=1.0).contains(x)),
            "target {t:?} outside [0, 1]"
        );
        assert!(
            t.iter().sum::<f32>() <= 1.0 + 1e-5,
            "labels are disjoint: {t:?}"
        );
        let mm = mapping.to_mm(p.map(|x| x as f64));
        let q = inv * Vector4::new(mm[0], mm[1], mm[2], 1.0);
        let ijk = [q[0], q[1], q[2]];
        // The zero level of the interpolated field is the boundary; one
        // voxel off it the field reads about 1.5 voxels.
        let nearest = (0..CHANNELS)
            .map(|c| sdf_at(&s, c, ijk).abs())
            .fold(f64::INFINITY, f64::min);
        if nearest <= 2.0 * h {
            close += 1;
        }
        // Two voxels off the boundary all eight corners agree (the field
        // changes by at most a cell diagonal, sqrt(3) voxels, across a cell).
        for c in 0..CHANNELS {
            let d = sdf_at(&s, c, ijk);
            if d < -2.0 * h {
                assert_eq!(t[c], 1.0, "deep inside ({d} mm) channel {c}: {t:?}");
            } else if d > 2.0 * h {
                assert_eq!(t[c], 0.0, "far outside ({d} mm) channel {c}: {t:?}");
            }
        }
        if t.iter().any(|&x| x > 0.0 && x < 1.0) {
            soft += 1;
        }
    }
    let close_share = close as f64 / n as f64;
    let soft_share = soft as f64 / n as f64;
    eprintln!(
        "phantom 64^3: {} boundary voxels; {:.1}% of points within ~1.5 voxels of a boundary, {:.1}% soft targets",
        s.near.len(),
        100.0 * close_share,
        100.0 * soft_share
    );
    assert!(
        close_share >= 0.75,
        "only {:.1}% of points near a boundary",
        100.0 * close_share
    );

    // Targets at voxel centres: 1 deep inside, 0 far outside, for every channel.
    let mut centres = Vec::new();
    let mut expected = Vec::new();
    for v in (0..s.len()).step_by(7) {
        let ijk = [(v % 64) as f64, ((v / 64) % 64) as f64, (v / 4096) as f64];
        centres.push(map.world(ijk));
        expected.push(v);
    }
    let targets = occupancy_targets_at(&s, &centres).unwrap();
    let (mut deep, mut far) = (0, 0);
    for (t, &v) in targets.iter().zip(&expected) {
        for (c, &tc) in t.iter().enumerate() {
            let d = s.sdf[c][v];
            assert_eq!(
                tc,
                if d < 0.0 { 1.0 } else { 0.0 },
                "voxel centre {v} channel {c}"
            );
            if d < -2.0 * h as f32 {
                deep += 1;
            } else if d > 2.0 * h as f32 {
                far += 1;
            }
        }
    }
    assert!(deep > 100 && far > 1000);
    // Halfway between an inside and an outside centre the target is 1/2.
    let &v = s
        .near
        .iter()
        .find(|&&v| s.sdf[0][v as usize] < 0.0 && s.sdf[0][v as usize + 1] > 0.0)
        .unwrap();
    let v = v as usize;
    let mid = map.world([
        (v % 64) as f64 + 0.5,
        ((v / 64) % 64) as f64,
        (v / 4096) as f64,
    ]);
    assert_eq!(occupancy_targets_at(&s, &[mid]).unwrap()[0][0], 0.5);
}

#[test]
fn near_set_is_both_sides_of_every_boundary_weighted_by_channels() {
    let map = random_blobs(3);
    let s = prepare(&map);
    let [nx, ny, nz] = map.dims;
    for v in 0..map.len() {
        let (i, j, k) = (v % nx, (v / nx) % ny, v / (nx * ny));
        // Channels with a face neighbour of the other class.
        let mut count = 0;
        for st in Structure::ALL {
            let me = map.data[v] == st.label();
            let mut nb = Vec::new();
            if i > 0 {
                nb.push(v - 1);
            }
            if i + 1 < nx {
                nb.push(v + 1);
            }
            if j > 0 {
                nb.push(v - nx);
            }
            if j + 1 < ny {
                nb.push(v + nx);
            }
            if k > 0 {
                nb.push(v - nx * ny);
            }
            if k + 1 < nz {
                nb.push(v + nx * ny);
            }
            let face = nb.iter().any(|&w| (map.data[w] == st.label()) != me);
            // Within the largest spacing (1.3) also counts an in-plane xy diagonal (1.22).
            let d = s.sdf[st.index()][v].abs();
            assert_eq!(
                d <= 1.3 + 1e-5,
                face || (d - (0.49f32 + 1.0).sqrt()).abs() < 1e-6,
                "voxel {v} {st}"
            );
            if d <= 1.3 + 1e-5 {
                count += 1;
            }
        }
        match s.near.binary_search(&(v as u32)) {
            Ok(pos) => assert_eq!(s.near_weight[pos], count as f32),
            Err(_) => assert_eq!(count, 0),
        }
    }
}

#[test]
fn a_128_cubed_phantom_prepares_seven_fields_and_samples_full_batches() {
    // Its times are printed for the record; no test asserts a duration.
    let map = phantom(128, 1.25);
    let _ = prepare(&phantom(32, 5.0)); // warm the thread pool
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let t = Instant::now();
        let s = prepare(&map);
        best = best.min(t.elapsed().as_secs_f64());
        assert_eq!(s.sdf.len(), 7);
    }
    let t = Instant::now();
    let sdf = signed_distances(&map);
    let edt = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let s = SubjectSamples::from_sdf(map.dims, map.affine, sdf.into_iter().collect());
    let tables = t.elapsed().as_secs_f64();
    let mapping = CubeMapping::new([0.0; 3], 80.0).unwrap();
    let t = Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..10 {
        let (p, _) = sample_points(&s, &mapping, 16384, &mut rng);
        assert_eq!(p.len(), 16384);
    }
    let sample = t.elapsed().as_secs_f64() / 10.0;
    eprintln!(
        "prepare 128^3 phantom: best {:.0} ms (distance fields {:.0} ms + tables {:.0} ms) on {} threads; \
         sample 16384 points: {:.2} ms",
        best * 1e3,
        edt * 1e3,
        tables * 1e3,
        rayon::current_num_threads(),
        sample * 1e3
    );
}

#[test]
fn cache_hits_and_rebuilds_truncated_or_corrupt_files() {
    use std::os::unix::fs::MetadataExt;
    let dir = tempfile::tempdir().unwrap();
    let map_path = dir.path().join("s.nii.gz");
    write_label_map(&map_path, &phantom(64, 2.5), LabelConvention::ImageChd).unwrap();
    let map = read_label_map(&map_path, LabelConvention::ImageChd).unwrap();
    let cache = dir.path().join("cache");
    let fresh = prepare(&map);

    let first = prepare_cached(&map_path, &map, &cache).unwrap();
    let file = cache_path(&map_path, &map, &cache).unwrap();
    assert!(file.extension().is_some_and(|e| e == "sdf"));
    let meta = std::fs::metadata(&file).unwrap();
    assert_eq!(meta.len() as usize, 168 + 7 * 4 * map.len() + 8);
    assert_eq!(first.sdf, fresh.sdf);

    let hit = prepare_cached(&map_path, &map, &cache).unwrap();
    assert_eq!(
        std::fs::metadata(&file).unwrap().ino(),
        meta.ino(),
        "a hit does not rewrite the file"
    );
    assert_eq!(hit.sdf, fresh.sdf);
    assert_eq!(hit.near, fresh.near);
    assert_eq!(hit.near_weight, fresh.near_weight);
    assert_eq!(hit.far_prob, fresh.far_prob);
    assert_eq!(hit.far_alias, fresh.far_alias);
    let mapping = CubeMapping::new([0.0; 3], 80.0).unwrap();
    let a = sample_points(&hit, &mapping, 1000, &mut ChaCha8Rng::seed_from_u64(3));
    let b = sample_points(&fresh, &mapping, 1000, &mut ChaCha8Rng::seed_from_u64(3));
    assert_eq!(a, b);

    // Truncated: rebuilt to full length.
    let bytes = std::fs::read(&file).unwrap();
    std::fs::write(&file, &bytes[..bytes.len() / 2]).unwrap();
    let rebuilt = prepare_cached(&map_path, &map, &cache).unwrap();
    assert_eq!(rebuilt.sdf, fresh.sdf);
    assert_eq!(std::fs::read(&file).unwrap(), bytes);

    // One flipped byte in the payload (sign kept): caught by the checksum.
    let mut bad = bytes.clone();
    bad[168 + 4 * 1000] ^= 0x01;
    std::fs::write(&file, &bad).unwrap();
    let ino = std::fs::metadata(&file).unwrap().ino();
    let rebuilt = prepare_cached(&map_path, &map, &cache).unwrap();
    assert_eq!(rebuilt.sdf, fresh.sdf);
    assert_ne!(
        std::fs::metadata(&file).unwrap().ino(),
        ino,
        "corrupt file rewritten"
    );
    assert_eq!(std::fs::read(&file).unwrap(), bytes);

    // Garbage of the right length.
    std::fs::write(&file, vec![0u8; bytes.len()]).unwrap();
    assert_eq!(
        prepare_cached(&map_path, &map, &cache).unwrap().sdf,
        fresh.sdf
    );
    assert_eq!(std::fs::read(&file).unwrap(), bytes);

    // A different file is a different key.
    let other_path = dir.path().join("t.nii.gz");
    let other = phantom(40, 4.0);
    write_label_map(&other_path, &other, LabelConvention::ImageChd).unwrap();
    assert_ne!(cache_path(&other_path, &other, &cache).unwrap(), file);
    // The same file with a map on another grid (or labelled otherwise) is
    // another entry, never served the first one's fields.
    let mut shifted = map.clone();
    shifted.affine[(0, 3)] += 1.0;
    assert_ne!(cache_path(&map_path, &shifted, &cache).unwrap(), file);
    let mut relabelled = map.clone();
    relabelled.data.iter_mut().for_each(|l| {
        *l = if *l == 1 {
            2
        } else if *l == 2 {
            1
        } else {
            *l
        }
    });
    assert_ne!(cache_path(&map_path, &relabelled, &cache).unwrap(), file);
    let s = prepare_cached(&map_path, &relabelled, &cache).unwrap();
    assert_eq!(s.sdf[0], fresh.sdf[1]);
    assert_eq!(
        std::fs::read(&file).unwrap(),
        bytes,
        "the first entry is untouched"
    );
    std::fs::remove_file(cache_path(&map_path, &relabelled, &cache).unwrap()).unwrap();

    // No leftover temporary files.
    let names: Vec<_> = std::fs::read_dir(&cache)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");
}

#[test]
fn thin_grids_and_empty_maps_work() {
    // Flat grids: the transform still equals brute force.
    for dims in [[9, 7, 1], [1, 6, 4], [5, 1, 1], [1, 1, 1]] {
        let mut affine = Matrix4::identity();
        affine[(0, 0)] = 0.9;
        affine[(1, 1)] = 1.1;
        affine[(2, 2)] = 1.7;
        let mut map = LabelMap::new(dims, affine);
        let mut rng = ChaCha8Rng::seed_from_u64(dims.iter().product::<usize>() as u64);
        for l in map.data.iter_mut() {
            *l = rng.gen_range(0..3u8);
        }
        for s in Structure::ALL {
            assert_eq!(
                signed_distance(&map, s),
                brute_force(&map, s),
                "{dims:?} {s}"
            );
        }
        let s = prepare(&map);
        let mapping = CubeMapping::new([0.0; 3], 20.0).unwrap();
        let (p, t) = sample_points(&s, &mapping, 101, &mut ChaCha8Rng::seed_from_u64(0));
        assert_eq!((p.len(), t.len()), (101, 101));
        assert!(t.iter().flatten().all(|x| (0.0..=1.0).contains(x)));
    }
    // All background: no boundary, every point from the (uniform) whole-grid table.
    let map = LabelMap::isotropic([6, 5, 4], 2.0, [0.0; 3]);
    let s = prepare(&map);
    assert!(s.near.is_empty());
    let mapping = CubeMapping::new([5.0, 4.0, 3.0], 10.0).unwrap();
    let (p, t) = sample_points(&s, &mapping, 64, &mut ChaCha8Rng::seed_from_u64(0));
    assert_eq!(p.len(), 64);
    assert!(t.iter().flatten().all(|&x| x == 0.0));
    // An empty grid gives no points and no panic.
    let empty = prepare(&LabelMap::isotropic([0, 4, 4], 1.0, [0.0; 3]));
    assert!(
        sample_points(&empty, &mapping, 10, &mut ChaCha8Rng::seed_from_u64(0))
            .0
            .is_empty()
    );
    assert!(occupancy_targets_at(&empty, &[[0.0; 3]]).is_err());
}

#[test]
fn whole_grid_table_follows_the_reference_weight() {
    for seed in [1, 4] {
        let map = random_blobs(seed);
        let s = prepare(&map);
        let n = s.len();
        // The reference's formula, directly (no overflow at this size).
        let mut w = vec![0.0f64; n];
        for c in 0..CHANNELS {
            let abs: Vec<f64> = s.sdf[c].iter().map(|x| x.abs() as f64).collect();
            let max = abs.iter().copied().fold(0.0, f64::max);
            let mean = abs.iter().sum::<f64>() / n as f64;
            for (wv, a) in w.iter_mut().zip(&abs) {
                *wv += (20.0 * (max - a) / mean).exp();
            }
        }
        let total: f64 = w.iter().sum();
        // The probability the alias table gives each voxel.
        let mut p = vec![0.0f64; n];
        for i in 0..n {
            let keep = s.far_prob[i] as f64;
            p[i] += keep / n as f64;
            p[s.far_alias[i] as usize] += (1.0 - keep) / n as f64;
        }
        for i in 0..n {
            let expected = w[i] / total;
            assert!(
                (p[i] - expected).abs() <= 1e-9 + 1e-5 * expected,
                "seed {seed} voxel {i}: table {} vs reference {expected}",
                p[i]
            );
        }
    }
}

#[test]
fn junction_set_is_boundary_voxels_near_two_blood_pools() {
    use chdmesh::model::samples::{JUNCTION_MM, SEPARATION_MM};
    let map = random_blobs(5);
    let s = prepare(&map);
    let fields: Vec<Vec<f32>> = Structure::ALL
        .iter()
        .map(|&st| brute_force(&map, st))
        .collect();
    let mut expected = Vec::new();
    let mut expected_separation = Vec::new();
    for v in 0..map.len() {
        let near = s.near.binary_search(&(v as u32)).is_ok();
        let pools = |mm: f32| {
            Structure::ALL
                .iter()
                .filter(|st| st.is_blood_pool() && fields[st.index()][v].abs() <= mm)
                .count()
        };
        if near && pools(JUNCTION_MM) >= 2 {
            expected.push(v as u32);
        } else if near && pools(SEPARATION_MM) >= 2 {
            expected_separation.push(v as u32);
        }
    }
    assert!(!expected.is_empty() && expected.len() < s.near.len());
    assert!(!expected_separation.is_empty());
    assert_eq!(s.junction, expected);
    assert_eq!(s.separation, expected_separation);
}

#[test]
fn separation_share_samples_a_pulmonary_atresia_gap() {
    // PuA: the RV outflow and the PA trunk are 4-8 mm apart, no junction
    // there; the separation voxels cover that gap and the n/8 share after
    // the junction quarter lands within SEPARATION_MM of two pools.
    use chdmesh::model::samples::SEPARATION_MM;
    let map = phantom_96("VSD+PuA");
    let s = prepare(&map);
    let (rv, pa) = (Structure::RV.index(), Structure::PA.index());
    let in_gap = s
        .separation
        .iter()
        .filter(|&&v| {
            s.sdf[rv][v as usize].abs() <= SEPARATION_MM
                && s.sdf[pa][v as usize].abs() <= SEPARATION_MM
        })
        .count();
    let rv_pa_junction = s
        .junction
        .iter()
        .filter(|&&v| s.sdf[rv][v as usize].abs() <= 3.0 && s.sdf[pa][v as usize].abs() <= 3.0)
        .count();
    eprintln!("PuA 96^3: {in_gap} RV-PA separation voxels, {rv_pa_junction} RV-PA junction voxels");
    assert!(in_gap > 0, "the atresia gap has separation voxels");
    assert_eq!(rv_pa_junction, 0, "a PuA heart has no RV-PA junction");
    let mapping = CubeMapping::new([0.0; 3], 200.0).unwrap();
    let n = 4096;
    let (p, _) = sample_points(&s, &mapping, n, &mut ChaCha8Rng::seed_from_u64(2));
    let inv = map.affine.try_inverse().unwrap();
    let pools: Vec<usize> = Structure::ALL
        .iter()
        .filter(|s| s.is_blood_pool())
        .map(|s| s.index())
        .collect();
    let close = p[n / 4..n / 4 + n / 8]
        .iter()
        .filter(|q| {
            let mm = mapping.to_mm(q.map(|x| x as f64));
            let ijk = inv * Vector4::new(mm[0], mm[1], mm[2], 1.0);
            let near = pools.iter().filter(|&&c| {
                sdf_at(&s, c, [ijk[0], ijk[1], ijk[2]]).abs() <= SEPARATION_MM as f64 + 2.5 * 1.6
            });
            near.count() >= 2
        })
        .count();
    assert!(
        close as f64 >= 0.9 * (n / 8) as f64,
        "{close} of {} separation points near two pools",
        n / 8
    );
}

/// One phantom of `diagnosis` on a 96^3 grid of 1.6 mm voxels.
fn phantom_96(diagnosis: &str) -> LabelMap {
    let plan = SubjectPlan {
        name: "t".into(),
        index: 0,
        diagnosis: diagnosis.parse().unwrap(),
        split: Split::Train,
    };
    let opts = CohortOptions {
        n: 1,
        types: vec![],
        seed: 0,
        size: 96,
        spacing_mm: 1.6,
        image: None,
        ..CohortOptions::ellipsoid()
    };
    generate_subject(&plan, &opts).unwrap().1
}

#[test]
fn junction_quarter_lands_where_two_pools_meet() {
    // A VSD phantom: the septal hole and valve planes are junctions; Normal
    // has junctions too (valve gaps), but none across the 8-12 mm septum.
    let map = phantom_96("VSD");
    let s = prepare(&map);
    let share = s.junction.len() as f64 / s.near.len() as f64;
    eprintln!(
        "VSD 96^3: {} junction of {} boundary voxels ({:.1}%)",
        s.junction.len(),
        s.near.len(),
        100.0 * share
    );
    assert!(share > 0.005 && share < 0.5, "junction share {share}");
    // Every LV voxel with an RV face neighbour (the defect) is a junction voxel.
    let [nx, _, _] = map.dims;
    let lv = Structure::LV.label();
    let rv = Structure::RV.label();
    let mut contacts = 0;
    for v in 0..map.len() - 1 {
        if map.data[v] == lv && map.data[v + 1] == rv || map.data[v] == rv && map.data[v + 1] == lv
        {
            contacts += 1;
            assert!(
                s.junction.binary_search(&(v as u32)).is_ok(),
                "contact voxel {v} (nx {nx})"
            );
        }
    }
    assert!(contacts > 0, "the VSD phantom has an LV-RV contact along x");
    let mapping = CubeMapping::new([0.0; 3], 200.0).unwrap();
    let n = 4096;
    let (p, _) = sample_points(&s, &mapping, n, &mut ChaCha8Rng::seed_from_u64(1));
    assert_eq!(p.len(), n);
    // The first quarter comes from junction voxels: within a jittered voxel
    // of two blood pools.
    let inv = map.affine.try_inverse().unwrap();
    let pools: Vec<usize> = Structure::ALL
        .iter()
        .filter(|s| s.is_blood_pool())
        .map(|s| s.index())
        .collect();
    let mut close = 0;
    for q in &p[..n / 4] {
        let mm = mapping.to_mm(q.map(|x| x as f64));
        let ijk = inv * Vector4::new(mm[0], mm[1], mm[2], 1.0);
        let near_pools = pools
            .iter()
            .filter(|&&c| sdf_at(&s, c, [ijk[0], ijk[1], ijk[2]]).abs() <= 3.0 + 2.5 * 1.6)
            .count();
        close += usize::from(near_pools >= 2);
    }
    assert!(
        close as f64 >= 0.9 * (n / 4) as f64,
        "{close} of {} junction points near two pools",
        n / 4
    );
}
