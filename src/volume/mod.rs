//! From a label map to a volume mesh, and the gates a volume must pass.
//! - [`per_structure`]: each structure on its own: cleaned mask, level set,
//!   CGAL remeshing, TetGen volume.
//! - [`conforming`]: one conforming multi-domain mesh (CGAL Mesh_3) whose
//!   structures share their interfaces, with caps, fluid/solid domains and
//!   pinch and sliver repair.
//! - [`validate`]: the validation gates (`chdmesh validate`): closed,
//!   manifold, outward surfaces, no crossings, tet quality.

pub mod conforming;
pub mod per_structure;
pub mod validate;

use crate::base::error::{Error, Result};
use crate::mesh::io::OutputOptions;
use conforming::VolumeKind;

/// Every export that `outputs` asks for can be made from what the run
/// builds (`None`: surfaces only), or the error names the first that
/// cannot. Checked before any work, by `mesh`, `generate` and sweeps alike,
/// so no export is skipped without a word.
pub fn check_exports(outputs: &OutputOptions, builds: Option<VolumeKind>) -> Result<()> {
    let builds_text = match builds {
        None => "surfaces only",
        Some(VolumeKind::PerStructure) => "per-structure volumes",
        Some(VolumeKind::Conforming) => return Ok(()),
    };
    let conforming = "the conforming volume";
    let needs = [
        (outputs.svmp && builds.is_none(), "svmp", "a volume"),
        (outputs.gmsh, "gmsh", conforming),
        (outputs.fibres, "fibres", conforming),
        (outputs.opencarp, "opencarp", conforming),
    ];
    match needs.into_iter().find(|n| n.0) {
        Some((_, export, needs)) => Err(Error::ExportNeedsVolume {
            export,
            needs,
            builds: builds_text,
        }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every combination of the five exports against each volume: the
    /// refusals are exactly the exports that volume cannot give.
    #[test]
    fn exports_are_refused_exactly_where_the_volume_cannot_give_them() {
        for bits in 0..32u32 {
            let o = OutputOptions {
                stl: bits & 1 != 0,
                svmp: bits & 2 != 0,
                gmsh: bits & 4 != 0,
                fibres: bits & 8 != 0,
                opencarp: bits & 16 != 0,
                ..Default::default()
            };
            let needs_conforming = o.gmsh || o.fibres || o.opencarp;
            assert!(check_exports(&o, Some(VolumeKind::Conforming)).is_ok());
            let per = check_exports(&o, Some(VolumeKind::PerStructure));
            assert_eq!(per.is_err(), needs_conforming, "{o:?}");
            let surfaces = check_exports(&o, None);
            assert_eq!(surfaces.is_err(), needs_conforming || o.svmp, "{o:?}");
            if let Err(Error::ExportNeedsVolume { export, builds, .. }) = surfaces {
                assert_eq!(builds, "surfaces only");
                let asked = [
                    ("svmp", o.svmp),
                    ("gmsh", o.gmsh),
                    ("fibres", o.fibres),
                    ("opencarp", o.opencarp),
                ];
                assert!(
                    asked.contains(&(export, true)),
                    "{export} was not asked for"
                );
            }
        }
    }
}
