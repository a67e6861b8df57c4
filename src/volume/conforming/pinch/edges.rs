//! Edge pinches, repaired with the fewest cell changes: around an edge
//! where a structure's cells come in several runs, either the gaps between
//! the runs join the structure or its smaller runs join their neighbour,
//! whichever changes fewer cells (a few cells around one edge).

use std::collections::BTreeMap;

use crate::mesh::TetMesh;

/// The cells around each edge, in ring order, and whether the ring closes
/// (an interior edge) or is an open fan (an edge on the mesh's boundary).
pub(super) fn edge_rings(volume: &TetMesh) -> Vec<(Vec<u32>, bool)> {
    const EDGES: [[usize; 2]; 6] = [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]];
    let mut all: Vec<([u32; 2], u32)> = Vec::with_capacity(6 * volume.tets.len());
    for (c, t) in volume.tets.iter().enumerate() {
        for [i, j] in EDGES {
            all.push(([t[i].min(t[j]), t[i].max(t[j])], c as u32));
        }
    }
    all.sort_unstable();
    let mut rings = Vec::new();
    let mut i = 0;
    while i < all.len() {
        let n = all[i..].iter().take_while(|x| x.0 == all[i].0).count();
        let cells: Vec<u32> = all[i..i + n].iter().map(|x| x.1).collect();
        // Only edges where some label's cells could be split.
        let first = volume.regions[cells[0] as usize];
        if n >= 3 && cells.iter().any(|&c| volume.regions[c as usize] != first) {
            rings.push(order_ring(volume, all[i].0, &cells));
        }
        i += n;
    }
    rings
}

/// The cells around edge `e` in order: neighbours share a face holding `e`.
fn order_ring(volume: &TetMesh, e: [u32; 2], cells: &[u32]) -> (Vec<u32>, bool) {
    let others = |c: u32| {
        let t = volume.tets[c as usize];
        let mut o = t.iter().copied().filter(|&v| v != e[0] && v != e[1]);
        [o.next().expect("a tet"), o.next().expect("a tet")]
    };
    let mut by_vertex: BTreeMap<u32, Vec<u32>> = BTreeMap::new();
    for &c in cells {
        for v in others(c) {
            by_vertex.entry(v).or_default().push(c);
        }
    }
    // An open fan starts at a cell with a face on the boundary.
    let start = cells
        .iter()
        .copied()
        .find(|&c| others(c).iter().any(|v| by_vertex[v].len() == 1));
    let closed = start.is_none();
    let mut ring = vec![start.unwrap_or(cells[0])];
    let mut prev_vertex = others(ring[0])
        .into_iter()
        .find(|v| by_vertex[v].len() == 1)
        .unwrap_or(others(ring[0])[0]);
    while ring.len() < cells.len() {
        let c = *ring.last().expect("started");
        let [a, b] = others(c);
        let next_vertex = if a == prev_vertex { b } else { a };
        let Some(&n) = by_vertex[&next_vertex].iter().find(|&&d| d != c) else {
            break; // not a manifold ring of cells; left to the vertex pass
        };
        ring.push(n);
        prev_vertex = next_vertex;
    }
    (ring, closed)
}

/// Runs of equal labels around a ring: (label, first index, length), the
/// last run merged into the first when a closed ring wraps.
fn runs(labels: &[u8], closed: bool) -> Vec<(u8, usize, usize)> {
    let mut out: Vec<(u8, usize, usize)> = Vec::new();
    for (i, &l) in labels.iter().enumerate() {
        match out.last_mut() {
            Some(r) if r.0 == l => r.2 += 1,
            _ => out.push((l, i, 1)),
        }
    }
    if closed && out.len() > 1 && out[0].0 == out[out.len() - 1].0 {
        let last = out.pop().expect("two runs");
        out[0].1 = last.1;
        out[0].2 += last.2;
    }
    out
}

/// The changes that undo the pinches around one ring, or none.
pub(super) fn ring_changes(
    volume: &TetMesh,
    ring: &[u32],
    closed: bool,
    touched: &[u8],
) -> Vec<(u32, u8)> {
    let labels: Vec<u8> = ring.iter().map(|&c| volume.regions[c as usize]).collect();
    let rs = runs(&labels, closed);
    let n = ring.len();
    let at = |i: usize| ring[i % n];
    for &(s, _, _) in &rs {
        let mine: Vec<&(u8, usize, usize)> = rs.iter().filter(|r| r.0 == s).collect();
        if mine.len() < 2 {
            continue;
        }
        // Gaps: the cells between consecutive runs of `s` (inner ones only
        // for an open fan).
        let mut gaps: Vec<Vec<u32>> = Vec::new();
        for w in 0..mine.len() {
            let end = mine[w].1 + mine[w].2;
            let next = if w + 1 < mine.len() {
                mine[w + 1].1
            } else if closed {
                mine[0].1 + n
            } else {
                break;
            };
            gaps.push((end..next).map(at).collect());
        }
        let largest_gap = gaps.iter().map(Vec::len).max().unwrap_or(0);
        let mut fill: Vec<u32> = Vec::new();
        let mut kept_largest = !closed;
        for g in &gaps {
            if !kept_largest && g.len() == largest_gap {
                kept_largest = true; // one gap stays open on a closed ring
                continue;
            }
            fill.extend(g);
        }
        let largest_run = mine.iter().map(|r| r.2).max().expect("two runs");
        let carve: Vec<(u32, u8)> = carve_runs(&mine, largest_run, &labels, closed, &at);
        let fill_ok = fill.iter().all(|&c| touched[c as usize] == 0);
        if fill_ok && !fill.is_empty() && fill.len() <= carve.len() {
            return fill.into_iter().map(|c| (c, s)).collect();
        }
        return carve;
    }
    Vec::new()
}

/// The runs of one label except its largest, each to the label of a cell
/// beside it on the ring (out of the mesh where only background is beside
/// it, at an open fan's end).
fn carve_runs(
    mine: &[&(u8, usize, usize)],
    largest: usize,
    labels: &[u8],
    closed: bool,
    at: &dyn Fn(usize) -> u32,
) -> Vec<(u32, u8)> {
    let n = labels.len();
    let beside = |i: isize| {
        if !closed && (i < 0 || i >= n as isize) {
            None
        } else {
            Some(labels[i.rem_euclid(n as isize) as usize])
        }
    };
    let mut out = Vec::new();
    let mut kept = false;
    for r in mine {
        if !kept && r.2 == largest {
            kept = true;
            continue;
        }
        let (after, before) = (beside((r.1 + r.2) as isize), beside(r.1 as isize - 1));
        let target = after
            .filter(|&l| l != r.0)
            .or(before.filter(|&l| l != r.0))
            .unwrap_or(super::REMOVED);
        out.extend((r.1..r.1 + r.2).map(|i| (at(i), target)));
    }
    out
}
