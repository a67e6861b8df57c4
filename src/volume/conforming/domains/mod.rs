//! Fluid and solid domains of a conforming mesh: the fluid is every blood
//! pool together (LV, RV, LA, RA, Ao, PA), the solid the myocardium. They
//! share the interface nodes.
//!
//! Inside the fluid, an interface between two pools is open only where the
//! heart has a passage ([`Passages`], carried by the mesh: the valves, and
//! a VSD or ASD, as `diagnose` reads them from the label map). Any other
//! contact (tissue too thin to segment: LA|RA in a normal heart, RA|Ao,
//! Ao|PA) is closed: the fluid is cut open along it ([`split`]), so a flow
//! solver sees a wall on each side, not a shunt. A normal heart's fluid is
//! therefore two pieces, the left heart and the right.
//! Each domain's boundary is split into named faces, oriented out of the
//! domain:
//! - fluid: one face per vessel cap (`ao_outlet`, `svc`, `rspv`: inflow or
//!   outflow, [`crate::volume::conforming::caps`]), one per patch with fluid on
//!   one side only, named after it in lower case (`lv_myo` the LV
//!   endocardium, `ao_background` the aortic wall without its caps), and
//!   one per side of each closed contact (`la_ra` out of the LA, `ra_la`
//!   out of the RA);
//! - solid: `lv_endocardium` (Myo|LV), `rv_endocardium` (Myo|RV),
//!   `base` (Myo against an atrium or a great artery, and the epicardium
//!   within [`BASE_RING_MM`] of a valve plane: [`base_facets`]) and
//!   `epicardium` (the rest of Myo|background), the names svMultiPhysics'
//!   fibre generator uses; they partition the solid's boundary.

use std::collections::{BTreeMap, HashMap, HashSet};

use crate::base::anatomy::Structure;
use crate::mesh::{face_neighbours, face_opposite, TetMesh, TriMesh, NO_CELL};
use crate::volume::conforming::{ConformingMesh, Patch};

mod passages;
mod regions;
mod split;
pub use passages::{OpenedBy, PassageChoice, PassageEvidence, Passages};
pub use regions::{flow_gate_failures, fluid_regions, FluidRegion};
pub use split::SPLIT_OFFSET_MM;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Domain {
    Fluid,
    Solid,
}

impl Domain {
    pub fn of(s: Structure) -> Domain {
        if s == Structure::Myo {
            Domain::Solid
        } else {
            Domain::Fluid
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Domain::Fluid => "fluid",
            Domain::Solid => "solid",
        }
    }

    /// svMultiPhysics `DOMAIN_ID` (small: the solver stores them as bits).
    pub fn id(self) -> i32 {
        match self {
            Domain::Fluid => 1,
            Domain::Solid => 2,
        }
    }

    fn contains(self, s: Option<Structure>) -> bool {
        s.is_some_and(|s| Domain::of(s) == self)
    }
}

/// One domain on its own: its cells over its own nodes, the indices of
/// those cells and nodes in the whole volume, and its named boundary faces
/// over its own nodes, each triangle oriented out of the domain.
pub struct DomainMesh {
    pub volume: TetMesh,
    /// The whole volume's index of each cell and of each node (a node
    /// split by a closed contact appears once per side).
    pub cells: Vec<u32>,
    pub nodes: Vec<u32>,
    pub faces: Vec<(String, Vec<[u32; 3]>)>,
    /// Facets of closed contacts inside the fluid (each now two walls),
    /// and the node copies made to open them.
    pub closed_facets: usize,
    pub split_nodes: usize,
}

impl DomainMesh {
    /// The pieces the domain falls into, cells joined through shared faces
    /// (a normal heart's fluid: 2, the left and right heart), each as the
    /// structures it holds and its cell count, largest first.
    pub fn pieces(&self) -> Vec<(Vec<Structure>, usize)> {
        self.piece_of_cells().1
    }

    /// Each named face as its own surface (vertices: the nodes it uses, in
    /// the domain's coordinates, for [`crate::export::mesh_complete`]).
    pub fn face_surfaces(&self) -> Vec<(String, TriMesh)> {
        self.faces
            .iter()
            .map(|(name, triangles)| {
                let surface = TriMesh {
                    vertices: self.volume.vertices.clone(),
                    labels: vec![0; triangles.len()],
                    triangles: triangles.clone(),
                };
                (name.clone(), crate::volume::conforming::compact(&surface))
            })
            .collect()
    }
}

/// `domain` of `mesh`, or None when it has no cells. The fluid is cut
/// open along the pool|pool facets that `mesh.passages` closes
/// ([`split`]), so each side of such a contact gets its own wall face.
pub fn domain_mesh(mesh: &ConformingMesh, domain: Domain) -> Option<DomainMesh> {
    let v = &mesh.volume;
    let cells: Vec<u32> = (0..v.tets.len() as u32)
        .filter(|&t| domain.contains(Structure::from_label(v.regions[t as usize])))
        .collect();
    if cells.is_empty() {
        return None;
    }
    let mut local = vec![u32::MAX; v.vertices.len()];
    let mut nodes = Vec::new();
    let mut tets: Vec<[u32; 4]> = cells
        .iter()
        .map(|&t| {
            v.tets[t as usize].map(|i| {
                if local[i as usize] == u32::MAX {
                    local[i as usize] = nodes.len() as u32;
                    nodes.push(i);
                }
                local[i as usize]
            })
        })
        .collect();
    let mut vertices: Vec<[f64; 3]> = nodes.iter().map(|&i| v.vertices[i as usize]).collect();
    let closed: HashSet<[u32; 3]> = closed_facets(mesh, domain)
        .map(|f| {
            let mut key = mesh.facets[f].map(|i| local[i as usize]);
            key.sort_unstable();
            key
        })
        .collect();
    let split_nodes = split::split_along(&mut vertices, &mut nodes, &mut tets, &closed)
        + split::split_pieces_apart(&mut vertices, &mut nodes, &mut tets);
    let faces = named_boundary(mesh, domain, &cells, &nodes, &tets);
    let regions = cells.iter().map(|&t| v.regions[t as usize]).collect();
    Some(DomainMesh {
        volume: TetMesh {
            vertices,
            tets,
            regions,
        },
        cells,
        nodes,
        faces,
        closed_facets: closed.len(),
        split_nodes,
    })
}

/// The facets with `domain` on both sides that `mesh.passages` closes.
pub fn closed_facets(mesh: &ConformingMesh, domain: Domain) -> impl Iterator<Item = usize> + '_ {
    mesh.patches.iter().enumerate().filter_map(move |(f, p)| {
        let outside = p.outside.filter(|&o| domain.contains(Some(o)))?;
        (domain.contains(Some(p.inside)) && !mesh.passages.is_open(p.inside, outside)).then_some(f)
    })
}

/// The faces of `tets` (local nodes; `cells`, `nodes`: their indices in
/// the volume) that belong to one cell only, named (module docs; a closed
/// contact's side after its own structure, `la_ra` and `ra_la`) and
/// oriented out of their cell, in name order.
fn named_boundary(
    mesh: &ConformingMesh,
    domain: Domain,
    cells: &[u32],
    nodes: &[u32],
    tets: &[[u32; 4]],
) -> Vec<(String, Vec<[u32; 3]>)> {
    let sorted = |mut t: [u32; 3]| {
        t.sort_unstable();
        t
    };
    let facet_of: HashMap<[u32; 3], usize> = mesh
        .facets
        .iter()
        .enumerate()
        .map(|(f, t)| (sorted(*t), f))
        .collect();
    let across = face_neighbours(tets);
    let mut named: BTreeMap<String, Vec<[u32; 3]>> = BTreeMap::new();
    for (c, (tet, across)) in tets.iter().zip(&across).enumerate() {
        let s = Structure::from_label(mesh.volume.regions[cells[c] as usize])
            .expect("a domain's cells belong to a structure");
        for skip in (0..4).filter(|&k| across[k] == NO_CELL) {
            let global = face_opposite(&tet.map(|i| nodes[i as usize]), skip);
            let f = *facet_of
                .get(&global)
                .expect("a domain's boundary face is a facet of the complex");
            let p = mesh.patches[f];
            let t = mesh.facets[f];
            let oriented = if p.inside == s { t } else { [t[0], t[2], t[1]] };
            let in_cell = |g: u32| *tet.iter().find(|&&i| nodes[i as usize] == g).unwrap();
            named
                .entry(side_name(mesh, f, s, domain))
                .or_default()
                .push(oriented.map(in_cell));
        }
    }
    named.into_iter().collect()
}

/// The name of facet `f` seen from structure `s` of `domain`: one side of
/// a closed contact is `<s>_<other>`, else as [`face_name`].
fn side_name(mesh: &ConformingMesh, f: usize, s: Structure, domain: Domain) -> String {
    let p = mesh.patches[f];
    match p.outside {
        Some(o) if domain.contains(Some(o)) && domain.contains(Some(p.inside)) => {
            let other = if o == s { p.inside } else { o };
            format!("{}_{}", s.name(), other.name()).to_lowercase()
        }
        _ => face_name(mesh, f, domain),
    }
}

/// A cap's name, a solid face's role, else the patch's key, in lower case.
fn face_name(mesh: &ConformingMesh, f: usize, domain: Domain) -> String {
    match (domain, SolidFace::of_facet(mesh, f)) {
        (Domain::Solid, Some(role)) => role.name().to_string(),
        _ => mesh.facet_key(f).to_lowercase(),
    }
}

/// The myocardium's boundary by role (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum SolidFace {
    LvEndocardium,
    RvEndocardium,
    Epicardium,
    Base,
}

/// Tag of the epicardial facets that are the base ([`base_facets`]) in
/// `surfaces.vtp`, Gmsh and `info.json` (patch tags are below 80, caps'
/// from 100); they stay in the `Myo|background` patch, as caps stay in
/// theirs.
pub const BASE_TAG: i32 = crate::mesh::SOLID_BASE_TAG;

/// How far from a valve plane the epicardium counts as the base (mm).
pub const BASE_RING_MM: f64 = 6.0;

/// The epicardial (Myo|background) facets that are part of the solid's
/// base: those whose centroid lies within [`BASE_RING_MM`] of a valve
/// plane (a ventricle against an atrium or a great artery,
/// [`PatchKind::ValvePlane`]). The base is these and every facet of the
/// myocardium against an atrium or a great artery ([`SolidFace::of_facet`]).
/// A segmented or generated myocardium mostly stops short of the atria
/// (the shipped model's templates touch them over 0-10 mm^2, against about
/// 10,000 mm^2 of epicardium), so the ring is what makes the base; without
/// a valve plane the base is the contacts alone.
pub fn base_facets(mesh: &ConformingMesh) -> Vec<bool> {
    use crate::base::geom::add;
    let v = &mesh.volume.vertices;
    let mut on_valve = vec![false; v.len()];
    for (f, p) in mesh.facets.iter().zip(&mesh.patches) {
        if PatchKind::of(p) == PatchKind::ValvePlane {
            f.iter().for_each(|&i| on_valve[i as usize] = true);
        }
    }
    let valve = crate::base::geom::PointGrid::new(
        (0..v.len())
            .filter(|&i| on_valve[i])
            .map(|i| v[i])
            .collect(),
        BASE_RING_MM,
    );
    mesh.facets
        .iter()
        .zip(&mesh.patches)
        .map(|(f, p)| {
            if p.inside != Structure::Myo || p.outside.is_some() {
                return false;
            }
            let [a, b, c] = f.map(|i| v[i as usize]);
            let centre = add(add(a, b), c).map(|x| x / 3.0);
            valve.any_within(centre, BASE_RING_MM)
        })
        .collect()
}

impl SolidFace {
    /// The role of facet `f` on the myocardium's boundary: its patch's
    /// role ([`SolidFace::of`]), except that epicardial facets of the base
    /// ([`base_facets`]) are the base.
    pub fn of_facet(mesh: &ConformingMesh, f: usize) -> Option<SolidFace> {
        match SolidFace::of(&mesh.patches[f])? {
            SolidFace::Epicardium if mesh.is_epicardial_base(f) => Some(SolidFace::Base),
            role => Some(role),
        }
    }

    /// The role of patch `p` on the myocardium's boundary (None: not on it).
    pub fn of(p: &Patch) -> Option<SolidFace> {
        let other = match (p.inside, p.outside) {
            (Structure::Myo, o) => o,
            (i, Some(Structure::Myo)) => Some(i),
            _ => return None,
        };
        Some(match other {
            Some(Structure::LV) => SolidFace::LvEndocardium,
            Some(Structure::RV) => SolidFace::RvEndocardium,
            None => SolidFace::Epicardium,
            Some(_) => SolidFace::Base,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            SolidFace::LvEndocardium => "lv_endocardium",
            SolidFace::RvEndocardium => "rv_endocardium",
            SolidFace::Epicardium => "epicardium",
            SolidFace::Base => "base",
        }
    }
}

/// What a patch is, for a modeller choosing boundary conditions (reported
/// in `info.json`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PatchKind {
    /// A pool against background: the outer wall.
    Wall,
    /// A ventricle against the myocardium.
    Endocardium,
    /// The myocardium against background.
    Epicardium,
    /// A ventricle against an atrium (atrioventricular) or a great artery
    /// (semilunar): open in the fluid where the heart has that valve
    /// ([`Passages`]: in TGA the LV|PA plane, not LV|Ao).
    ValvePlane,
    /// Ventricle against ventricle or atrium against atrium: a VSD or ASD
    /// when the diagnosis has one (open in the fluid), otherwise a septum
    /// too thin to segment (closed: [`Passages`]).
    SeptalOpening,
    /// Any other two pools touching (an atrium or artery against an
    /// artery): tissue too thin to segment, closed in the fluid.
    Contact,
    /// The myocardium against an atrium or a great artery (the base).
    MyocardialBase,
}

impl PatchKind {
    pub fn of(p: &Patch) -> PatchKind {
        use Structure::{Ao, Myo, LA, LV, PA, RA, RV};
        let ventricle = |s: Structure| matches!(s, LV | RV);
        let atrium = |s: Structure| matches!(s, LA | RA);
        match (p.inside, p.outside) {
            (Myo, None) => PatchKind::Epicardium,
            (_, None) => PatchKind::Wall,
            (a, Some(Myo)) if ventricle(a) => PatchKind::Endocardium,
            (Myo, Some(_)) | (_, Some(Myo)) => PatchKind::MyocardialBase,
            (a, Some(b)) if ventricle(a) && ventricle(b) => PatchKind::SeptalOpening,
            (a, Some(b)) if atrium(a) && atrium(b) => PatchKind::SeptalOpening,
            (a, Some(b)) if ventricle(a) && (atrium(b) || matches!(b, Ao | PA)) => {
                PatchKind::ValvePlane
            }
            _ => PatchKind::Contact,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::untangle::signed_volume;

    /// Unit cubes at (x, y) in a 2 x 2 x 1 grid, each cut into six tets
    /// around its main diagonal, labelled by `label(x, y)`.
    fn cube_grid(label: impl Fn(usize, usize) -> Structure) -> ConformingMesh {
        let id = |x: usize, y: usize, z: usize| (x + 3 * y + 9 * z) as u32;
        let mut vertices = Vec::new();
        for z in 0..2 {
            for y in 0..3 {
                for x in 0..3 {
                    vertices.push([x as f64, y as f64, z as f64]);
                }
            }
        }
        let (mut tets, mut regions) = (Vec::new(), Vec::new());
        for (cx, cy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            for axes in crate::mesh::marching::AXIS_ORDERS {
                let mut p = [cx, cy, 0];
                let mut tet = [id(p[0], p[1], p[2]); 4];
                for (k, &a) in axes.iter().enumerate() {
                    p[a] += 1;
                    tet[k + 1] = id(p[0], p[1], p[2]);
                }
                let corner = |i: u32| vertices[i as usize];
                if signed_volume(tet.map(corner)) < 0.0 {
                    tet.swap(2, 3);
                }
                tets.push(tet);
                regions.push(label(cx, cy).label());
            }
        }
        ConformingMesh::from_volume(TetMesh {
            vertices,
            tets,
            regions,
        })
        .unwrap()
    }

    /// Every edge of `faces` is used exactly twice, once each way.
    fn closed_surface(faces: &[(String, Vec<[u32; 3]>)]) -> bool {
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        for t in faces.iter().flat_map(|(_, f)| f) {
            for k in 0..3 {
                *edges.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
            }
        }
        edges
            .iter()
            .all(|(&(a, b), &n)| n == 1 && edges.get(&(b, a)) == Some(&1))
    }

    #[test]
    fn closed_contacts_split_the_fluid_and_close_at_their_tips() {
        use Structure::{LA, LV, RA, RV};
        let quadrant = |x: usize, y: usize| [[LA, RA], [LV, RV]][y][x];
        for (vsd, pieces, closed, copies) in [(true, 1, 2, 2), (false, 2, 4, 6)] {
            let mut names = vec!["LV|LA".to_string(), "RV|RA".to_string()];
            if vsd {
                names.push("LV|RV".into());
            }
            let mesh = cube_grid(quadrant).with_passages(Passages::from_names(&names).unwrap());
            let fluid = domain_mesh(&mesh, Domain::Fluid).unwrap();
            assert_eq!((fluid.closed_facets, fluid.split_nodes), (closed, copies));
            assert_eq!(fluid.volume.vertices.len(), 18 + copies);
            assert!(
                closed_surface(&fluid.faces),
                "the split fluid is watertight"
            );
            let v = &fluid.volume.vertices;
            assert!(fluid.volume.signed_volumes().iter().all(|&x| x > 0.1));
            for (copy, &orig) in fluid.nodes.iter().enumerate().skip(18) {
                let d: f64 = (0..3)
                    .map(|k| (v[copy][k] - mesh.volume.vertices[orig as usize][k]).powi(2))
                    .sum();
                assert!((d.sqrt() - SPLIT_OFFSET_MM).abs() < 1e-12);
            }
            let faces: BTreeMap<_, _> = fluid.faces.iter().cloned().collect();
            // Each side of the LA|RA contact is a wall facing out of its own pool.
            for (name, sign) in [("la_ra", 1.0), ("ra_la", -1.0)] {
                assert_eq!(faces[name].len(), 2, "{name}");
                for t in &faces[name] {
                    let [a, b, c] = t.map(|i| v[i as usize]);
                    let n = crate::base::geom::cross(
                        crate::base::geom::sub(b, a),
                        crate::base::geom::sub(c, a),
                    );
                    assert!(sign * n[0] > 0.0, "{name} faces out of its pool");
                }
            }
            assert_eq!(faces.contains_key("lv_rv"), !vsd);
            assert_eq!(fluid.pieces().len(), pieces);
        }
    }

    /// Two pools meeting only along an edge (the other quadrants
    /// myocardium): two pieces of the fluid, each with its own copy of the
    /// edge's two nodes, so that no nodal unknown joins them.
    #[test]
    fn pools_meeting_at_an_edge_share_no_node_in_the_fluid() {
        use Structure::{Myo, LA, RV};
        let quadrant = |x: usize, y: usize| [[LA, Myo], [Myo, RV]][y][x];
        let mesh = cube_grid(quadrant);
        let fluid = domain_mesh(&mesh, Domain::Fluid).unwrap();
        assert_eq!(fluid.pieces().len(), 2);
        assert_eq!((fluid.closed_facets, fluid.split_nodes), (0, 2));
        let (piece, _) = fluid.piece_of_cells();
        let mut owner: HashMap<u32, usize> = HashMap::new();
        for (c, tet) in fluid.volume.tets.iter().enumerate() {
            for n in tet {
                assert_eq!(*owner.entry(*n).or_insert(piece[c]), piece[c], "node {n}");
            }
        }
        assert!(fluid.volume.signed_volumes().iter().all(|&x| x > 0.1));
    }

    #[test]
    fn a_normal_reading_opens_only_the_valves() {
        let mut r = crate::diagnose::analyse(
            &crate::labelmap::LabelMap::new([2, 2, 2], nalgebra::Matrix4::identity()),
            8.0,
        );
        r.aorta_from = vec![Structure::LV];
        r.pulmonary_from = vec![Structure::RV];
        let p = Passages::of_heart(&r);
        assert_eq!(p.names(), ["LV|LA", "LV|Ao", "RV|RA", "RV|PA"]);
    }
}
