//! The fluid cut open along its closed contacts ([`super::Passages`]):
//! each node on a closed facet gets one copy per side. Around such a node
//! the fluid cells are grouped by face adjacency that does not cross a
//! closed facet, and each group beyond the first gets its own copy, so a
//! crack that ends inside the fluid closes by itself at its tip (one group
//! there) and a contact that runs to the wall separates its two pools.

use std::collections::{HashMap, HashSet};

use crate::mesh::{face_neighbours, face_opposite, UnionFind, NO_CELL};

/// How far (mm) each extra copy of a split node sits from the original,
/// towards its own cells. svMultiPhysics refuses coincident nodes within
/// one mesh (its loader hashes coordinates to 16 digits), so the two sides
/// of a closed contact cannot share positions; a nanometre changes no
/// cell's volume by more than about 1e-5 of itself.
pub const SPLIT_OFFSET_MM: f64 = 1e-6;

/// Splits the nodes of `tets` on the `closed` faces (sorted node triples):
/// appends the copies to `vertices` and `nodes` (each copy keeps its
/// original's entry of `nodes`) and renumbers the cells of each extra
/// group. Returns the number of copies made.
pub(super) fn split_along(
    vertices: &mut Vec<[f64; 3]>,
    nodes: &mut Vec<u32>,
    tets: &mut [[u32; 4]],
    closed: &HashSet<[u32; 3]>,
) -> usize {
    if closed.is_empty() {
        return 0;
    }
    let across = face_neighbours(tets);
    let mut crack: Vec<u32> = closed.iter().flatten().copied().collect();
    crack.sort_unstable();
    crack.dedup();
    let mut incident: HashMap<u32, Vec<u32>> = crack.iter().map(|&n| (n, Vec::new())).collect();
    for (c, tet) in tets.iter().enumerate() {
        for n in tet {
            if let Some(cells) = incident.get_mut(n) {
                cells.push(c as u32);
            }
        }
    }
    // Groups are found on the original numbering, then applied.
    let mut moves: Vec<(u32, Vec<u32>)> = Vec::new();
    for &n in &crack {
        let groups = side_groups(n, &incident[&n], tets, &across, closed);
        moves.extend(groups.into_iter().skip(1).map(|g| (n, g)));
    }
    for (n, group) in &moves {
        let copy = vertices.len() as u32;
        vertices.push(offset_towards(vertices, tets, *n, group));
        nodes.push(nodes[*n as usize]);
        for &c in group {
            for i in tets[c as usize].iter_mut().filter(|i| **i == *n) {
                *i = copy;
            }
        }
    }
    moves.len()
}

/// Gives each piece of `tets` (cells joined through shared faces) its own
/// copy of every node it shares with another piece only at an edge or a
/// corner (two pools whose closed contact ends in a line, a pool touching
/// another at a point). A solver's nodal unknowns there would join regions
/// that no face joins: on the second patient's map, 7 such nodes carried a
/// third of the inflow from the left heart to the right in a P1 Stokes
/// solve. The first piece to use a node (by cell order) keeps it. Returns
/// the number of copies made.
pub(super) fn split_pieces_apart(
    vertices: &mut Vec<[f64; 3]>,
    nodes: &mut Vec<u32>,
    tets: &mut [[u32; 4]],
) -> usize {
    let piece = crate::mesh::face_components(tets);
    let mut keeper = vec![usize::MAX; vertices.len()];
    let mut moves: std::collections::BTreeMap<(u32, usize), Vec<u32>> = Default::default();
    for (c, tet) in tets.iter().enumerate() {
        for &n in tet {
            let k = &mut keeper[n as usize];
            if *k == usize::MAX {
                *k = piece[c];
            } else if *k != piece[c] {
                moves.entry((n, piece[c])).or_default().push(c as u32);
            }
        }
    }
    for ((n, _), group) in &moves {
        let copy = vertices.len() as u32;
        vertices.push(offset_towards(vertices, tets, *n, group));
        nodes.push(nodes[*n as usize]);
        for &c in group {
            for i in tets[c as usize].iter_mut().filter(|i| **i == *n) {
                *i = copy;
            }
        }
    }
    moves.len()
}

/// The cells around node `n` (`cells`, ascending) grouped by shared faces
/// through `n` that are not closed; groups ordered by their first cell.
fn side_groups(
    n: u32,
    cells: &[u32],
    tets: &[[u32; 4]],
    across: &[[u32; 4]],
    closed: &HashSet<[u32; 3]>,
) -> Vec<Vec<u32>> {
    let index: HashMap<u32, usize> = cells.iter().enumerate().map(|(i, &c)| (c, i)).collect();
    let mut sets = UnionFind::new(cells.len());
    for (i, &c) in cells.iter().enumerate() {
        let tet = &tets[c as usize];
        for skip in (0..4).filter(|&k| tet[k] != n) {
            let other = across[c as usize][skip];
            if other != NO_CELL && !closed.contains(&face_opposite(tet, skip)) {
                sets.union(i, index[&other]);
            }
        }
    }
    let mut groups: Vec<Vec<u32>> = Vec::new();
    let mut group_of: HashMap<usize, usize> = HashMap::new();
    for (i, &c) in cells.iter().enumerate() {
        let r = sets.find(i);
        let g = *group_of.entry(r).or_insert_with(|| {
            groups.push(Vec::new());
            groups.len() - 1
        });
        groups[g].push(c);
    }
    groups
}

/// Node `n` moved [`SPLIT_OFFSET_MM`] towards the centroid of `group`'s cells.
fn offset_towards(vertices: &[[f64; 3]], tets: &[[u32; 4]], n: u32, group: &[u32]) -> [f64; 3] {
    let p = vertices[n as usize];
    let mut c = [0.0; 3];
    for &t in group {
        for &i in &tets[t as usize] {
            for k in 0..3 {
                c[k] += vertices[i as usize][k];
            }
        }
    }
    let count = 4.0 * group.len() as f64;
    let d: [f64; 3] = std::array::from_fn(|k| c[k] / count - p[k]);
    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    std::array::from_fn(|k| p[k] + SPLIT_OFFSET_MM * d[k] / len)
}
