//! The fluid's connected regions and the caps through which each can take
//! and give blood. A CFD model needs, in every region, at least one inflow
//! and one outflow cap: a region without an inflow has nothing to drive
//! it, one without an outflow conserves no mass under inflow conditions.
//! [`flow_gate_failures`] says which region lacks what.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use super::{domain_mesh, Domain, DomainMesh};
use crate::base::anatomy::Structure;
use crate::mesh::{face_components, face_neighbours, face_opposite, NO_CELL};
use crate::volume::conforming::caps::Flow;
use crate::volume::conforming::ConformingMesh;

/// One connected piece of the fluid (cells joined through faces, after the
/// closed contacts are cut open), largest first.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FluidRegion {
    pub structures: Vec<Structure>,
    pub cells: usize,
    /// Names of the inflow (venous) and outflow (arterial) caps on it.
    pub inflow: Vec<String>,
    pub outflow: Vec<String>,
}

impl FluidRegion {
    /// `LA, LV, Ao`.
    pub fn structure_names(&self) -> String {
        let names: Vec<&str> = self.structures.iter().map(|s| s.name()).collect();
        names.join(", ")
    }
}

impl DomainMesh {
    /// Each cell's piece (cells joined through shared faces), numbered
    /// largest first (ties: by the cells' structures), and each piece's
    /// structures and cell count.
    pub(super) fn piece_of_cells(&self) -> (Vec<usize>, Vec<(Vec<Structure>, usize)>) {
        let roots = face_components(&self.volume.tets);
        let mut members: HashMap<usize, (Vec<Structure>, usize)> = HashMap::new();
        for (c, &r) in roots.iter().enumerate() {
            let m = members.entry(r).or_default();
            if let Some(s) = Structure::from_label(self.volume.regions[c]) {
                if let Err(at) = m.0.binary_search(&s) {
                    m.0.insert(at, s);
                }
            }
            m.1 += 1;
        }
        let mut order: Vec<(usize, Vec<Structure>, usize)> =
            members.into_iter().map(|(r, (s, n))| (r, s, n)).collect();
        order.sort_by(|a, b| b.2.cmp(&a.2).then(a.1.cmp(&b.1)).then(a.0.cmp(&b.0)));
        let rank: HashMap<usize, usize> = order.iter().enumerate().map(|(i, o)| (o.0, i)).collect();
        let pieces = order.into_iter().map(|(_, s, n)| (s, n)).collect();
        (roots.iter().map(|r| rank[r]).collect(), pieces)
    }
}

/// The fluid's regions of `mesh` with their caps (empty without fluid).
pub fn fluid_regions(mesh: &ConformingMesh) -> Vec<FluidRegion> {
    let Some(fluid) = domain_mesh(mesh, Domain::Fluid) else {
        return Vec::new();
    };
    let (piece, pieces) = fluid.piece_of_cells();
    let mut regions: Vec<FluidRegion> = pieces
        .into_iter()
        .map(|(structures, cells)| FluidRegion {
            structures,
            cells,
            inflow: Vec::new(),
            outflow: Vec::new(),
        })
        .collect();
    let cell_of_face = boundary_cells(&fluid.volume.tets);
    for cap in &mesh.caps {
        let face = cap.name.to_lowercase();
        let Some((_, triangles)) = fluid.faces.iter().find(|(n, _)| *n == face) else {
            continue;
        };
        let Some(&cell) = triangles
            .first()
            .and_then(|t| cell_of_face.get(&sorted(*t)))
        else {
            continue;
        };
        let region = &mut regions[piece[cell as usize]];
        match cap.id.vessel.flow() {
            Flow::Inflow => region.inflow.push(cap.name.clone()),
            Flow::Outflow => region.outflow.push(cap.name.clone()),
        }
    }
    regions
}

fn sorted(mut t: [u32; 3]) -> [u32; 3] {
    t.sort_unstable();
    t
}

/// The cell of each face that belongs to one cell only (sorted nodes).
fn boundary_cells(tets: &[[u32; 4]]) -> HashMap<[u32; 3], u32> {
    let mut out = HashMap::new();
    for (c, (tet, across)) in tets.iter().zip(face_neighbours(tets)).enumerate() {
        for k in (0..4).filter(|&k| across[k] == NO_CELL) {
            out.insert(sorted(face_opposite(tet, k)), c as u32);
        }
    }
    out
}

/// What each region lacks for a CFD model (module docs): one line per
/// region without an inflow or an outflow cap, naming its structures and
/// the caps it has; empty when every region can carry flow. A mesh without
/// fluid lacks everything.
pub fn flow_gate_failures(regions: &[FluidRegion]) -> Vec<String> {
    if regions.is_empty() {
        return vec!["the mesh has no fluid".into()];
    }
    regions
        .iter()
        .filter_map(|r| {
            let lacks = match (r.inflow.is_empty(), r.outflow.is_empty()) {
                (false, false) => return None,
                (true, true) => "no inflow and no outflow cap",
                (true, false) => "no inflow cap",
                (false, true) => "no outflow cap",
            };
            let caps: Vec<&str> = r
                .inflow
                .iter()
                .chain(&r.outflow)
                .map(String::as_str)
                .collect();
            let has = if caps.is_empty() {
                String::new()
            } else {
                format!(" (it has {})", caps.join(", "))
            };
            Some(format!(
                "the fluid region of {} has {lacks}{has}",
                r.structure_names()
            ))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn region(structures: &[Structure], inflow: &[&str], outflow: &[&str]) -> FluidRegion {
        FluidRegion {
            structures: structures.to_vec(),
            cells: 10,
            inflow: inflow.iter().map(|s| s.to_string()).collect(),
            outflow: outflow.iter().map(|s| s.to_string()).collect(),
        }
    }

    #[test]
    fn the_flow_gate_names_each_region_and_what_it_lacks() {
        use Structure::{Ao, LA, LV, PA, RA, RV};
        let both = region(&[RV, RA, PA], &["SVC"], &["PA_left"]);
        assert!(flow_gate_failures(std::slice::from_ref(&both)).is_empty());
        let lacks = flow_gate_failures(&[
            both,
            region(&[LV, LA, Ao], &[], &["Ao_outlet"]),
            region(&[PA], &["PDA"], &[]),
            region(&[RA], &[], &[]),
        ]);
        assert_eq!(
            lacks,
            [
                "the fluid region of LV, LA, Ao has no inflow cap (it has Ao_outlet)",
                "the fluid region of PA has no outflow cap (it has PDA)",
                "the fluid region of RA has no inflow and no outflow cap",
            ]
        );
        assert_eq!(flow_gate_failures(&[]), ["the mesh has no fluid"]);
    }
}
