//! The validation stage as a gate: per structure, intersecting face pairs
//! within it (the paper's measure) and between every two structures (counted
//! separately: separately extracted surfaces of touching structures cross),
//! manifoldness and closedness, and optionally a TetGen tetrahedralisation
//! with Jacobian and dihedral statistics. Gates decide the exit status.

use serde::Serialize;
use std::time::Instant;

use crate::base::anatomy::Structure;
use crate::base::error::{Error, Result};
use crate::ffi::tetgen::{self, TetOptions};
use crate::mesh::quality::{self, QualityStats};
use crate::mesh::TriMesh;

/// Which library finds the intersecting face pairs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Engine {
    Cgal,
    Tetgen,
}

impl std::str::FromStr for Engine {
    type Err = crate::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "cgal" => Ok(Engine::Cgal),
            "tetgen" => Ok(Engine::Tetgen),
            _ => Err(crate::Error::Parse(format!(
                "unknown engine '{s}' (expected cgal or tetgen)"
            ))),
        }
    }
}

/// Gates and options.
#[derive(Clone, Debug)]
pub struct ValidateOptions {
    pub engine: Engine,
    /// Most intersecting face pairs allowed within any one structure (default 0).
    pub max_within: usize,
    /// Most pairs allowed between any two structures; `None`: reported, not gated.
    pub max_between: Option<usize>,
    /// Tetrahedralise each structure (TetGen, surface kept) and report quality.
    pub tetrahedralize: bool,
    pub tet_options: TetOptions,
    /// Smallest scaled Jacobian allowed (implies `tetrahedralize`).
    pub min_scaled_jacobian: Option<f64>,
}

impl Default for ValidateOptions {
    fn default() -> Self {
        ValidateOptions {
            engine: Engine::Cgal,
            max_within: 0,
            max_between: None,
            tetrahedralize: false,
            tet_options: TetOptions {
                quality_radius_edge: Some(1.414),
                ..TetOptions::default()
            },
            min_scaled_jacobian: None,
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct TetReport {
    pub switches: String,
    pub seconds: f64,
    pub quality: QualityStats,
}

#[derive(Clone, Debug, Serialize)]
pub struct StructureReport {
    pub label: u8,
    pub name: String,
    pub vertices: usize,
    pub faces: usize,
    pub closed: bool,
    pub edge_manifold: bool,
    pub consistently_oriented: bool,
    pub outward: bool,
    pub euler_characteristic: i64,
    pub components: usize,
    pub volume_ml: f64,
    pub intersecting_pairs: usize,
    pub faces_involved: usize,
    pub tetrahedralization: Option<TetReport>,
    /// Errors of a stage that could not run (e.g. TetGen failed); they fail the gate.
    pub errors: Vec<String>,
}

impl StructureReport {
    /// The surface's genus (summed over its components, `(2 c - chi) / 2`):
    /// 0 for a structure bounded by spheres; a perforated wall adds one per
    /// hole. `None` unless the surface is closed and edge-manifold.
    pub fn genus(&self) -> Option<u32> {
        let twice = 2 * self.components as i64 - self.euler_characteristic;
        (self.closed && self.edge_manifold && twice >= 0 && twice % 2 == 0)
            .then_some((twice / 2) as u32)
    }
}

#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct PairReport {
    pub a: String,
    pub b: String,
    pub intersecting_pairs: usize,
    pub faces_involved: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct Gate {
    pub name: String,
    pub passed: bool,
    pub detail: String,
}

#[derive(Clone, Debug, Serialize)]
pub struct ValidationReport {
    pub file: String,
    pub engine: Engine,
    pub structures: Vec<StructureReport>,
    pub between: Vec<PairReport>,
    pub gates: Vec<Gate>,
    pub passed: bool,
    pub seconds: f64,
    /// The volume and patch complex of a conforming mesh (absent for
    /// separately meshed structures).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub conforming: Option<ConformingReport>,
}

/// What [`validate_conforming`] adds: the cells' quality and the crossings
/// of the patch complex (faces that meet elsewhere than in what they share).
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct ConformingReport {
    pub quality: QualityStats,
    pub inverted_tets: usize,
    pub complex_faces: usize,
    pub complex_crossings: usize,
}

/// Validates a conforming mesh: each structure's closed surface (its
/// patches) as in [`validate_surface`], crossings between structures from
/// the patch complex (shared faces, edges and vertices are not crossings),
/// and gates on 0 crossings and 0 inverted tets.
pub fn validate_conforming(
    file: &str,
    mesh: &crate::volume::conforming::ConformingMesh,
    opts: &ValidateOptions,
) -> Result<ValidationReport> {
    let t = Instant::now();
    let crossings = crate::ffi::cgal::complex_intersections(&mesh.complex())?;
    let between = crossings_by_pair(mesh, &crossings);
    let structures: Vec<StructureReport> = mesh
        .structures()
        .iter()
        .map(|s| conforming_structure_report(*s, &mesh.structure_surface(*s), &between))
        .collect();
    let quality = quality::quality_stats(&mesh.volume.vertices, &mesh.volume.tets);
    let report = ConformingReport {
        inverted_tets: quality.non_positive_volumes,
        quality,
        complex_faces: mesh.facets.len(),
        complex_crossings: crossings.len(),
    };
    let mut gates: Vec<Gate> = structures
        .iter()
        .map(|s| Gate {
            name: format!("{}: closed, oriented, manifold", s.name),
            passed: s.closed && s.consistently_oriented && s.edge_manifold,
            detail: format!(
                "closed {}, oriented {}, edge-manifold {}",
                s.closed, s.consistently_oriented, s.edge_manifold
            ),
        })
        .collect();
    gates.push(Gate {
        name: "patch complex: 0 crossings".into(),
        passed: report.complex_crossings == 0,
        detail: format!(
            "{} of {} faces' pairs",
            report.complex_crossings, report.complex_faces
        ),
    });
    if !mesh.volume.tets.is_empty() {
        gates.push(Gate {
            name: "volume: 0 inverted tets".into(),
            passed: report.inverted_tets == 0,
            detail: format!("{} of {} tets", report.inverted_tets, report.quality.tets),
        });
    }
    Ok(ValidationReport {
        file: file.to_string(),
        engine: opts.engine,
        passed: gates.iter().all(|g| g.passed),
        structures,
        between,
        gates,
        seconds: t.elapsed().as_secs_f64(),
        conforming: Some(report),
    })
}

/// A structure of a conforming mesh: its closed surface's invariants, and
/// its crossings from the complex (every face of every structure is in the
/// complex, so the complex's crossings include those within a structure).
/// The mesher repairs the places where a structure's cells meet only along
/// an edge or at a vertex ([`crate::volume::conforming::repair_pinches`]), so each
/// surface must be a closed, oriented 2-manifold.
fn conforming_structure_report(
    s: Structure,
    mesh: &TriMesh,
    between: &[PairReport],
) -> StructureReport {
    let own = between.iter().find(|p| p.a == s.name() && p.b == s.name());
    StructureReport {
        intersecting_pairs: own.map_or(0, |p| p.intersecting_pairs),
        faces_involved: own.map_or(0, |p| p.faces_involved),
        ..surface_invariants(s.label(), mesh)
    }
}

/// Crossings of the complex counted per pair of structures (the inside
/// structures of the two faces; a pair within one structure is listed with
/// itself).
fn crossings_by_pair(
    mesh: &crate::volume::conforming::ConformingMesh,
    crossings: &[(u32, u32)],
) -> Vec<PairReport> {
    let mut by: std::collections::BTreeMap<(u8, u8), Vec<(u32, u32)>> = Default::default();
    for &(f, g) in crossings {
        let (a, b) = (
            mesh.patches[f as usize].inside.label(),
            mesh.patches[g as usize].inside.label(),
        );
        by.entry((a.min(b), a.max(b))).or_default().push((f, g));
    }
    by.into_iter()
        .map(|((a, b), p)| PairReport {
            a: label_name(a),
            b: label_name(b),
            intersecting_pairs: p.len(),
            faces_involved: distinct_faces(&p, |&(x, y)| [Some(x), Some(y)]),
        })
        .collect()
}

/// Display name of a face label.
pub fn label_name(label: u8) -> String {
    Structure::from_label(label).map_or_else(
        || {
            if label == 0 {
                "surface".into()
            } else {
                format!("region{label}")
            }
        },
        |s| s.name().into(),
    )
}

fn distinct_faces(pairs: &[(u32, u32)], side: impl Fn(&(u32, u32)) -> [Option<u32>; 2]) -> usize {
    let mut f: Vec<u32> = pairs.iter().flat_map(side).flatten().collect();
    f.sort_unstable();
    f.dedup();
    f.len()
}

/// Intersecting face pairs within one closed surface.
pub fn self_intersections(mesh: &TriMesh, engine: Engine) -> Result<Vec<(u32, u32)>> {
    match engine {
        Engine::Cgal => crate::ffi::cgal::self_intersections(mesh),
        Engine::Tetgen => tetgen::self_intersections(&mesh.vertices, &mesh.triangles),
    }
}

fn structure_report(label: u8, mesh: &TriMesh, opts: &ValidateOptions) -> StructureReport {
    let mut errors = Vec::new();
    let (pairs, involved) = match self_intersections(mesh, opts.engine) {
        Ok(p) => (p.len(), distinct_faces(&p, |&(a, b)| [Some(a), Some(b)])),
        Err(e) => {
            errors.push(format!("intersection test failed: {e}"));
            (0, 0)
        }
    };
    let tetrahedralization =
        (opts.tetrahedralize || opts.min_scaled_jacobian.is_some()).then(|| {
            let t = Instant::now();
            let switches = opts.tet_options.switches().unwrap_or_default();
            match tetgen::tetrahedralize(&mesh.vertices, &mesh.triangles, &opts.tet_options) {
                Ok(tets) => Some(TetReport {
                    switches,
                    seconds: t.elapsed().as_secs_f64(),
                    quality: quality::quality_stats(&tets.vertices, &tets.tets),
                }),
                Err(e) => {
                    errors.push(format!("tetrahedralisation failed: {e}"));
                    None
                }
            }
        });
    StructureReport {
        intersecting_pairs: pairs,
        faces_involved: involved,
        tetrahedralization: tetrahedralization.flatten(),
        errors,
        ..surface_invariants(label, mesh)
    }
}

/// A closed surface's invariants, with no intersection test, no
/// tetrahedralisation and no error yet.
fn surface_invariants(label: u8, mesh: &TriMesh) -> StructureReport {
    StructureReport {
        label,
        name: label_name(label),
        vertices: mesh.vertices.len(),
        faces: mesh.triangles.len(),
        closed: mesh.is_closed(),
        edge_manifold: mesh.edge_manifold(),
        consistently_oriented: mesh.consistently_oriented(),
        outward: mesh.is_outward(),
        euler_characteristic: mesh.euler_characteristic(),
        components: mesh.connected_components().1,
        volume_ml: mesh.signed_volume() / 1000.0,
        intersecting_pairs: 0,
        faces_involved: 0,
        tetrahedralization: None,
        errors: Vec::new(),
    }
}

fn pair_report(a: (u8, &TriMesh), b: (u8, &TriMesh)) -> Result<PairReport> {
    let pairs = crate::ffi::cgal::intersecting_pairs_between(a.1, b.1)?;
    let fa = distinct_faces(&pairs, |&(x, _)| [Some(x), None]);
    let fb = distinct_faces(&pairs, |&(_, y)| [Some(y), None]);
    Ok(PairReport {
        a: label_name(a.0),
        b: label_name(b.0),
        intersecting_pairs: pairs.len(),
        faces_involved: fa + fb,
    })
}

/// The flow gate's name in reports.
pub const FLOW_GATE: &str = "every fluid region has an inflow and an outflow cap";

/// The flow gate of a conforming mesh meant for CFD (svMultiPhysics or
/// Gmsh exports): every connected fluid region has an inflow and an
/// outflow cap ([`crate::volume::conforming::domains::flow_gate_failures`]).
pub fn flow_gate(mesh: &crate::volume::conforming::ConformingMesh) -> Gate {
    flow_gate_of(&crate::volume::conforming::domains::fluid_regions(mesh))
}

/// The flow gate on the fluid's regions.
pub fn flow_gate_of(regions: &[crate::volume::conforming::domains::FluidRegion]) -> Gate {
    let failures = crate::volume::conforming::domains::flow_gate_failures(regions);
    Gate {
        name: FLOW_GATE.into(),
        passed: failures.is_empty(),
        detail: if failures.is_empty() {
            format!("{} region(s)", regions.len())
        } else {
            failures.join("; ")
        },
    }
}

/// "gate: what fails" when the regions fail the flow gate.
pub fn flow_gate_failure(
    regions: &[crate::volume::conforming::domains::FluidRegion],
) -> Option<String> {
    let g = flow_gate_of(regions);
    (!g.passed).then(|| format!("{}: {}", g.name, g.detail))
}

fn gates(
    structures: &[StructureReport],
    between: &[PairReport],
    opts: &ValidateOptions,
) -> Vec<Gate> {
    let mut g = Vec::new();
    for s in structures {
        let topo_ok = s.closed && s.edge_manifold && s.consistently_oriented;
        g.push(Gate {
            name: format!("{}: closed, manifold, oriented", s.name),
            passed: topo_ok,
            detail: format!(
                "closed {}, edge-manifold {}, oriented {}",
                s.closed, s.edge_manifold, s.consistently_oriented
            ),
        });
        g.push(Gate {
            name: format!("{}: intersections within <= {}", s.name, opts.max_within),
            passed: s.errors.is_empty() && s.intersecting_pairs <= opts.max_within,
            detail: if s.errors.is_empty() {
                format!("{} pairs", s.intersecting_pairs)
            } else {
                s.errors.join("; ")
            },
        });
        if let Some(min) = opts.min_scaled_jacobian {
            let got = s
                .tetrahedralization
                .as_ref()
                .map(|t| t.quality.scaled_jacobian.min);
            g.push(Gate {
                name: format!("{}: scaled Jacobian >= {min}", s.name),
                passed: got.is_some_and(|v| v >= min),
                detail: got.map_or("no tetrahedralisation".into(), |v| format!("min {v:.4}")),
            });
        }
    }
    if let Some(max) = opts.max_between {
        for p in between {
            g.push(Gate {
                name: format!("{}-{}: intersections between <= {max}", p.a, p.b),
                passed: p.intersecting_pairs <= max,
                detail: format!("{} pairs", p.intersecting_pairs),
            });
        }
    }
    g
}

/// Coordinates beyond this (mm, a kilometre) are not an anatomy: volumes
/// and intersection tests on them overflow.
pub const MAX_COORDINATE_MM: f64 = 1e6;

/// Every coordinate finite and within [`MAX_COORDINATE_MM`].
fn check_coordinates(file: &str, vertices: &[[f64; 3]]) -> Result<()> {
    match vertices
        .iter()
        .flatten()
        .find(|x| !(x.is_finite() && x.abs() <= MAX_COORDINATE_MM))
    {
        Some(x) => Err(Error::Invalid(format!(
            "{file}: a coordinate is {x} mm, beyond {MAX_COORDINATE_MM} mm: not an anatomy in mm (wrong units or a corrupt file)"
        ))),
        None => Ok(()),
    }
}

/// Validates a file as what it holds: a conforming mesh's patch complex
/// (`surfaces.vtp`: each structure's closed surface assembled from the
/// patches on both its sides, and 0 crossings in the complex) or its volume
/// (`volume.vtu` whose structures share interfaces: those gates and 0
/// inverted tets); otherwise a labelled surface, or a volume's boundary per
/// region, by [`validate_surface`].
pub fn validate_file(
    path: &std::path::Path,
    convention: crate::base::anatomy::LabelConvention,
    opts: &ValidateOptions,
) -> Result<ValidationReport> {
    use crate::mesh::io;
    use crate::volume::conforming::{ConformingMesh, Patch};
    let name = path.display().to_string();
    if let Some((complex, outside)) = io::read_patch_complex(path)? {
        check_coordinates(&name, &complex.vertices)?;
        let patches = complex
            .labels
            .iter()
            .zip(&outside)
            .map(|(&i, &o)| {
                Ok(Patch {
                    inside: Structure::from_label(i).ok_or_else(|| {
                        Error::format(path, format!("StructureId {i} is not a structure"))
                    })?,
                    outside: Structure::from_label(o),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let mesh = ConformingMesh::from_complex(complex.vertices, complex.triangles, patches);
        return validate_conforming(&name, &mesh, opts);
    }
    if io::ext_of(path) == "vtu" {
        if let Ok(v) = io::read_volume(path) {
            check_coordinates(&name, &v.vertices)?;
            let boundary = boundary_surface(&v);
            if let Ok(mesh) = ConformingMesh::from_volume(v) {
                if mesh.patches.iter().any(|p| p.outside.is_some()) {
                    return validate_conforming(&name, &mesh, opts);
                }
            }
            return validate_nonempty(path, &boundary, opts);
        }
    }
    validate_nonempty(path, &io::read_surface(path, convention)?, opts)
}

fn validate_nonempty(
    path: &std::path::Path,
    surface: &TriMesh,
    opts: &ValidateOptions,
) -> Result<ValidationReport> {
    if surface.triangles.is_empty() {
        return Err(Error::format(path, "the file holds no triangles"));
    }
    validate_surface(&path.display().to_string(), surface, opts)
}

/// Validates a labelled surface (one closed surface per label).
pub fn validate_surface(
    file: &str,
    mesh: &TriMesh,
    opts: &ValidateOptions,
) -> Result<ValidationReport> {
    check_coordinates(file, &mesh.vertices)?;
    let t = Instant::now();
    let labels = mesh.label_set();
    let parts: Vec<(u8, TriMesh)> = labels.iter().map(|&l| (l, mesh.submesh(l))).collect();
    let structures: Vec<StructureReport> = {
        use rayon::prelude::*;
        parts
            .par_iter()
            .map(|(l, m)| structure_report(*l, m, opts))
            .collect()
    };
    let mut between = Vec::new();
    for i in 0..parts.len() {
        for j in i + 1..parts.len() {
            between.push(pair_report(
                (parts[i].0, &parts[i].1),
                (parts[j].0, &parts[j].1),
            )?);
        }
    }
    let gates = gates(&structures, &between, opts);
    Ok(ValidationReport {
        file: file.to_string(),
        engine: opts.engine,
        passed: gates.iter().all(|g| g.passed),
        structures,
        between,
        gates,
        seconds: t.elapsed().as_secs_f64(),
        conforming: None,
    })
}

/// The human table.
pub fn table(r: &ValidationReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} ({} s, engine {:?})",
        r.file,
        format_args!("{:.2}", r.seconds),
        r.engine
    );
    let _ = writeln!(
        s,
        "{:<8} {:>8} {:>8} {:>6} {:>8} {:>6} {:>5} {:>9} {:>8} {:>9} {:>8} {:>9}",
        "struct",
        "verts",
        "faces",
        "closed",
        "manifold",
        "euler",
        "comp",
        "vol mL",
        "pairs",
        "faces-in",
        "tets",
        "min SJ"
    );
    structure_rows(&mut s, r);
    failures(&mut s, r);
    let _ = writeln!(
        s,
        "{}",
        if r.passed {
            "all gates passed"
        } else {
            "gate failed"
        }
    );
    s
}

/// One row of [`table`] per structure, with its errors.
fn structure_rows(s: &mut String, r: &ValidationReport) {
    use std::fmt::Write;
    for x in &r.structures {
        let (tets, sj) = x
            .tetrahedralization
            .as_ref()
            .map_or(("-".into(), "-".into()), |t| {
                (
                    t.quality.tets.to_string(),
                    format!("{:.4}", t.quality.scaled_jacobian.min),
                )
            });
        let _ = writeln!(
            s,
            "{:<8} {:>8} {:>8} {:>6} {:>8} {:>6} {:>5} {:>9.3} {:>8} {:>9} {:>8} {:>9}",
            x.name,
            x.vertices,
            x.faces,
            x.closed,
            x.edge_manifold,
            x.euler_characteristic,
            x.components,
            x.volume_ml,
            x.intersecting_pairs,
            x.faces_involved,
            tets,
            sj
        );
        for e in &x.errors {
            let _ = writeln!(s, "  error: {e}");
        }
    }
}

/// Crossings between structures and failed gates, for [`table`].
fn failures(s: &mut String, r: &ValidationReport) {
    use std::fmt::Write;
    let crossing: Vec<&PairReport> = r
        .between
        .iter()
        .filter(|p| p.intersecting_pairs > 0)
        .collect();
    if !crossing.is_empty() {
        let _ = writeln!(s, "between structures (face pairs / faces involved):");
        for p in crossing {
            let _ = writeln!(
                s,
                "  {:>4}-{:<4} {:>7} / {}",
                p.a, p.b, p.intersecting_pairs, p.faces_involved
            );
        }
    }
    for g in r.gates.iter().filter(|g| !g.passed) {
        let _ = writeln!(s, "FAILED {}: {}", g.name, g.detail);
    }
}

/// The boundary of a tet mesh, per region: faces used by exactly one tet of
/// that region, oriented outward for positively oriented (VTK order) tets.
pub fn boundary_surface(volume: &crate::mesh::TetMesh) -> TriMesh {
    use std::collections::HashMap;
    let mut count: HashMap<(u8, [u32; 3]), (u32, [u32; 3])> = HashMap::new();
    for (t, &[a, b, c, d]) in volume.tets.iter().enumerate() {
        let region = volume.regions.get(t).copied().unwrap_or(0);
        for f in [[a, c, b], [a, b, d], [b, c, d], [a, d, c]] {
            let mut key = f;
            key.sort_unstable();
            count
                .entry((region, key))
                .and_modify(|e| e.0 += 1)
                .or_insert((1, f));
        }
    }
    let mut faces: Vec<(u8, [u32; 3])> = count
        .into_iter()
        .filter(|(_, v)| v.0 == 1)
        .map(|((r, _), v)| (r, v.1))
        .collect();
    faces.sort_unstable();
    let mut mesh = TriMesh {
        vertices: volume.vertices.clone(),
        triangles: faces.iter().map(|f| f.1).collect(),
        labels: faces.iter().map(|f| f.0).collect(),
    };
    mesh.remove_duplicate_vertices();
    mesh
}
