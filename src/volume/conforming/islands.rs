//! Floating islands: the blurred labelling can cut a thin neck of a
//! structure, leaving a piece of it that touches nothing but background
//! (the map itself kept one 6-connected component per structure). Such a
//! piece is no anatomy, and in a flow solver a piece of fluid with no
//! boundary condition, so it is dropped.

use std::collections::HashMap;

use serde::Serialize;

use crate::mesh::{face_neighbours, TetMesh, UnionFind, NO_CELL};

/// What [`drop_floating_islands`] removed.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Islands {
    /// Pieces and cells dropped.
    pub pieces: usize,
    pub cells: usize,
    /// Their volume (mL) per label (index = label).
    pub ml: [f64; 8],
}

/// Drops every piece of a structure (cells of one label joined through
/// shared faces) other than its largest that shares no face with another
/// structure, and the vertices only they used.
pub fn drop_floating_islands(volume: &mut TetMesh) -> Islands {
    let n = volume.tets.len();
    let mut sets = UnionFind::new(n);
    let mut touches_other = vec![false; n];
    for (c, across) in face_neighbours(&volume.tets).iter().enumerate() {
        for &o in across.iter().filter(|&&o| o != NO_CELL) {
            if volume.regions[o as usize] == volume.regions[c] {
                sets.union(c, o as usize);
            } else {
                touches_other[c] = true;
            }
        }
    }
    // Per piece (by its root): its cells, whether any touches another
    // structure, and its first cell (which breaks ties of size).
    let root: Vec<usize> = (0..n).map(|c| sets.find(c)).collect();
    let mut pieces: HashMap<usize, (usize, bool, usize)> = HashMap::new();
    for (c, &touches) in touches_other.iter().enumerate() {
        let p = pieces.entry(root[c]).or_insert((0, false, c));
        p.0 += 1;
        p.1 |= touches;
    }
    // Each label's largest piece (the earliest first cell among equals).
    let mut largest: HashMap<u8, (usize, std::cmp::Reverse<usize>, usize)> = HashMap::new();
    for (&r, &(size, _, first)) in &pieces {
        let candidate = (size, std::cmp::Reverse(first), r);
        let best = largest.entry(volume.regions[r]).or_insert(candidate);
        if candidate > *best {
            *best = candidate;
        }
    }
    let dropped = |r: usize| !pieces[&r].1 && largest[&volume.regions[r]].2 != r;
    let mut islands = Islands {
        pieces: pieces.keys().filter(|&&r| dropped(r)).count(),
        ..Islands::default()
    };
    let volumes = volume.signed_volumes();
    let keep: Vec<bool> = root.iter().map(|&r| !dropped(r)).collect();
    for c in (0..n).filter(|&c| !keep[c]) {
        islands.cells += 1;
        islands.ml[volume.regions[c] as usize] += volumes[c].abs() / 1000.0;
    }
    if islands.cells > 0 {
        let mut tets: Vec<[u32; 4]> = (0..n)
            .filter(|&c| keep[c])
            .map(|c| volume.tets[c])
            .collect();
        volume.regions = (0..n)
            .filter(|&c| keep[c])
            .map(|c| volume.regions[c])
            .collect();
        volume.vertices = super::compact_vertices(&volume.vertices, &mut tets);
        volume.tets = tets;
    }
    islands
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Label 1 in three pieces: two cells sharing a face (its largest), one
    /// cell alone, and one cell against a cell of label 2. Only the lone
    /// one goes.
    #[test]
    fn only_floating_smaller_pieces_are_dropped() {
        let tet = |o: f64| {
            [
                [o, 0.0, 0.0],
                [o + 1.0, 0.0, 0.0],
                [o, 1.0, 0.0],
                [o, 0.0, 1.0],
            ]
        };
        let mut vertices: Vec<[f64; 3]> = tet(0.0).to_vec();
        vertices.push([1.0, 1.0, 1.0]);
        vertices.extend(tet(10.0));
        vertices.extend(tet(20.0));
        vertices.push([21.0, 1.0, 1.0]);
        let mut m = TetMesh {
            vertices,
            tets: vec![
                [0, 1, 2, 3],
                [1, 2, 3, 4],
                [5, 6, 7, 8],
                [9, 10, 11, 12],
                [10, 11, 12, 13],
            ],
            regions: vec![1, 1, 1, 1, 2],
        };
        let islands = drop_floating_islands(&mut m);
        assert_eq!((islands.pieces, islands.cells), (1, 1), "{islands:?}");
        assert_eq!(m.tets.len(), 4);
        assert_eq!(m.regions, [1, 1, 1, 2]);
        assert_eq!(m.vertices.len(), 10);
        assert!((islands.ml[1] - 1.0 / 6.0 / 1000.0).abs() < 1e-12);
        assert_eq!(drop_floating_islands(&mut m), Islands::default());
    }
}
