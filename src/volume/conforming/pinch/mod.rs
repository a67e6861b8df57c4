//! Pinches: places where a structure's cells meet themselves only along an
//! edge or at a vertex. Mesh_3 allows them (its domain is a partition of
//! space, not a set of manifolds), but the structure's closed surface is
//! then not a 2-manifold there, which remeshers, fibre rules and surface
//! solvers reject.
//!
//! Each round first undoes the edge pinches with the fewest cell changes
//! ([`edges`]: around an edge where a structure's cells come in several
//! runs, the gaps join it or its smaller runs join their neighbour). Where
//! no edge is pinched, the vertices are checked.
//!
//! A structure is manifold at a vertex when the faces opposite the vertex
//! in its cells there (its part of the vertex's link) form one disk, or the
//! whole link sphere when the vertex is inside it. Where that fails, the
//! pinched structure first takes the other cells of the vertex's star (a
//! pinch is nearly always a wall thinner than a cell, such as the model's
//! myocardium, and thickening it there converges where thinning does not).
//! Where the star holds no other label, or after a few rounds, its cells
//! outside their largest link component go to the label beside them, or out
//! of the mesh when only background is beside them. The changes are a few
//! cells per pinch, within one vertex star; repeated until no pinch is left
//! or a round limit is reached.

use std::collections::BTreeMap;

use crate::mesh::TetMesh;

mod edges;

/// What [`repair_pinches`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct PinchRepair {
    /// Cells given another structure's label.
    pub relabelled: usize,
    /// Cells removed (their only neighbours were background).
    pub removed: usize,
    /// (vertex, structure) pinches still present after the last round.
    pub left: usize,
}

/// Rounds of the vertex pass filling, then as many carving.
const ROUNDS: usize = 8;
const REMOVED: u8 = u8::MAX;
/// The most times one cell may change.
const MAX_CHANGES: u8 = 3;

/// Relabels or removes cells until every structure is manifold at every
/// vertex (module docs). Vertices no cell uses any more are dropped.
/// Deterministic: vertices and cells are visited in index order.
pub fn repair_pinches(volume: &mut TetMesh) -> PinchRepair {
    let mut repair = PinchRepair::default();
    // How often each cell has changed. Cells changed once are not filled
    // again (a fill that spreads from star to star would move a whole
    // wall), and no cell changes more than twice (two pinches that undo
    // each other's repair would otherwise alternate).
    let mut touched = vec![0u8; volume.tets.len()];
    for round in 0..2 * ROUNDS {
        let mut changes = edge_changes(volume, &touched);
        if changes.is_empty() {
            changes = pinch_changes(volume, &touched, round < ROUNDS);
        }
        changes.retain(|&t, _| touched[t] < MAX_CHANGES);
        if changes.is_empty() {
            break;
        }
        for (t, label) in changes {
            if label == REMOVED {
                repair.removed += 1;
            } else {
                repair.relabelled += 1;
            }
            volume.regions[t] = label;
            touched[t] += 1;
        }
        drop_removed(volume, &mut touched);
    }
    repair.left = pinches(volume).len();
    repair
}

/// The cells around each vertex (compressed rows).
fn vertex_stars(volume: &TetMesh) -> (Vec<usize>, Vec<u32>) {
    let n = volume.vertices.len();
    let mut start = vec![0usize; n + 1];
    for t in &volume.tets {
        for &v in t {
            start[v as usize + 1] += 1;
        }
    }
    for i in 0..n {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut cells = vec![0u32; start[n]];
    for (c, t) in volume.tets.iter().enumerate() {
        for &v in t {
            cells[fill[v as usize]] = c as u32;
            fill[v as usize] += 1;
        }
    }
    (start, cells)
}

/// One label's part of a vertex's link: its cells in the star, the
/// component of each (through faces holding the vertex), and whether it
/// is one disk (or the whole sphere when every cell of the star is `l`).
struct LinkPart {
    cells: Vec<u32>,
    component: Vec<usize>,
    manifold: bool,
}

/// The three vertices of tet `t` other than `v`.
fn opposite(t: [u32; 4], v: u32) -> [u32; 3] {
    let mut o = [0u32; 3];
    let mut k = 0;
    for w in t {
        if w != v && k < 3 {
            o[k] = w;
            k += 1;
        }
    }
    o
}

fn link_part(volume: &TetMesh, v: u32, star: &[u32], l: u8) -> LinkPart {
    let cells: Vec<u32> = star
        .iter()
        .copied()
        .filter(|&c| volume.regions[c as usize] == l)
        .collect();
    let tris: Vec<[u32; 3]> = cells
        .iter()
        .map(|&c| opposite(volume.tets[c as usize], v))
        .collect();
    let edges_of = |t: &[u32; 3]| {
        [(t[0], t[1]), (t[1], t[2]), (t[0], t[2])].map(|(a, b)| (a.min(b), a.max(b)))
    };
    let mut verts: Vec<u32> = tris.iter().flatten().copied().collect();
    verts.sort_unstable();
    verts.dedup();
    let mut parent: Vec<usize> = (0..tris.len()).collect();
    let mut by_edge: BTreeMap<(u32, u32), usize> = BTreeMap::new();
    for (i, t) in tris.iter().enumerate() {
        for e in edges_of(t) {
            match by_edge.get(&e) {
                Some(&j) => {
                    let (ri, rj) = (root(&mut parent, i), root(&mut parent, j));
                    parent[ri.max(rj)] = ri.min(rj);
                }
                None => {
                    by_edge.insert(e, i);
                }
            }
        }
    }
    let component: Vec<usize> = (0..tris.len()).map(|i| root(&mut parent, i)).collect();
    let one = component.iter().all(|&c| c == 0);
    let euler = verts.len() as i64 - by_edge.len() as i64 + tris.len() as i64;
    let whole = cells.len() == star.len();
    LinkPart {
        cells,
        component,
        manifold: one && (euler == 1 || (euler == 2 && whole)),
    }
}

fn root(p: &mut [usize], mut i: usize) -> usize {
    while p[i] != i {
        p[i] = p[p[i]];
        i = p[i];
    }
    i
}

/// Every (vertex, label) where that label's cells are not manifold.
pub fn pinches(volume: &TetMesh) -> Vec<(u32, u8)> {
    let (start, cells) = vertex_stars(volume);
    let mut out = Vec::new();
    for v in 0..volume.vertices.len() {
        let star = &cells[start[v]..start[v + 1]];
        let mut labels: Vec<u8> = star.iter().map(|&c| volume.regions[c as usize]).collect();
        labels.sort_unstable();
        labels.dedup();
        for l in labels {
            if !link_part(volume, v as u32, star, l).manifold {
                out.push((v as u32, l));
            }
        }
    }
    out
}

/// The changes of one round of the edge pass (first ring wins a cell).
fn edge_changes(volume: &TetMesh, touched: &[u8]) -> BTreeMap<usize, u8> {
    let mut changes = BTreeMap::new();
    for (ring, closed) in edges::edge_rings(volume) {
        for (c, l) in edges::ring_changes(volume, &ring, closed, touched) {
            changes.entry(c as usize).or_insert(l);
        }
    }
    changes
}

/// The cell relabellings of one round (module docs): filling (`fill`,
/// where the star's other cells are untouched and no more than the pinched
/// structure's) or carving. A cell is changed once per round (first pinch
/// wins).
fn pinch_changes(volume: &TetMesh, touched: &[u8], fill: bool) -> BTreeMap<usize, u8> {
    let (start, cells) = vertex_stars(volume);
    let mut changes = BTreeMap::new();
    for (v, l) in pinches(volume) {
        let star = &cells[start[v as usize]..start[v as usize + 1]];
        let others: Vec<u32> = star
            .iter()
            .copied()
            .filter(|&c| volume.regions[c as usize] != l)
            .collect();
        let fillable = !others.is_empty()
            && 2 * others.len() <= star.len()
            && others.iter().all(|&c| touched[c as usize] == 0);
        if fill && fillable {
            for c in others {
                changes.entry(c as usize).or_insert(l);
            }
            continue;
        }
        let part = link_part(volume, v, star, l);
        let mut size: BTreeMap<usize, usize> = BTreeMap::new();
        for &c in &part.component {
            *size.entry(c).or_default() += 1;
        }
        // Largest component; ties go to the one with the lowest root.
        let keep = if size.len() > 1 {
            size.iter()
                .max_by_key(|(&c, &n)| (n, std::cmp::Reverse(c)))
                .map(|(&c, _)| c)
        } else {
            None
        };
        let moved: Vec<u32> = part
            .cells
            .iter()
            .zip(&part.component)
            .filter(|(_, &c)| Some(c) != keep)
            .map(|(&t, _)| t)
            .collect();
        let target = neighbour_label(volume, v, star, &moved, l);
        for t in moved {
            changes.entry(t as usize).or_insert(target);
        }
    }
    changes
}

/// The label most cells of the star that share a face (holding `v`) with
/// one of `group` carry, other than `l`; ties to the lower label.
fn neighbour_label(volume: &TetMesh, v: u32, star: &[u32], group: &[u32], l: u8) -> u8 {
    let faces = |c: u32| {
        let t = opposite(volume.tets[c as usize], v);
        [[t[0], t[1]], [t[1], t[2]], [t[0], t[2]]].map(|mut e| {
            e.sort_unstable();
            e
        })
    };
    let mine: Vec<[u32; 2]> = group.iter().flat_map(|&c| faces(c)).collect();
    let mut count = [0usize; 256];
    for &c in star {
        let r = volume.regions[c as usize];
        if r != l && faces(c).iter().any(|e| mine.contains(e)) {
            count[r as usize] += 1;
        }
    }
    (0..REMOVED)
        .filter(|&k| count[k as usize] > 0)
        .max_by_key(|&k| (count[k as usize], std::cmp::Reverse(k)))
        .unwrap_or(REMOVED)
}

/// Drops removed cells (and their `touched` flags) and the vertices no
/// cell uses (order kept).
fn drop_removed(volume: &mut TetMesh, touched: &mut Vec<u8>) {
    if !volume.regions.contains(&REMOVED) {
        return;
    }
    let keep: Vec<bool> = volume.regions.iter().map(|&r| r != REMOVED).collect();
    let mut it = keep.iter();
    volume
        .tets
        .retain(|_| *it.next().expect("one flag per cell"));
    let mut it = keep.iter();
    touched.retain(|_| *it.next().expect("one flag per cell"));
    volume.regions.retain(|&r| r != REMOVED);
    volume.vertices = super::compact_vertices(&volume.vertices, &mut volume.tets);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two tets of label 1 that share only vertex 0.
    fn bowtie() -> TetMesh {
        // Vertex 0 is shared by the two label-1 tets only through itself.
        let vertices = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [-1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 0.0, -1.0],
        ];
        TetMesh {
            vertices,
            tets: vec![[0, 1, 2, 3], [0, 4, 5, 6]],
            regions: vec![1, 1],
        }
    }

    #[test]
    fn a_vertex_pinch_is_found_and_removed() {
        let mut m = bowtie();
        assert_eq!(pinches(&m), vec![(0, 1)]);
        let r = repair_pinches(&mut m);
        assert_eq!(r.left, 0);
        // The second cell (a tie; the first is kept) has no other label
        // beside it: it leaves the mesh, and its three own vertices too.
        assert_eq!(
            r,
            PinchRepair {
                relabelled: 0,
                removed: 1,
                left: 0
            }
        );
        assert_eq!((m.tets.len(), m.vertices.len()), (1, 4));
    }

    #[test]
    fn a_vertex_pinch_takes_the_neighbouring_cell_first() {
        let mut m = bowtie();
        // A label-2 cell sharing the face (0, 1, 2) with the first tet.
        m.vertices.push([0.5, 0.5, -1.0]);
        m.tets.push([0, 2, 1, 7]);
        m.regions.push(2);
        assert_eq!(pinches(&m), vec![(0, 1)]);
        let r = repair_pinches(&mut m);
        assert_eq!(r.left, 0);
        // Label 1 takes the label-2 cell first (filling); the cell that
        // still touches the rest only at the vertex then goes.
        assert_eq!(
            r,
            PinchRepair {
                relabelled: 1,
                removed: 1,
                left: 0
            }
        );
        assert_eq!(m.regions, vec![1, 1]);
        assert!(pinches(&m).is_empty());
    }

    #[test]
    fn an_edge_pinch_is_undone_with_one_cell() {
        // Four cells around the edge 0-1, labels alternating 1, 2, 1, 2.
        let mut m = TetMesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [0.0, 0.0, 1.0],
                [1.0, 0.0, 0.5],
                [0.0, 1.0, 0.5],
                [-1.0, 0.0, 0.5],
                [0.0, -1.0, 0.5],
            ],
            tets: vec![[0, 1, 2, 3], [0, 1, 3, 4], [0, 1, 4, 5], [0, 1, 5, 2]],
            regions: vec![1, 2, 1, 2],
        };
        assert!(!pinches(&m).is_empty());
        let r = repair_pinches(&mut m);
        assert_eq!(
            r,
            PinchRepair {
                relabelled: 1,
                removed: 0,
                left: 0
            }
        );
        assert_eq!(m.regions, vec![1, 2, 1, 1]);
    }

    #[test]
    fn a_single_tet_and_a_face_pair_are_manifold() {
        let mut m = bowtie();
        m.tets.truncate(1);
        m.regions.truncate(1);
        assert!(pinches(&m).is_empty());
        m.vertices.push([1.0, 1.0, 1.0]);
        m.tets.push([1, 2, 3, 7]);
        m.regions.push(1);
        assert!(pinches(&m).is_empty(), "two cells sharing a face");
    }
}
