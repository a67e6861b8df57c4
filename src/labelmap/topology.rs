//! The genus of a structure's voxels: the number of handles (tunnels,
//! perforations of a wall) of its boundary surface, summed over its
//! components. A wall with one hole punched through it has genus 1 more
//! than the intact wall; a ball, a cup or a hollow shell has genus 0.
//!
//! The voxels are 6-connected (as `diagnose` reads them) and the rest is
//! 26-connected, the pairing under which a digital surface is well
//! defined. With that pairing the Euler characteristic of the voxel set is
//! that of the cubical complex whose vertices are the voxels:
//! `chi = voxels - face-adjacent pairs + 2x2 squares - 2x2x2 cubes`, and
//! each component contributes `1 - genus + cavities`, so
//! `genus = components + cavities - chi`.

use super::LabelMap;

/// The genus of the surface bounding the voxels labelled `label`: the
/// larger of its values with the voxels 6-connected and with them
/// 26-connected (voxels meeting along an edge joined, as a mesher that
/// thickens pinches joins them).
pub fn genus(map: &LabelMap, label: u8) -> u32 {
    let inside: Vec<bool> = map.data.iter().map(|&l| l == label).collect();
    genus_of(&inside, map.dims, Connectivity::Face).max(genus_of(
        &inside,
        map.dims,
        Connectivity::Full,
    ))
}

/// The genus of a voxel mask (`dims`, x fastest) with its voxels
/// `connected` as given and the rest the other way.
pub fn genus_of(inside: &[bool], dims: [usize; 3], connected: Connectivity) -> u32 {
    let components = count_components(inside, dims, connected, true);
    // The background's components with the outside joined in: pad by one.
    let padded_dims = dims.map(|n| n + 2);
    let mut outside = vec![true; padded_dims.iter().product()];
    for (v, &x) in inside.iter().enumerate() {
        let [i, j, k] = unflat(v, dims);
        outside[flat([i + 1, j + 1, k + 1], padded_dims)] = !x;
    }
    let background = count_components(&outside, padded_dims, connected.other(), true);
    let cavities = background.saturating_sub(1);
    let chi = match connected {
        Connectivity::Face => euler_characteristic(inside, dims),
        Connectivity::Full => closed_cubes_euler_characteristic(inside, dims),
    };
    ((components + cavities) as i64 - chi).max(0) as u32
}

/// `chi` of the voxel set under 6-connectivity (see the module docs).
fn euler_characteristic(inside: &[bool], dims: [usize; 3]) -> i64 {
    let at = |i: usize, j: usize, k: usize| inside[flat([i, j, k], dims)];
    let [nx, ny, nz] = dims;
    let (mut voxels, mut pairs, mut squares, mut cubes) = (0i64, 0i64, 0i64, 0i64);
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                if !at(i, j, k) {
                    continue;
                }
                voxels += 1;
                let (x, y, z) = (i + 1 < nx, j + 1 < ny, k + 1 < nz);
                let xi = x && at(i + 1, j, k);
                let yj = y && at(i, j + 1, k);
                let zk = z && at(i, j, k + 1);
                pairs += xi as i64 + yj as i64 + zk as i64;
                let xy = xi && yj && at(i + 1, j + 1, k);
                let xz = xi && zk && at(i + 1, j, k + 1);
                let yz = yj && zk && at(i, j + 1, k + 1);
                squares += xy as i64 + xz as i64 + yz as i64;
                cubes += (xy && xz && yz && at(i + 1, j + 1, k + 1)) as i64;
            }
        }
    }
    voxels - pairs + squares - cubes
}

/// Grows `label` into the voxels of `candidates` (taken in the order
/// given, nearest first) without changing its topology: a voxel joins only
/// when it is a simple point of the grown set ([`is_simple_addition`]), so
/// no component, cavity or handle is made or closed. Passes repeat until
/// none joins (a voxel can become simple once its neighbours have joined).
/// Returns how many joined.
pub fn grow_preserving_topology(map: &mut LabelMap, label: u8, candidates: &[usize]) -> usize {
    let dims = map.dims;
    let mut joined = 0;
    let mut left: Vec<usize> = candidates.to_vec();
    loop {
        let before = left.len();
        left.retain(|&v| {
            let n = neighbourhood(map, label, v, dims);
            if is_simple_addition(&n) {
                map.data[v] = label;
                false
            } else {
                true
            }
        });
        joined += before - left.len();
        if left.len() == before {
            return joined;
        }
    }
}

/// Whether `label` is at each of the 27 voxels around `v` (index
/// `(dx + 1) + 3 (dy + 1) + 9 (dz + 1)`; outside the grid: no).
fn neighbourhood(map: &LabelMap, label: u8, v: usize, dims: [usize; 3]) -> [bool; 27] {
    let [i, j, k] = unflat(v, dims).map(|x| x as i64);
    let mut n = [false; 27];
    for (o, (di, dj, dk)) in offsets().enumerate() {
        let (a, b, c) = (i + di, j + dj, k + dk);
        let inside = a >= 0
            && b >= 0
            && c >= 0
            && (a as usize) < dims[0]
            && (b as usize) < dims[1]
            && (c as usize) < dims[2];
        n[o] = inside && map.data[flat([a as usize, b as usize, c as usize], dims)] == label;
    }
    n
}

/// The 27 offsets of a voxel's 3 x 3 x 3 neighbourhood, x fastest (its
/// centre, index [`CENTRE`], included).
fn offsets() -> impl Iterator<Item = (i64, i64, i64)> {
    (-1i64..=1)
        .flat_map(|dk| (-1i64..=1).flat_map(move |dj| (-1i64..=1).map(move |di| (di, dj, dk))))
}

/// Whether the centre of `n` ([`neighbourhood`]) can join the set without
/// changing its topology with the set 6-connected or 26-connected (see
/// [`genus`]): Bertrand's topological numbers, T6 of the set and T26 of
/// the rest 1, and T26 of the set and T6 of the rest 1.
pub fn is_simple_addition(n: &[bool; 27]) -> bool {
    let set = n.iter().enumerate().fold(
        0u32,
        |m, (i, &x)| if x && i != CENTRE { m | 1 << i } else { m },
    );
    let rest = !set & ALL_BUT_CENTRE;
    let t = tables();
    t6(set, t) == 1 && t26(rest, t) == 1 && t26(set, t) == 1 && t6(rest, t) == 1
}

/// The centre of a 27-neighbourhood, and every other bit.
const CENTRE: usize = 13;
const ALL_BUT_CENTRE: u32 = ((1 << 27) - 1) & !(1 << CENTRE);

/// Per neighbourhood index, the bits of its face and 26 neighbours within
/// the 27 (centre excluded), and the 18-neighbourhood and face-neighbour
/// masks of the centre.
struct Tables {
    face: [u32; 27],
    full: [u32; 27],
    n18: u32,
    n6: u32,
}

fn tables() -> &'static Tables {
    static TABLES: std::sync::OnceLock<Tables> = std::sync::OnceLock::new();
    TABLES.get_or_init(|| {
        let off: Vec<(i64, i64, i64)> = offsets().collect();
        let l1 = |a: usize, b: usize| {
            (off[a].0 - off[b].0).abs() + (off[a].1 - off[b].1).abs() + (off[a].2 - off[b].2).abs()
        };
        let linf = |a: usize, b: usize| {
            let (p, q) = (off[a], off[b]);
            (p.0 - q.0)
                .abs()
                .max((p.1 - q.1).abs())
                .max((p.2 - q.2).abs())
        };
        let mask = |f: &dyn Fn(usize) -> bool| {
            (0..27)
                .filter(|&b| b != CENTRE && f(b))
                .fold(0u32, |m, b| m | 1 << b)
        };
        Tables {
            face: std::array::from_fn(|a| mask(&|b| l1(a, b) == 1)),
            full: std::array::from_fn(|a| mask(&|b| a != b && linf(a, b) == 1)),
            n18: mask(&|b| l1(CENTRE, b) <= 2),
            n6: mask(&|b| l1(CENTRE, b) == 1),
        }
    })
}

/// The components of `set` (bits) under `adjacent`, each as its bits.
fn local_components(mut set: u32, adjacent: &[u32; 27]) -> impl Iterator<Item = u32> + '_ {
    std::iter::from_fn(move || {
        if set == 0 {
            return None;
        }
        let mut comp = set & set.wrapping_neg();
        loop {
            let mut grown = comp;
            let mut bits = comp;
            while bits != 0 {
                let b = bits.trailing_zeros() as usize;
                grown |= adjacent[b] & set;
                bits &= bits - 1;
            }
            if grown == comp {
                break;
            }
            comp = grown;
        }
        set &= !comp;
        Some(comp)
    })
}

/// The 26-components of `set` around the centre.
fn t26(set: u32, t: &Tables) -> usize {
    local_components(set, &t.full).count()
}

/// The 6-components of `set` in the centre's 18-neighbourhood that are
/// 6-adjacent to the centre.
fn t6(set: u32, t: &Tables) -> usize {
    local_components(set & t.n18, &t.face)
        .filter(|c| c & t.n6 != 0)
        .count()
}

/// `chi` of the voxel set under 26-connectivity: the union of its closed
/// unit cubes, `vertices - edges + faces - cubes` of that complex. A cell
/// of the grid's complex is in the union when a voxel it bounds is; along
/// an axis the cell spans it bounds one voxel, along the others the two on
/// either side of its grid point.
fn closed_cubes_euler_characteristic(inside: &[bool], dims: [usize; 3]) -> i64 {
    // Padded by one voxel so that every bounded voxel has an index.
    let p = dims.map(|n| n + 2);
    let mut padded = vec![false; p.iter().product()];
    for (v, &x) in inside.iter().enumerate() {
        let [i, j, k] = unflat(v, dims);
        padded[flat([i + 1, j + 1, k + 1], p)] = x;
    }
    let stride = [1, p[0], p[0] * p[1]];
    let mut chi = 0i64;
    for span in (0..8usize).map(|b| [b & 1, (b >> 1) & 1, (b >> 2) & 1]) {
        let sign = if span.iter().sum::<usize>() % 2 == 0 {
            1
        } else {
            -1
        };
        // The bounded voxels' index offsets from the cell's own index.
        let mut bounded = vec![0usize];
        for a in (0..3).filter(|&a| span[a] == 0) {
            let shifted: Vec<usize> = bounded.iter().map(|o| o + stride[a]).collect();
            bounded.extend(shifted);
        }
        // Cell (i, j, k) bounds unpadded voxel i on a spanned axis and
        // voxels i - 1 and i on the others: its lowest padded voxel is
        // i + span[a] per axis.
        let ends = span.map(|s| 1 - s);
        let mut count = 0i64;
        for k in 0..dims[2] + ends[2] {
            for j in 0..dims[1] + ends[1] {
                for i in 0..dims[0] + ends[0] {
                    let low = flat([i + span[0], j + span[1], k + span[2]], p);
                    count += bounded.iter().any(|&o| padded[low + o]) as i64;
                }
            }
        }
        chi += sign * count;
    }
    chi
}

/// How the voxels of a set touch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Connectivity {
    /// The six face neighbours.
    Face,
    /// All 26 neighbours.
    Full,
}

impl Connectivity {
    /// The complement's connectivity in a well-defined digital topology.
    fn other(self) -> Connectivity {
        match self {
            Connectivity::Face => Connectivity::Full,
            Connectivity::Full => Connectivity::Face,
        }
    }
}

/// Components of the voxels equal to `value`.
fn count_components(mask: &[bool], dims: [usize; 3], conn: Connectivity, value: bool) -> usize {
    let mut seen = vec![false; mask.len()];
    let mut stack = Vec::new();
    let mut count = 0;
    let steps: Vec<(i64, i64, i64)> = neighbours(conn).collect();
    for seed in 0..mask.len() {
        if mask[seed] != value || seen[seed] {
            continue;
        }
        count += 1;
        seen[seed] = true;
        stack.push(seed);
        while let Some(v) = stack.pop() {
            let [i, j, k] = unflat(v, dims).map(|x| x as i64);
            for &(di, dj, dk) in &steps {
                let (a, b, c) = (i + di, j + dj, k + dk);
                if a < 0 || b < 0 || c < 0 {
                    continue;
                }
                let w = [a as usize, b as usize, c as usize];
                if w[0] >= dims[0] || w[1] >= dims[1] || w[2] >= dims[2] {
                    continue;
                }
                let w = flat(w, dims);
                if mask[w] == value && !seen[w] {
                    seen[w] = true;
                    stack.push(w);
                }
            }
        }
    }
    count
}

/// The steps to a voxel's neighbours under `conn`.
fn neighbours(conn: Connectivity) -> impl Iterator<Item = (i64, i64, i64)> {
    offsets().filter(move |&(a, b, c)| {
        let n = a.abs() + b.abs() + c.abs();
        n > 0 && (matches!(conn, Connectivity::Full) || n == 1)
    })
}

fn flat([i, j, k]: [usize; 3], dims: [usize; 3]) -> usize {
    i + dims[0] * (j + dims[1] * k)
}

fn unflat(v: usize, dims: [usize; 3]) -> [usize; 3] {
    [
        v % dims[0],
        (v / dims[0]) % dims[1],
        v / (dims[0] * dims[1]),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: usize = 40;

    /// The genus under both connectivities, which must agree on these.
    fn both(m: &[bool], dims: [usize; 3]) -> u32 {
        let (face, full) = (
            genus_of(m, dims, Connectivity::Face),
            genus_of(m, dims, Connectivity::Full),
        );
        assert_eq!(face, full, "6- and 26-connected genus differ");
        face
    }

    fn mask(f: impl Fn(f64, f64, f64) -> bool) -> Vec<bool> {
        (0..N * N * N)
            .map(|v| {
                let [i, j, k] = unflat(v, [N; 3]).map(|x| x as f64 - N as f64 / 2.0 + 0.5);
                f(i, j, k)
            })
            .collect()
    }

    fn torus(x: f64, y: f64, z: f64, cx: f64) -> bool {
        let r = ((x - cx).powi(2) + y * y).sqrt();
        (r - 6.0).powi(2) + z * z < 6.0
    }

    #[test]
    fn balls_shells_and_cups_have_genus_zero() {
        let ball = mask(|x, y, z| x * x + y * y + z * z < 144.0);
        assert_eq!(both(&ball, [N; 3]), 0);
        let r2 = |x: f64, y: f64, z: f64| x * x + y * y + z * z;
        let shell = mask(|x, y, z| (64.0..144.0).contains(&r2(x, y, z)));
        assert_eq!(both(&shell, [N; 3]), 0, "a hollow shell (one cavity)");
        let cup = mask(|x, y, z| (64.0..144.0).contains(&r2(x, y, z)) && z < 5.0);
        assert_eq!(both(&cup, [N; 3]), 0);
        assert_eq!(both(&mask(|_, _, _| false), [N; 3]), 0);
    }

    #[test]
    fn each_handle_or_perforation_adds_one() {
        let one = mask(|x, y, z| torus(x, y, z, 0.0));
        assert_eq!(both(&one, [N; 3]), 1);
        let two = mask(|x, y, z| torus(x, y, z, -9.0) || torus(x, y, z, 9.5));
        assert_eq!(both(&two, [N; 3]), 2, "two separate rings");
        // A slab pierced by two holes.
        let slab = mask(|x, y, z| {
            z.abs() < 2.0
                && x.abs() < 15.0
                && y.abs() < 10.0
                && (x - 6.0).powi(2) + y * y > 9.0
                && (x + 6.0).powi(2) + y * y > 9.0
        });
        assert_eq!(both(&slab, [N; 3]), 2);
    }

    #[test]
    fn growth_into_a_ring_stops_short_of_closing_it() {
        // A C-shaped arc around the z axis, grown into the whole ring: the
        // growth fills the ring but for a gap, so the genus stays 0.
        let dims = [N; 3];
        let ring = |x: f64, y: f64, z: f64| torus(x, y, z, 0.0);
        let arc = mask(|x, y, z| ring(x, y, z) && !(x > 0.0 && y.abs() < 4.0));
        let mut map = map_of(&arc, dims);
        assert_eq!(genus(&map, 1), 0);
        let full = mask(ring);
        let candidates: Vec<usize> = (0..N * N * N).filter(|&v| !arc[v] && full[v]).collect();
        let joined = grow_preserving_topology(&mut map, 1, &candidates);
        assert!(
            joined > 0 && joined < candidates.len(),
            "{joined} of {}",
            candidates.len()
        );
        assert_eq!(genus(&map, 1), 0, "the growth closed the ring");
        let mut closed = map.clone();
        for &v in &candidates {
            closed.data[v] = 1;
        }
        assert_eq!(genus(&closed, 1), 1, "growing without the check closes it");
    }

    #[test]
    fn a_ring_closed_only_along_an_edge_is_a_handle_only_when_26_connected() {
        // Seven voxels around the centre of a 3 x 3 layer, the last two
        // meeting along an edge: an open arc when 6-connected, a ring
        // when 26-connected.
        let mut m = vec![false; 27];
        for (i, j) in [(1, 0), (2, 0), (2, 1), (2, 2), (1, 2), (0, 2), (0, 1)] {
            m[flat([i, j, 1], [3; 3])] = true;
        }
        assert_eq!(genus_of(&m, [3; 3], Connectivity::Face), 0);
        assert_eq!(genus_of(&m, [3; 3], Connectivity::Full), 1);
        assert_eq!(genus(&map_of(&m, [3; 3]), 1), 1, "genus takes the larger");
        // The full ring of eight is a handle either way.
        m[flat([0, 0, 1], [3; 3])] = true;
        assert_eq!(both(&m, [3; 3]), 1);
    }

    fn map_of(m: &[bool], dims: [usize; 3]) -> LabelMap {
        let mut map = LabelMap::new(dims, nalgebra::Matrix4::identity());
        for (l, &a) in map.data.iter_mut().zip(m) {
            *l = a as u8;
        }
        map
    }
}
