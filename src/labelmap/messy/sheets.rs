//! Spurious contact sheets: one structure's label spread as a one-voxel
//! layer over a neighbour's surface, reached through a one-voxel neck
//! across the background gap between them. A segmentation that bleeds
//! across a thin wall does this: the two structures then share tens of
//! mm^2 of voxel faces (the real map's 15 mm^2 of RV-Ao contact beside 650
//! of LV-Ao is such a sheet) without any opening between them.

use std::collections::VecDeque;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{surface, trace_gap, Grid, FACES};
use crate::labelmap::LabelMap;

/// Radius (voxels) of a sheet around the neck's end.
const SHEET_RADIUS: f64 = 6.0;

/// Up to `count` sheets of label `a` on structure `b` (internal labels),
/// where the two come within a few background voxels (a gap of at least 2,
/// so the sheet keeps background behind it). Only background is painted.
pub fn add_contact_sheets(
    map: &LabelMap,
    a: u8,
    b: u8,
    count: usize,
    rng: &mut ChaCha8Rng,
) -> LabelMap {
    let g = Grid::of(map);
    let mut out = map.clone();
    let starts: Vec<usize> = surface(map, g)
        .into_iter()
        .filter(|&v| map.data[v] == a)
        .collect();
    let mut made = 0;
    for _ in 0..starts.len().min(200_000) {
        if made == count || starts.is_empty() {
            break;
        }
        let p = starts[rng.gen_range(0..starts.len())];
        let Some(gap) = trace_gap(&out, g, p, rng) else {
            continue;
        };
        if gap.to != b || gap.len < 2 {
            continue;
        }
        let neck = &gap.voxels[..gap.len];
        for &v in neck {
            out.data[v] = a;
        }
        spread_sheet(&mut out, g, neck[gap.len - 1], a, b);
        made += 1;
    }
    out
}

/// Paints `a` on the background voxels face-adjacent to `b` and to no third
/// label, face-connected to `end` and within [`SHEET_RADIUS`] of it.
fn spread_sheet(out: &mut LabelMap, g: Grid, end: usize, a: u8, b: u8) {
    let e = g.coords(end);
    let near = |c: [usize; 3]| {
        let d2: f64 = (0..3).map(|ax| (c[ax] as f64 - e[ax] as f64).powi(2)).sum();
        d2 <= SHEET_RADIUS * SHEET_RADIUS
    };
    let mut queue = VecDeque::from([end]);
    let mut seen = std::collections::HashSet::from([end]);
    while let Some(v) = queue.pop_front() {
        for d in FACES {
            let Some(q) = g.neighbour(v, d) else { continue };
            if seen.contains(&q) || out.data[q] != 0 || !near(g.coords(q)) {
                continue;
            }
            seen.insert(q);
            let labels: Vec<u8> = g.faces(q).map(|r| out.data[r]).collect();
            let on_b = labels.contains(&b);
            let clean = labels.iter().all(|&l| l == 0 || l == a || l == b);
            if on_b && clean {
                out.data[q] = a;
                queue.push_back(q);
            }
        }
    }
}
