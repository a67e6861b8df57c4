//! TetGen bridge: self-intersection detection against an independent
//! brute-force count, tetrahedralization guarantees (positive volumes in VTK
//! order, surface vertices preserved in order, volume), crash isolation, and
//! the quality metrics.
use chdmesh::ffi::tetgen::{run, self_intersections, tetrahedralize, TetOptions};
use chdmesh::mesh::quality::{quality_stats, tet_quality};
use chdmesh::Error;
use std::collections::{BTreeSet, HashMap};
use std::time::Instant;

use crate::util::{icosphere, two_spheres, V};
use chdmesh::base::geom::{cross, dot, sub};

/// Half a radius along x, plus a symmetry-breaking nudge (see `two_spheres`).
const SHIFT: V = [0.5, 0.01, 0.001];

fn enclosed_volume(v: &[V], f: &[[u32; 3]]) -> f64 {
    f.iter()
        .map(|t| dot(v[t[0] as usize], cross(v[t[1] as usize], v[t[2] as usize])) / 6.0)
        .sum()
}

// ---------------------------------------------------------------------------
// Independent brute-force triangle-triangle intersection

/// Sign of orient3d(a, b, c, d) with Shewchuk's static error bound
/// (orient3dfast, bound A): `None` when f64 cannot decide the sign, so a
/// count with no `None` is exact for these inputs.
fn orient(a: V, b: V, c: V, d: V) -> Option<i8> {
    let (ad, bd, cd) = (sub(a, d), sub(b, d), sub(c, d));
    let (bdxcdy, cdxbdy) = (bd[0] * cd[1], cd[0] * bd[1]);
    let (cdxady, adxcdy) = (cd[0] * ad[1], ad[0] * cd[1]);
    let (adxbdy, bdxady) = (ad[0] * bd[1], bd[0] * ad[1]);
    let det = ad[2] * (bdxcdy - cdxbdy) + bd[2] * (cdxady - adxcdy) + cd[2] * (adxbdy - bdxady);
    let permanent = (bdxcdy.abs() + cdxbdy.abs()) * ad[2].abs()
        + (cdxady.abs() + adxcdy.abs()) * bd[2].abs()
        + (adxbdy.abs() + bdxady.abs()) * cd[2].abs();
    let bound = (7.0 + 56.0 * f64::EPSILON / 2.0) * (f64::EPSILON / 2.0) * permanent;
    if det > bound {
        Some(1)
    } else if det < -bound {
        Some(-1)
    } else {
        None
    }
}

#[derive(Default, Debug)]
struct Undecided(usize);

/// Does segment pq cross triangle abc (properly, away from degeneracies)?
/// Degenerate or undecidable configurations are counted, not guessed.
fn segment_crosses(p: V, q: V, a: V, b: V, c: V, und: &mut bool) -> bool {
    let (Some(sp), Some(sq)) = (orient(a, b, c, p), orient(a, b, c, q)) else {
        *und = true;
        return false;
    };
    if sp == sq {
        return false;
    }
    let (Some(s1), Some(s2), Some(s3)) =
        (orient(p, q, a, b), orient(p, q, b, c), orient(p, q, c, a))
    else {
        *und = true;
        return false;
    };
    s1 == s2 && s2 == s3
}

/// Two triangles (no shared vertex) intersect iff an edge of one crosses
/// the other (for non-coplanar triangles in general position).
fn tri_tri(t: [V; 3], u: [V; 3], und: &mut Undecided) -> bool {
    let mut undecided = false;
    let hit = (0..3).any(|i| {
        segment_crosses(t[i], t[(i + 1) % 3], u[0], u[1], u[2], &mut undecided)
            || segment_crosses(u[i], u[(i + 1) % 3], t[0], t[1], t[2], &mut undecided)
    });
    if !hit && undecided {
        und.0 += 1;
    }
    hit
}

/// All pairs of triangles sharing no vertex that intersect: sweep and prune
/// on bounding boxes, then `tri_tri`.
fn brute_force_pairs(v: &[V], f: &[[u32; 3]]) -> (BTreeSet<(u32, u32)>, Undecided) {
    let boxes: Vec<(V, V)> = f
        .iter()
        .map(|t| {
            let mut lo = [f64::INFINITY; 3];
            let mut hi = [f64::NEG_INFINITY; 3];
            for &k in t {
                for d in 0..3 {
                    lo[d] = lo[d].min(v[k as usize][d]);
                    hi[d] = hi[d].max(v[k as usize][d]);
                }
            }
            (lo, hi)
        })
        .collect();
    let mut order: Vec<usize> = (0..f.len()).collect();
    order.sort_by(|&a, &b| boxes[a].0[0].total_cmp(&boxes[b].0[0]));
    let mut pairs = BTreeSet::new();
    let mut und = Undecided::default();
    for (oi, &i) in order.iter().enumerate() {
        for &j in &order[oi + 1..] {
            if boxes[j].0[0] > boxes[i].1[0] {
                break;
            }
            let overlap =
                (1..3).all(|d| boxes[j].0[d] <= boxes[i].1[d] && boxes[i].0[d] <= boxes[j].1[d]);
            if !overlap || f[i].iter().any(|k| f[j].contains(k)) {
                continue;
            }
            let ti = f[i].map(|k| v[k as usize]);
            let tj = f[j].map(|k| v[k as usize]);
            if tri_tri(ti, tj, &mut und) {
                pairs.insert((i.min(j) as u32, i.max(j) as u32));
            }
        }
    }
    (pairs, und)
}

// ---------------------------------------------------------------------------
// Self-intersections

#[test]
fn a_single_icosphere_has_no_self_intersections() {
    let (v, f) = icosphere(3);
    assert_eq!(v.len(), 642);
    assert_eq!(self_intersections(&v, &f).unwrap(), vec![]);
    let (bp, und) = brute_force_pairs(&v, &f);
    assert!(bp.is_empty() && und.0 == 0);
}

fn check_overlapping(subdivisions: u32, expect_vertices: usize) -> usize {
    let (v, f) = two_spheres(subdivisions, SHIFT);
    assert_eq!(v.len(), 2 * expect_vertices);
    let t0 = Instant::now();
    let pairs = self_intersections(&v, &f).unwrap();
    let t_tetgen = t0.elapsed();
    let t0 = Instant::now();
    let (bp, und) = brute_force_pairs(&v, &f);
    let t_brute = t0.elapsed();
    eprintln!(
        "two {expect_vertices}-vertex icospheres, shift {SHIFT:?}: TetGen -d {} pairs in {:?}, brute force {} in {:?}, {} undecided",
        pairs.len(),
        t_tetgen,
        bp.len(),
        t_brute,
        und.0
    );
    assert_eq!(und.0, 0, "brute force met undecidable configurations");
    assert!(
        pairs.windows(2).all(|w| w[0] < w[1]),
        "pairs not sorted and distinct"
    );
    assert!(pairs.iter().all(|&(a, b)| a < b));
    let tg: BTreeSet<(u32, u32)> = pairs.iter().copied().collect();
    assert_eq!(tg, bp, "TetGen's pairs differ from the brute-force pairs");
    // Every pair joins the two spheres.
    let nf = f.len() as u32 / 2;
    assert!(pairs.iter().all(|&(a, b)| a < nf && b >= nf));
    pairs.len()
}

#[test]
fn overlapping_icospheres_642_match_brute_force() {
    let n = check_overlapping(3, 642);
    assert!(n > 0);
}

#[test]
fn overlapping_icospheres_10242_match_brute_force() {
    let n = check_overlapping(5, 10_242);
    assert!(n > 0);
}

// ---------------------------------------------------------------------------
// Tetrahedralization

#[test]
fn sphere_tetrahedralization_keeps_surface_and_volume() {
    check_sphere_tetrahedralization(3);
}

#[test]
fn large_sphere_tetrahedralization_keeps_surface_and_volume() {
    // About 1 MB through the pipe: the parent must read while the child writes.
    check_sphere_tetrahedralization(5);
}

fn check_sphere_tetrahedralization(subdivisions: u32) {
    let (v, f) = icosphere(subdivisions);
    let opts = TetOptions {
        quality_radius_edge: Some(1.2),
        ..TetOptions::default()
    };
    assert_eq!(opts.switches().unwrap(), "pq1.2Y");
    let t0 = Instant::now();
    let mesh = tetrahedralize(&v, &f, &opts).unwrap();
    let dt = t0.elapsed();
    // Surface vertices preserved, in order, bit for bit.
    assert!(mesh.vertices.len() >= v.len());
    assert_eq!(&mesh.vertices[..v.len()], &v[..]);
    // All tets positive in VTK order.
    let stats = quality_stats(&mesh.vertices, &mesh.tets);
    assert_eq!(stats.non_positive_volumes, 0, "{stats:?}");
    assert!(stats.signed_volume.min > 0.0);
    // Volume.
    let tet_volume: f64 = mesh
        .tets
        .iter()
        .map(|t| tet_quality(t.map(|k| mesh.vertices[k as usize])).signed_volume)
        .sum();
    let surf_volume = enclosed_volume(&v, &f);
    let rel = (tet_volume - surf_volume).abs() / surf_volume;
    assert!(
        rel < 1e-9,
        "tet volume {tet_volume} vs enclosed {surf_volume}: {rel:e}"
    );
    // The boundary of the tet mesh is exactly the input surface (-Y).
    let mut count: HashMap<[u32; 3], usize> = HashMap::new();
    for t in &mesh.tets {
        for face in [
            [t[0], t[1], t[2]],
            [t[0], t[1], t[3]],
            [t[0], t[2], t[3]],
            [t[1], t[2], t[3]],
        ] {
            let mut s = face;
            s.sort_unstable();
            *count.entry(s).or_default() += 1;
        }
    }
    assert!(count.values().all(|&c| c <= 2));
    let boundary: BTreeSet<[u32; 3]> = count
        .into_iter()
        .filter(|&(_, c)| c == 1)
        .map(|(k, _)| k)
        .collect();
    let input: BTreeSet<[u32; 3]> = f
        .iter()
        .map(|t| {
            let mut s = *t;
            s.sort_unstable();
            s
        })
        .collect();
    assert_eq!(boundary, input);
    // -q1.2 bounds the radius-edge ratio of the interior (TetGen may leave
    // a few boundary tets above it with -Y); report, check it is sane.
    eprintln!(
        "{}-vertex sphere -{}: {} vertices, {} tets in {dt:?}; stats {}",
        v.len(),
        opts.switches().unwrap(),
        mesh.vertices.len(),
        mesh.tets.len(),
        serde_json::to_string(&stats).unwrap()
    );
    assert!(stats.scaled_jacobian.min > 0.0);
}

#[test]
fn options_build_switches() {
    let o = TetOptions {
        quality_radius_edge: Some(1.414),
        min_dihedral_deg: Some(18.0),
        max_volume: Some(0.01),
        keep_surface: true,
        quiet: true,
    };
    assert_eq!(o.switches().unwrap(), "pq1.414/18a0.01YQ");
    let o = TetOptions {
        min_dihedral_deg: Some(10.0),
        keep_surface: false,
        ..TetOptions::default()
    };
    assert_eq!(o.switches().unwrap(), "pq2/10");
    let o = TetOptions {
        max_volume: Some(1e-7),
        ..TetOptions::default()
    };
    assert_eq!(o.switches().unwrap(), "pa0.0000001Y");
    let o = TetOptions {
        quality_radius_edge: Some(-1.0),
        ..TetOptions::default()
    };
    assert!(matches!(o.switches(), Err(Error::Invalid(_))));
}

#[test]
fn max_volume_refines_and_regions_come_back() {
    let (v, f) = icosphere(2);
    let coarse = tetrahedralize(&v, &f, &TetOptions::default()).unwrap();
    let opts = TetOptions {
        max_volume: Some(0.001),
        ..TetOptions::default()
    };
    let fine = tetrahedralize(&v, &f, &opts).unwrap();
    assert!(fine.tets.len() > coarse.tets.len());
    assert_eq!(&fine.vertices[..v.len()], &v[..]);
    let stats = quality_stats(&fine.vertices, &fine.tets);
    assert_eq!(stats.non_positive_volumes, 0);
    // With -Y, TetGen cannot split tets against the fixed (coarse) surface,
    // so tets touching it may stay above the bound; tets with all four
    // corners inside (Steiner points) must obey it.
    let bound = 0.001 * (1.0 + 1e-9);
    let n = v.len() as u32;
    let vol = |t: &[u32; 4]| tet_quality(t.map(|k| fine.vertices[k as usize])).signed_volume;
    let above = fine.tets.iter().filter(|t| vol(t) > bound).count();
    let inner: Vec<&[u32; 4]> = fine
        .tets
        .iter()
        .filter(|t| t.iter().all(|&k| k >= n))
        .collect();
    let inner_max = inner.iter().map(|t| vol(t)).fold(0.0, f64::max);
    eprintln!(
        "162-vertex sphere -pa0.001Y: {} tets (vs {} without -a), {above} above the bound, max volume {:.4}; {} all-interior tets, max volume {inner_max:.6}",
        fine.tets.len(),
        coarse.tets.len(),
        stats.signed_volume.max,
        inner.len()
    );
    // TetGen 1.5 rejects Steiner points that would encroach the fixed
    // surface, so even interior tets can exceed the bound a little (1.35x
    // here); -a is a target, not a guarantee, with -Y.
    assert!(
        !inner.is_empty() && inner_max <= 2.0 * bound,
        "interior tet volume {inner_max}"
    );
    assert!(
        above * 4 < fine.tets.len(),
        "{above} of {} above the bound",
        fine.tets.len()
    );
    assert!(stats.signed_volume.mean <= bound);
    let raw = run(&v, &f, "pAYQ").unwrap();
    let regions = raw.regions.expect("-A gives region attributes");
    assert_eq!(regions.len(), raw.tets.len());
}

// ---------------------------------------------------------------------------
// Crash isolation and errors

#[test]
fn self_intersecting_input_is_an_error_not_a_crash() {
    let (v, f) = two_spheres(3, SHIFT);
    let err = tetrahedralize(&v, &f, &TetOptions::default()).unwrap_err();
    let msg = err.to_string();
    eprintln!("self-intersecting input: {msg}");
    assert!(matches!(err, Error::Invalid(_)));
    assert!(
        msg.starts_with("tetgen crashed (signal") || msg.starts_with("tetgen failed: code"),
        "{msg}"
    );
    // This process is alive, and TetGen still works afterwards.
    let (s, sf) = icosphere(1);
    assert!(!tetrahedralize(&s, &sf, &TetOptions::default())
        .unwrap()
        .tets
        .is_empty());
}

#[test]
fn fifty_calls_in_a_row_each_answer() {
    // Forked children one after another: every call on a trivial input
    // gives its tetrahedron and every call on the crashing input an error,
    // with nothing left over between calls. The per-call cost is
    // `cargo bench --bench tetgen_fork`.
    let v: Vec<V> = vec![
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ];
    let f: Vec<[u32; 3]> = vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
    let opts = TetOptions::default();
    let (cv, cf) = two_spheres(1, SHIFT);
    for _ in 0..50 {
        let m = tetrahedralize(&v, &f, &opts).unwrap();
        assert_eq!(m.tets.len(), 1);
        assert!(tet_quality(m.tets[0].map(|k| m.vertices[k as usize])).signed_volume > 0.0);
        assert!(tetrahedralize(&cv, &cf, &opts).is_err());
    }
}

#[test]
fn bad_input_is_rejected_before_tetgen() {
    let (v, mut f) = icosphere(1);
    f[3][1] = v.len() as u32;
    for err in [
        self_intersections(&v, &f).unwrap_err(),
        tetrahedralize(&v, &f, &TetOptions::default()).unwrap_err(),
    ] {
        assert!(
            matches!(&err, Error::Invalid(m) if m.contains("triangle 3 refers to vertex 42")),
            "{err}"
        );
    }
    let (mut v, f) = icosphere(1);
    v[0][1] = f64::NAN;
    assert!(matches!(self_intersections(&v, &f), Err(Error::Invalid(_))));
    assert!(matches!(
        self_intersections(&v, &[]),
        Err(Error::Invalid(_))
    ));
    let (v, _) = icosphere(1);
    assert!(matches!(
        self_intersections(&v, &[[0, 0, 1]]),
        Err(Error::Invalid(_))
    ));
}

#[test]
fn duplicate_vertices_break_correspondence_and_are_reported() {
    // A duplicated, unused vertex: TetGen drops it, so the output no longer
    // lines up with the input beyond it; tetrahedralize must say so rather
    // than hand back shifted vertices.
    let (mut v, f) = icosphere(1);
    v.insert(0, v[5]);
    let f: Vec<[u32; 3]> = f.iter().map(|t| t.map(|k| k + 1)).collect();
    // TetGen 1.5.0 merges the duplicate: 42 output vertices for 43.
    let err = tetrahedralize(&v, &f, &TetOptions::default()).unwrap_err();
    assert!(
        matches!(&err, Error::Invalid(m) if m.contains("42 output vertices for 43 input vertices")),
        "{err}"
    );
}

// ---------------------------------------------------------------------------
// Quality

#[test]
fn regular_tet_quality() {
    let s = 1.0 / 2f64.sqrt();
    // VTK order: (p1 - p0) x (p2 - p0) points towards p3.
    let p = [
        [1.0, 1.0, 1.0],
        [1.0, -1.0, -1.0],
        [-1.0, 1.0, -1.0],
        [-1.0, -1.0, 1.0],
    ];
    let mut p = p.map(|q| q.map(|c| c * s));
    let q0 = tet_quality(p);
    if q0.signed_volume < 0.0 {
        p.swap(1, 2);
    }
    let q = tet_quality(p);
    let edge: f64 = 2.0; // |p0 - p1| = 2 sqrt(2) * s
    assert!(
        (q.signed_volume - edge.powi(3) / (6.0 * 2f64.sqrt())).abs() < 1e-12,
        "{q:?}"
    );
    assert!((q.scaled_jacobian - 1.0).abs() < 1e-12, "{q:?}");
    assert!(
        (q.radius_edge_ratio - 6f64.sqrt() / 4.0).abs() < 1e-12,
        "{q:?}"
    );
    assert!((q.radius_edge_ratio - 0.612).abs() < 1e-3);
    assert!(
        (q.min_dihedral_deg - (1.0f64 / 3.0).acos().to_degrees()).abs() < 1e-9,
        "{q:?}"
    );
    assert!((q.min_dihedral_deg - 70.53).abs() < 0.01);
    // Inverted: negative volume and Jacobian.
    let mut r = p;
    r.swap(0, 1);
    let qi = tet_quality(r);
    assert!(qi.signed_volume < 0.0 && (qi.scaled_jacobian + 1.0).abs() < 1e-12);
}

#[test]
fn sliver_scores_near_zero() {
    // Four corners of a square, alternately lifted by h: radius-edge stays
    // near 0.707 (so -q alone would accept it), the rest goes to 0.
    let h = 1e-3;
    let mut p = [[0.0, 0.0, h], [1.0, 0.0, -h], [1.0, 1.0, h], [0.0, 1.0, -h]];
    if tet_quality(p).signed_volume < 0.0 {
        p.swap(1, 3);
    }
    let q = tet_quality(p);
    assert!(q.signed_volume > 0.0);
    assert!(q.scaled_jacobian < 0.01, "{q:?}");
    assert!(q.min_dihedral_deg < 1.0, "{q:?}");
    assert!(
        (q.radius_edge_ratio - std::f64::consts::FRAC_1_SQRT_2).abs() < 0.01,
        "{q:?}"
    );
    // Flat: zero volume, zero Jacobian, infinite radius-edge.
    let flat = tet_quality([
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [1.0, 1.0, 0.0],
    ]);
    assert_eq!(flat.signed_volume, 0.0);
    assert_eq!(flat.scaled_jacobian, 0.0);
    assert!(flat.radius_edge_ratio.is_infinite());
    let stats = quality_stats(&p, &[[0, 1, 2, 3]]);
    assert_eq!(stats.tets, 1);
    assert_eq!(stats.non_positive_volumes, 0);
    let empty = quality_stats(&p, &[]);
    let json = serde_json::to_value(&empty).unwrap();
    assert!(json["scaled_jacobian"]["min"].is_null());
}

#[test]
fn flagged_face_markers_are_the_faces_of_the_pairs() {
    // With -d and each triangle its own facet (marker i + 1), TetGen's output
    // faces are the flagged triangles.
    let (v, f) = two_spheres(3, SHIFT);
    let r = run(&v, &f, "pd").unwrap();
    let in_pairs: BTreeSet<u32> = r
        .intersecting_pairs
        .iter()
        .flat_map(|&(a, b)| [a, b])
        .collect();
    let flagged: BTreeSet<u32> = r.face_markers.iter().map(|&m| (m - 1) as u32).collect();
    assert_eq!(flagged.len(), r.face_markers.len());
    assert_eq!(flagged, in_pairs);
}
