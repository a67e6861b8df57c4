//! svMultiPhysics inputs of a conforming mesh (`svmp/`), beside the
//! per-structure folders of [`crate::export::write_svmp`]:
//! - `fluid/` and `solid/`: mesh-complete folders of the two domains
//!   ([`crate::volume::conforming::domains`]), face files named as there;
//! - with fibres, `solid/fibre.vtu`, `sheet.vtu`, `normal.vtu`: the solid mesh with the
//!   per-element `FIB_DIR` (Float64x3) of one fibre family each, in the
//!   solid's element order, for `<Fiber_direction_file_path>`;
//! - `domains.vtu`: the whole volume with cell `DOMAIN_ID` (1 fluid, 2
//!   solid) for `<Domain_file_path>` (the older solver; the new one
//!   rejects it and takes one `<Domain>` per mesh);
//! - `solver.xml`: a commented example input naming every face, the caps
//!   with inflow or outflow conditions.

use std::path::{Path, PathBuf};

use crate::base::error::{Error, Result};
use crate::export::fibres::Fibres;
use crate::mesh::io::{write_vtu_with, VolumeArrays};
use crate::volume::conforming::caps::{Cap, Flow};
use crate::volume::conforming::domains::{domain_mesh, Domain, DomainMesh};
use crate::volume::conforming::ConformingMesh;

/// Writes the files above into `dir` (created); returns what it wrote.
pub fn write_svmp_domains(
    dir: &Path,
    mesh: &ConformingMesh,
    fibres: Option<&Fibres>,
) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut written = Vec::new();
    let mut names = Vec::new();
    for domain in [Domain::Fluid, Domain::Solid] {
        let Some(d) = domain_mesh(mesh, domain) else {
            continue;
        };
        let folder = dir.join(domain.name());
        crate::export::mesh_complete::write_mesh_complete(&folder, &d.volume, &d.face_surfaces())?;
        written.push(folder.clone());
        if let (Domain::Solid, Some(f)) = (domain, fibres) {
            written.extend(write_fibre_families(&folder, &d, f)?);
        }
        names.push((
            domain,
            d.faces.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>(),
        ));
    }
    let ids = mesh
        .volume
        .regions
        .iter()
        .map(|&r| crate::base::anatomy::Structure::from_label(r).map_or(0, |s| Domain::of(s).id()))
        .collect();
    let f = dir.join("domains.vtu");
    let arrays = VolumeArrays {
        cell_ints: vec![("DOMAIN_ID".into(), ids)],
        ..VolumeArrays::default()
    };
    write_vtu_with(&f, &mesh.volume, &arrays)?;
    written.push(f);
    let f = dir.join("solver.xml");
    crate::base::fsutil::write_atomic(
        &f,
        example_input(&names, &mesh.caps, fibres.is_some()).as_bytes(),
    )?;
    written.push(f);
    Ok(written)
}

/// The body of a fluid face's `<Add_BC>`: by its cap's flow, else a wall.
fn fluid_bc(face: &str, caps: &[Cap]) -> &'static str {
    let flow = caps
        .iter()
        .find(|c| c.name.to_lowercase() == face)
        .map(|c| c.id.vessel.flow());
    match flow {
        Some(Flow::Inflow) => {
            "      <!-- inflow (venous return): flux in mL/s (cgs), negative = into the domain -->\n      \
             <Type> Dir </Type>\n      <Time_dependence> Steady </Time_dependence>\n      \
             <Value> -10.0 </Value>\n      <Profile> Parabolic </Profile>\n      \
             <Impose_flux> true </Impose_flux>\n"
        }
        Some(Flow::Outflow) => {
            "      <!-- outflow (artery): a resistance, dyn s/cm^5 -->\n      \
             <Type> Neu </Type>\n      <Time_dependence> Resistance </Time_dependence>\n      \
             <Value> 1000.0 </Value>\n"
        }
        None => "      <Type> Dir </Type>\n      <Value> 0.0 </Value>\n",
    }
}

fn write_fibre_families(
    folder: &Path,
    solid: &DomainMesh,
    fibres: &Fibres,
) -> Result<Vec<PathBuf>> {
    if fibres.cells != solid.cells {
        return Err(Error::Invalid(format!(
            "{}: the fibres are not on the solid's cells",
            folder.display()
        )));
    }
    let mut written = Vec::new();
    for (name, directions) in [
        ("fibre", &fibres.fibre),
        ("sheet", &fibres.sheet),
        ("normal", &fibres.normal),
    ] {
        let f = folder.join(format!("{name}.vtu"));
        let arrays = VolumeArrays {
            cell_vectors: vec![("FIB_DIR".into(), directions.clone())],
            ..VolumeArrays::default()
        };
        write_vtu_with(&f, &solid.volume, &arrays)?;
        written.push(f);
    }
    Ok(written)
}

/// A commented svMultiPhysics input that loads both domains and names
/// every face: the fluid's venous caps as inflow, arterial caps as outflow,
/// the rest as no-slip walls; the solid's fibres and its faces.
fn example_input(domains: &[(Domain, Vec<String>)], caps: &[Cap], with_fibres: bool) -> String {
    let mut s = String::from(
        "<?xml version=\"1.0\" encoding=\"UTF-8\" ?>\n\
         <!-- Written by chdmesh: an example, not a tuned simulation. Mesh units are mm\n     \
         (Mesh_scale_factor 0.1 gives cm). Venous caps are inflows (a steady\n     \
         parabolic flux as a placeholder: give each its waveform), arterial caps\n     \
         outflows (a resistance as a placeholder: tune it or couple an RCR), every\n     \
         other fluid face a no-slip wall. Add <GeneralSimulationParameters>\n     \
         before solving. -->\n\
         <svMultiPhysicsFile version=\"0.1\">\n",
    );
    for (domain, faces) in domains {
        let name = domain.name();
        s += &format!("  <Add_mesh name=\"{name}\">\n");
        s += &format!("    <Mesh_file_path> {name}/mesh-complete.mesh.vtu </Mesh_file_path>\n");
        for face in faces {
            s += &format!(
                "    <Add_face name=\"{face}\">\n      <Face_file_path> {name}/mesh-surfaces/{face}.vtp </Face_file_path>\n    </Add_face>\n"
            );
        }
        s += &format!("    <Domain> {} </Domain>\n", domain.id());
        if *domain == Domain::Solid && with_fibres {
            for family in ["fibre", "sheet"] {
                s += &format!(
                    "    <Fiber_direction_file_path> {name}/{family}.vtu </Fiber_direction_file_path>\n"
                );
            }
        }
        s += "    <Mesh_scale_factor> 0.1 </Mesh_scale_factor>\n  </Add_mesh>\n";
    }
    if let Some((_, faces)) = domains.iter().find(|(d, _)| *d == Domain::Fluid) {
        s += "  <!-- Blood in cgs units; fluid walls: no slip. -->\n  <Add_equation type=\"fluid\">\n    \
              <Domain id=\"1\">\n      <Equation> fluid </Equation>\n      <Density> 1.06 </Density>\n      \
              <Viscosity model=\"Constant\"> <Value> 0.04 </Value> </Viscosity>\n    </Domain>\n";
        for face in faces {
            s += &format!(
                "    <Add_BC name=\"{face}\">\n{}    </Add_BC>\n",
                fluid_bc(face, caps)
            );
        }
        s += "  </Add_equation>\n";
    }
    s += "</svMultiPhysicsFile>\n";
    s
}
