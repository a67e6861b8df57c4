//! The free ends of a label map's vessels (step 1 of [`super`]).

use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};

use serde::Serialize;

use super::{Cap, CapId};
use crate::base::anatomy::Structure;
use crate::base::geom::{dot, norm, normalize, sub};
use crate::labelmap::LabelMap;

/// A tip of the geodesic distance must rise this far (mm) above where its
/// branch joins a longer one to be a branch, not a bump of the wall.
const MIN_PERSISTENCE_MM: f64 = 8.0;
/// How much of each branch (mm of geodesic distance from its tip) the axis
/// and the cross-sections are taken from.
const END_LENGTH_MM: f64 = 30.0;
/// A cross-section is full when its area is at least this fraction of the
/// branch's typical one: the cut goes where the end starts to narrow (a
/// rounded end) or to slant (an oblique cut of the segmentation).
const FULL_SECTION: f64 = 0.8;
/// A PA end closer than this (mm) to a ventricle is the blind end of an
/// atretic trunk, not an outlet.
const ATRETIC_STUMP_MM: f64 = 20.0;
/// An atrial end wider than this fraction of the atrium's equivalent
/// radius is a lobe of the atrium itself, not a vein.
const MAX_VEIN_FRACTION: f64 = 0.7;

/// Why an end found was not capped.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum EndSkip {
    /// Another structure lies beyond the cut: the end is not free.
    Touches { structure: Structure },
    /// The cap plane would pass through another structure.
    WouldCut { structure: Structure },
    /// Another part of the same structure lies in the cut cylinder.
    OwnOverlap,
    /// An atrial end pointing sideways (RA) or forwards (LA): the
    /// appendage, a blind pouch.
    Appendage,
    /// A PA end next to a ventricle (module docs).
    AtreticStump,
    /// No full cross-section to cut at.
    TooShort,
    /// An atrial "end" as wide as the atrium (a lobe of it, not a vein).
    TooWide,
}

/// An end found but not capped.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SkippedEnd {
    pub structure: Structure,
    /// Where the branch ends (world mm).
    pub tip: [f64; 3],
    /// The cut plane it would have had (origin, normal), if one was found.
    pub plane: Option<([f64; 3], [f64; 3])>,
    pub reason: EndSkip,
}

/// An end to cap: its plane and the cylinder of its cut.
#[derive(Clone, Debug)]
pub(super) struct End {
    pub structure: Structure,
    /// Unit axis pointing out of the structure.
    pub axis: [f64; 3],
    pub origin: [f64; 3],
    pub radius_mm: f64,
    pub zone_radius_mm: f64,
    pub cut_depth_mm: f64,
}

impl End {
    pub fn into_cap(self, id: CapId) -> Cap {
        Cap {
            id,
            name: id.name(),
            origin: self.origin,
            normal: self.axis,
            radius_mm: self.radius_mm,
            zone_radius_mm: self.zone_radius_mm,
            cut_depth_mm: self.cut_depth_mm,
        }
    }
}

/// The ends of Ao, PA, LA and RA that can be capped, and those that
/// cannot (with the reason), most persistent first per structure.
pub(super) fn find_ends(map: &LabelMap) -> (Vec<End>, Vec<SkippedEnd>) {
    let grid = Grid::of(map);
    let (mut ends, mut skipped) = (Vec::new(), Vec::new());
    for s in [Structure::Ao, Structure::PA, Structure::LA, Structure::RA] {
        let roots = roots(map, &grid, s);
        if roots.is_empty() {
            continue;
        }
        let g = geodesic(map, &grid, s.label(), &roots);
        for (tip, free_length) in persistent_tips(map, &grid, s.label(), &g) {
            // Short of where another branch joins, so the piece is this
            // branch alone.
            let length = (0.9 * free_length).min(END_LENGTH_MM);
            let piece = end_piece(map, &grid, s.label(), &g, tip, length);
            let axis = end_axis(&grid, &g, &piece, tip, length);
            let geometry =
                axis.and_then(|(base, axis)| section_plane(&grid, &piece, base, axis, s));
            let plane = geometry.as_ref().ok().map(|e| (e.origin, e.axis));
            let checked =
                |e| check_cut(map, &grid, &piece, e).and_then(|e| anatomy_check(map, &grid, e));
            let end = geometry.and_then(|e| match checked(e) {
                Err(EndSkip::WouldCut { structure }) => {
                    let (base, axis) = axis.expect("a plane has its axis");
                    tilted(&grid, &piece, base, axis, s, &checked)
                        .ok_or(EndSkip::WouldCut { structure })
                }
                done => done,
            });
            match end {
                Ok(e) => ends.push(e),
                Err(reason) => skipped.push(SkippedEnd {
                    structure: s,
                    tip: grid.world(tip),
                    plane,
                    reason,
                }),
            }
        }
    }
    (ends, skipped)
}

/// Voxel geometry of a map: sizes, steps to the 26 neighbours and their
/// lengths (mm).
pub(super) struct Grid<'a> {
    map: &'a LabelMap,
    pub dims: [usize; 3],
    /// Largest voxel side (mm).
    pub h: f64,
    pub voxel_mm3: f64,
    steps: Vec<([isize; 3], f32)>,
}

impl<'a> Grid<'a> {
    pub(super) fn of(map: &'a LabelMap) -> Grid<'a> {
        let s = map.spacing();
        let mut steps = Vec::with_capacity(26);
        for dk in -1..=1isize {
            for dj in -1..=1isize {
                for di in -1..=1isize {
                    if (di, dj, dk) != (0, 0, 0) {
                        let d = [di, dj, dk];
                        let len: f64 = (0..3).map(|a| (d[a] as f64 * s[a]).powi(2)).sum();
                        steps.push((d, len.sqrt() as f32));
                    }
                }
            }
        }
        Grid {
            map,
            dims: map.dims,
            h: s.iter().cloned().fold(0.0, f64::max),
            voxel_mm3: map.voxel_volume(),
            steps,
        }
    }

    pub(super) fn spacing(&self) -> [f64; 3] {
        self.map.spacing()
    }

    pub(super) fn ijk(&self, v: usize) -> [usize; 3] {
        let [nx, ny, _] = self.dims;
        [v % nx, (v / nx) % ny, v / (nx * ny)]
    }

    pub(super) fn world(&self, v: usize) -> [f64; 3] {
        self.map.voxel_world(v)
    }

    /// The 6 face neighbours of `v` inside the grid.
    pub(super) fn face_neighbours(&self, v: usize) -> impl Iterator<Item = usize> + '_ {
        self.neighbours_where(v, |d| d.iter().map(|x| x.abs()).sum::<isize>() == 1)
            .map(|(w, _)| w)
    }

    /// The 26 neighbours of `v` inside the grid, with the step length.
    pub(super) fn neighbours(&self, v: usize) -> impl Iterator<Item = (usize, f32)> + '_ {
        self.neighbours_where(v, |_| true)
    }

    fn neighbours_where(
        &self,
        v: usize,
        keep: impl Fn(&[isize; 3]) -> bool + 'static,
    ) -> impl Iterator<Item = (usize, f32)> + '_ {
        let c = self.ijk(v);
        let [nx, ny, _] = self.dims;
        self.steps
            .iter()
            .filter(move |(d, _)| keep(d))
            .filter_map(move |(d, len)| {
                let mut q = [0usize; 3];
                for a in 0..3 {
                    let x = c[a] as isize + d[a];
                    if x < 0 || x >= self.dims[a] as isize {
                        return None;
                    }
                    q[a] = x as usize;
                }
                Some((q[0] + nx * (q[1] + ny * q[2]), *len))
            })
    }
}

/// Where the geodesic distance of `s` starts: an artery's voxels facing a
/// ventricle (its valve), else the structure's deepest voxel.
fn roots(map: &LabelMap, grid: &Grid, s: Structure) -> Vec<usize> {
    let label = s.label();
    if matches!(s, Structure::Ao | Structure::PA) {
        let ventricle = |l: u8| l == Structure::LV.label() || l == Structure::RV.label();
        let valve: Vec<usize> = (0..map.data.len())
            .filter(|&v| {
                map.data[v] == label && grid.neighbours(v).any(|(w, _)| ventricle(map.data[w]))
            })
            .collect();
        if !valve.is_empty() {
            return valve;
        }
    }
    let sdf = crate::labelmap::distance::signed_distance(map, s);
    (0..map.data.len())
        .filter(|&v| map.data[v] == label)
        .min_by(|&a, &b| sdf[a].total_cmp(&sdf[b]).then(a.cmp(&b)))
        .into_iter()
        .collect()
}

/// Shortest-path distance (mm) within `label`'s voxels from `seeds`
/// (26-neighbour steps); infinite elsewhere.
fn geodesic(map: &LabelMap, grid: &Grid, label: u8, seeds: &[usize]) -> Vec<f32> {
    let mut dist = vec![f32::INFINITY; map.data.len()];
    let mut heap = BinaryHeap::new();
    for &s in seeds {
        dist[s] = 0.0;
        heap.push(Reverse((0u32, s)));
    }
    while let Some(Reverse((bits, v))) = heap.pop() {
        let d = f32::from_bits(bits);
        if d > dist[v] {
            continue;
        }
        for (w, len) in grid.neighbours(v) {
            if map.data[w] == label && d + len < dist[w] {
                dist[w] = d + len;
                heap.push(Reverse(((d + len).to_bits(), w)));
            }
        }
    }
    dist
}

/// The tips of `g` over `label`'s voxels by persistence: voxels are added
/// from the farthest down; where two branches meet, the one whose tip is
/// nearer the root ends there, and its tip counts when it rose at least
/// [`MIN_PERSISTENCE_MM`] above the meeting point. The farthest tip of all
/// always counts. Returns each tip with its free length (mm of geodesic
/// distance down to where its branch first meets another persistent one).
fn persistent_tips(map: &LabelMap, grid: &Grid, label: u8, g: &[f32]) -> Vec<(usize, f64)> {
    let mut order: Vec<usize> = (0..g.len())
        .filter(|&v| map.data[v] == label && g[v].is_finite())
        .collect();
    order.sort_by(|&a, &b| g[b].total_cmp(&g[a]).then(a.cmp(&b)));
    let Some(&top) = order.first() else {
        return Vec::new();
    };
    let mut id = vec![u32::MAX; g.len()];
    let mut parent: Vec<u32> = Vec::with_capacity(order.len());
    let mut tip: Vec<usize> = Vec::with_capacity(order.len());
    // Per component: the highest level at which a persistent branch joined.
    let mut joined: Vec<f32> = Vec::with_capacity(order.len());
    let mut out = Vec::new();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            parent[x as usize] = parent[parent[x as usize] as usize];
            x = parent[x as usize];
        }
        x
    }
    for &v in &order {
        let me = parent.len() as u32;
        id[v] = me;
        parent.push(me);
        tip.push(v);
        joined.push(f32::NEG_INFINITY);
        for (w, _) in grid.neighbours(v) {
            if id[w] == u32::MAX {
                continue;
            }
            let (a, b) = (find(&mut parent, me), find(&mut parent, id[w]));
            if a == b {
                continue;
            }
            // The older branch has the farther tip (voxel index breaks ties).
            let older = |x: u32, y: u32| {
                let (p, q) = (tip[x as usize], tip[y as usize]);
                g[p] > g[q] || (g[p] == g[q] && p < q)
            };
            let (old, young) = if older(a, b) { (a, b) } else { (b, a) };
            let t = tip[young as usize];
            if f64::from(g[t] - g[v]) >= MIN_PERSISTENCE_MM {
                let floor = g[v].max(joined[young as usize]);
                out.push((t, f64::from(g[t] - floor)));
                joined[old as usize] = joined[old as usize].max(g[v]);
            }
            parent[young as usize] = old;
        }
    }
    let root = find(&mut parent, id[top]);
    out.push((top, f64::from(g[top] - joined[root as usize].max(0.0))));
    out.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    out
}

/// The last `length` mm of the branch ending at `tip`: the voxels joined to
/// it with a geodesic distance within `length` of the tip's.
fn end_piece(
    map: &LabelMap,
    grid: &Grid,
    label: u8,
    g: &[f32],
    tip: usize,
    length: f64,
) -> Vec<usize> {
    let floor = f64::from(g[tip]) - length;
    let mut seen = std::collections::HashSet::from([tip]);
    let mut queue = VecDeque::from([tip]);
    while let Some(v) = queue.pop_front() {
        for (w, _) in grid.neighbours(v) {
            if map.data[w] == label && f64::from(g[w]) >= floor && seen.insert(w) {
                queue.push_back(w);
            }
        }
    }
    let mut piece: Vec<usize> = seen.into_iter().collect();
    piece.sort_unstable();
    piece
}

fn centroid_of(grid: &Grid, voxels: impl Iterator<Item = usize>) -> Option<[f64; 3]> {
    let (mut c, mut n) = ([0.0; 3], 0usize);
    for v in voxels {
        let p = grid.world(v);
        for a in 0..3 {
            c[a] += p[a];
        }
        n += 1;
    }
    (n > 0).then(|| c.map(|x| x / n as f64))
}

/// World centroid of a structure's voxels.
pub(super) fn centroid(map: &LabelMap, s: Structure) -> [f64; 3] {
    let grid = Grid::of(map);
    let label = s.label();
    centroid_of(&grid, (0..map.data.len()).filter(|&v| map.data[v] == label)).unwrap_or([0.0; 3])
}

/// Tilts of a cut plane tried, smallest first, when the plane normal to
/// the end's axis would cut a neighbour (an IVC flush with the RA beside
/// the RV): degrees from the axis, each at 8 turns around it.
const TILTS_DEG: [f64; 3] = [10.0, 20.0, 30.0];

/// The first plane tilted from `axis` by [`TILTS_DEG`] that passes
/// `checked` (the cut's and the anatomy's checks), or None.
fn tilted(
    grid: &Grid,
    piece: &[usize],
    base: [f64; 3],
    axis: [f64; 3],
    structure: Structure,
    checked: &dyn Fn(End) -> Result<End, EndSkip>,
) -> Option<End> {
    let helper = if axis[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let u = normalize(crate::base::geom::cross(axis, helper))?;
    let v = crate::base::geom::cross(axis, u);
    TILTS_DEG.iter().find_map(|&deg| {
        let (c, s) = (deg.to_radians().cos(), deg.to_radians().sin());
        (0..8).find_map(|k| {
            let turn = f64::from(k) * std::f64::consts::FRAC_PI_4;
            let d: [f64; 3] =
                std::array::from_fn(|a| c * axis[a] + s * (turn.cos() * u[a] + turn.sin() * v[a]));
            let e = section_plane(grid, piece, base, d, structure).ok()?;
            checked(e).ok().filter(|e| clear_beyond(grid, e))
        })
    })
}

/// Nothing of another structure in a tilted cut's cylinder, from half a
/// voxel below its plane to its far end: a tilted plane may pass beside a
/// neighbour that the axis-normal one cut, but must not leave it inside
/// the part cut away.
fn clear_beyond(grid: &Grid, e: &End) -> bool {
    other_in_cut(grid, 0..grid.map.data.len(), e, 0.5 * grid.h, 0.0).is_none()
}

/// The first of `voxels` that holds another structure than `e`'s inside
/// `e`'s cut: from `below` mm under its plane to its far end, within its
/// zone widened by `wider` mm. Returns that structure and the voxel's
/// height above the plane.
pub(super) fn other_in_cut(
    grid: &Grid,
    voxels: impl IntoIterator<Item = usize>,
    e: &End,
    below: f64,
    wider: f64,
) -> Option<(Structure, f64)> {
    let label = e.structure.label();
    voxels.into_iter().find_map(|v| {
        let l = grid.map.data[v];
        if l == 0 || l == label {
            return None;
        }
        let (t, r) = super::axial(grid.world(v), e.origin, e.axis);
        let inside = t >= -below && t <= e.cut_depth_mm && r <= e.zone_radius_mm + wider;
        inside.then(|| {
            (
                Structure::from_label(l).expect("map labels are structures"),
                t,
            )
        })
    })
}

/// The end's base (the centroid of the piece's voxels nearest the root)
/// and axis (from there to the centroid of its outer half).
fn end_axis(
    grid: &Grid,
    g: &[f32],
    piece: &[usize],
    tip: usize,
    length: f64,
) -> Result<([f64; 3], [f64; 3]), EndSkip> {
    let (h, g_tip) = (grid.h, f64::from(g[tip]));
    let base = centroid_of(
        grid,
        piece
            .iter()
            .copied()
            .filter(|&v| f64::from(g[v]) <= g_tip - length + 2.0 * h),
    );
    let outer = centroid_of(
        grid,
        piece
            .iter()
            .copied()
            .filter(|&v| f64::from(g[v]) >= g_tip - length / 2.0),
    );
    let (Some(base), Some(outer)) = (base, outer) else {
        return Err(EndSkip::TooShort);
    };
    let axis = normalize(sub(outer, base)).ok_or(EndSkip::TooShort)?;
    Ok((base, axis))
}

/// The cut plane normal to `axis` where the piece's cross-section along it
/// is last full.
fn section_plane(
    grid: &Grid,
    piece: &[usize],
    base: [f64; 3],
    axis: [f64; 3],
    structure: Structure,
) -> Result<End, EndSkip> {
    let h = grid.h;
    let placed: Vec<(f64, f64)> = piece
        .iter()
        .map(|&v| {
            let d = sub(grid.world(v), base);
            let t = dot(d, axis);
            (t, norm(sub(d, axis.map(|x| x * t))))
        })
        .collect();
    let t_end = placed.iter().map(|p| p.0).fold(0.0, f64::max);
    let bins = (t_end / h).ceil() as usize + 1;
    let mut area = vec![0.0; bins];
    for &(t, _) in &placed {
        if t >= 0.0 {
            area[(t / h) as usize] += grid.voxel_mm3 / h;
        }
    }
    let mut middle: Vec<f64> = area[bins / 4..(3 * bins / 4).max(bins / 4 + 1)].to_vec();
    middle.sort_by(f64::total_cmp);
    let typical = middle[middle.len() / 2];
    let full = (0..bins)
        .rev()
        .find(|&b| area[b] >= FULL_SECTION * typical)
        .ok_or(EndSkip::TooShort)?;
    let t_cut = full as f64 * h;
    if t_cut < h {
        return Err(EndSkip::TooShort);
    }
    let radius = placed
        .iter()
        .filter(|p| (p.0 - t_cut).abs() <= h)
        .map(|p| p.1)
        .fold(0.0, f64::max)
        + 0.5 * h;
    Ok(End {
        structure,
        axis,
        origin: std::array::from_fn(|a| base[a] + t_cut * axis[a]),
        radius_mm: radius,
        zone_radius_mm: radius + 2.0 * h,
        cut_depth_mm: t_end - t_cut + 2.0 * h,
    })
}

/// The cut must remove only the end itself: no other part of the
/// structure in its cylinder beyond the plane, no other structure in the
/// plane within half a radius of the axis (the plane would cut it), and the
/// end it removes must face background more than any other structure (a
/// free end, not a contact).
fn check_cut(map: &LabelMap, grid: &Grid, piece: &[usize], e: End) -> Result<End, EndSkip> {
    let h = grid.h;
    let label = e.structure.label();
    let mut faces = [0usize; 8];
    for (v, &l) in map.data.iter().enumerate() {
        if l == 0 {
            continue;
        }
        let d = sub(grid.world(v), e.origin);
        let t = dot(d, e.axis);
        if t < -0.5 * h || t > e.cut_depth_mm {
            continue;
        }
        let r = norm(sub(d, e.axis.map(|x| x * t)));
        if r > e.zone_radius_mm {
            continue;
        }
        let in_piece = piece.binary_search(&v).is_ok();
        if l != label && t <= 0.5 * h && r <= 0.5 * e.radius_mm {
            let structure = Structure::from_label(l).expect("map labels are structures");
            return Err(EndSkip::WouldCut { structure });
        }
        if l == label && t > 0.0 && !in_piece {
            return Err(EndSkip::OwnOverlap);
        }
        if l == label && t > 0.0 {
            for w in grid.face_neighbours(v) {
                if map.data[w] != label {
                    faces[map.data[w] as usize] += 1;
                }
            }
        }
    }
    let (other, n) = (1..8)
        .map(|l| (l, faces[l]))
        .max_by_key(|x| x.1)
        .expect("7 labels");
    if n > faces[0] {
        let structure = Structure::from_label(other as u8).expect("a structure label");
        return Err(EndSkip::Touches { structure });
    }
    Ok(e)
}

/// The anatomical rules of the module docs that turn an end away. Atrial
/// ends are judged by where they lie from the atrium's centroid (`up`,
/// `forward`: components of the unit direction), which a bend in the
/// vein's last centimetres does not change as it changes the axis.
fn anatomy_check(map: &LabelMap, grid: &Grid, e: End) -> Result<End, EndSkip> {
    let atrium = matches!(e.structure, Structure::LA | Structure::RA);
    if atrium && e.radius_mm > MAX_VEIN_FRACTION * equivalent_radius(map, e.structure) {
        return Err(EndSkip::TooWide);
    }
    let from_centre = || {
        let c = centroid(map, e.structure);
        normalize(sub(e.origin, c)).unwrap_or([0.0; 3])
    };
    match e.structure {
        Structure::RA => {
            let d = from_centre();
            let (up, forward) = (d[2], d[1]);
            let cava = up <= -0.4 || (up >= 0.4 && up >= forward + 0.2);
            if cava {
                Ok(e)
            } else {
                Err(EndSkip::Appendage)
            }
        }
        Structure::LA if e.axis[1] > 0.3 || from_centre()[1] > 0.5 => Err(EndSkip::Appendage),
        Structure::PA => {
            let ventricle = |l: u8| l == Structure::LV.label() || l == Structure::RV.label();
            let near = (0..map.data.len())
                .filter(|&v| ventricle(map.data[v]))
                .any(|v| norm(sub(grid.world(v), e.origin)) < ATRETIC_STUMP_MM);
            if near {
                Err(EndSkip::AtreticStump)
            } else {
                Ok(e)
            }
        }
        _ => Ok(e),
    }
}

/// Radius (mm) of the sphere with the structure's voxel volume.
pub(super) fn equivalent_radius(map: &LabelMap, s: Structure) -> f64 {
    let volume = map.count(s) as f64 * map.voxel_volume();
    (3.0 * volume / (4.0 * std::f64::consts::PI)).cbrt()
}
