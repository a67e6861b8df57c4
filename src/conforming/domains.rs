//! Fluid and solid domains of a conforming mesh: the fluid is every blood
//! pool together (LV, RV, LA, RA, Ao, PA; a VSD or ASD is an open passage
//! inside it), the solid the myocardium. They share the interface nodes.
//!
//! Known limit: every interface between two pools is open inside the
//! fluid, the valve planes and defects as they should be, but also contacts
//! that are tissue too thin to segment (the real CT map has LA|RA, RA|Ao and
//! Ao|PA); a flow solver would see those as shunts. [`PatchKind`] marks
//! them in `info.json`'s patches; splitting the fluid along them (duplicated
//! nodes, a wall face on each side) is still to do.
//! Each domain's boundary is split into named faces, oriented out of the
//! domain:
//! - fluid: one face per vessel cap (`ao_outlet`, `svc`, `rspv`: inflow or
//!   outflow, [`crate::conforming::caps`]) and one per patch with fluid on
//!   one side only, named after it in lower case (`lv_myo` the LV
//!   endocardium, `ao_background` the aortic wall without its caps);
//! - solid: `lv_endocardium` (Myo|LV), `rv_endocardium` (Myo|RV),
//!   `epicardium` (Myo|background) and `base` (Myo against an atrium or a
//!   great artery), the names svMultiPhysics' fibre generator uses.

use std::collections::BTreeMap;

use crate::anatomy::Structure;
use crate::conforming::{ConformingMesh, Patch};
use crate::mesh::{TetMesh, TriMesh};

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
/// those cells in the whole volume, and its named boundary faces (over the
/// volume's vertices; [`crate::svmp`] maps them by coordinates).
pub struct DomainMesh {
    pub volume: TetMesh,
    /// The whole volume's index of each cell and of each node.
    pub cells: Vec<u32>,
    pub nodes: Vec<u32>,
    pub faces: Vec<(String, TriMesh)>,
}

/// `domain` of `mesh`, or None when it has no cells.
pub fn domain_mesh(mesh: &ConformingMesh, domain: Domain) -> Option<DomainMesh> {
    let v = &mesh.volume;
    let cells: Vec<u32> = (0..v.tets.len() as u32)
        .filter(|&t| {
            Structure::from_label(v.regions[t as usize]).is_some_and(|s| Domain::of(s) == domain)
        })
        .collect();
    if cells.is_empty() {
        return None;
    }
    let mut map = vec![u32::MAX; v.vertices.len()];
    let mut nodes = Vec::new();
    let mut tets = Vec::with_capacity(cells.len());
    for &t in &cells {
        tets.push(v.tets[t as usize].map(|i| {
            if map[i as usize] == u32::MAX {
                map[i as usize] = nodes.len() as u32;
                nodes.push(i);
            }
            map[i as usize]
        }));
    }
    let vertices = nodes.iter().map(|&i| v.vertices[i as usize]).collect();
    let regions = cells.iter().map(|&t| v.regions[t as usize]).collect();
    let faces = boundary_faces(mesh, domain)
        .into_iter()
        .map(|(name, triangles)| {
            let surface = TriMesh {
                vertices: v.vertices.clone(),
                labels: vec![0; triangles.len()],
                triangles,
            };
            (name, crate::conforming::compact(&surface))
        })
        .collect();
    Some(DomainMesh {
        volume: TetMesh {
            vertices,
            tets,
            regions,
        },
        cells,
        nodes,
        faces,
    })
}

/// The named faces of `domain`'s boundary (module docs), in name order,
/// each triangle oriented out of the domain.
pub fn boundary_faces(mesh: &ConformingMesh, domain: Domain) -> BTreeMap<String, Vec<[u32; 3]>> {
    let mut faces: BTreeMap<String, Vec<[u32; 3]>> = BTreeMap::new();
    for (i, (f, p)) in mesh.facets.iter().zip(&mesh.patches).enumerate() {
        let (inside, outside) = (domain.contains(Some(p.inside)), domain.contains(p.outside));
        if inside == outside {
            continue;
        }
        let oriented = if inside { *f } else { [f[0], f[2], f[1]] };
        faces
            .entry(face_name(mesh, i, domain))
            .or_default()
            .push(oriented);
    }
    faces
}

/// A cap's name, a solid face's role, else the patch's key, in lower case.
fn face_name(mesh: &ConformingMesh, f: usize, domain: Domain) -> String {
    match (domain, SolidFace::of(&mesh.patches[f])) {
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

impl SolidFace {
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
    /// (semilunar): open in the fluid.
    ValvePlane,
    /// Ventricle against ventricle or atrium against atrium: a VSD or ASD
    /// when the diagnosis has one, otherwise a septum too thin to segment.
    SeptalOpening,
    /// Any other two pools touching (an atrium or artery against an
    /// artery): tissue too thin to segment, open in today's fluid domain.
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
