//! Meshing a segmentation (`chdmesh mesh`): for each structure, a cleaned
//! and lightly smoothed mask, its 0.5 level set, the largest component,
//! CGAL isotropic remeshing to a target edge length, a self-intersection
//! check, and a TetGen volume mesh that keeps the surface.
//!
//! Real segmentations are messy. Before extraction each structure's mask is
//! reduced to its largest 6-connected component (islands and parts joined
//! only through voxel edges or corners go), enclosed background cavities
//! are filled (pin-holes). The voxel staircase is removed by isotropic
//! remeshing at an edge length several voxels long. The paper instead blurs
//! each mask with a 2 mm Gaussian; `smooth_mm` offers that, and
//! `taubin_iterations` a non-shrinking surface smoothing, both off by
//! default: on the real CT map a 1 mm blur erodes the distal PA branches by
//! 3 mm (thin tubes fall below the 0.5 level) and 10 Taubin passes by
//! 1.3 mm, while plain remeshing keeps every bounding box within 0.34 mm of
//! the voxels' and every volume within 0.2 %. A structure cut by the
//! volume's border is capped there by the extractor.

use nalgebra::Matrix4;
use rayon::prelude::*;

use crate::base::anatomy::Structure;
use crate::base::error::{Error, Result};
use crate::diagnose;
use crate::ffi::tetgen::{self, TetOptions};
use crate::labelmap::blur::gaussian_blur;
use crate::labelmap::{Crop, LabelMap};
use crate::mesh::{self, TetMesh, TriMesh};

#[derive(Clone, Debug)]
pub struct MeshingOptions {
    /// Gaussian sigma applied to each structure's mask before extraction (mm; 0 = none).
    pub smooth_mm: f64,
    /// Taubin (non-shrinking) smoothing passes on the extracted surface,
    /// which removes the voxel staircase without eroding thin vessels.
    pub taubin_iterations: usize,
    /// Target edge length of the remeshed surfaces (mm).
    pub target_edge_mm: f64,
    pub remesh_iterations: u32,
    /// Tetrahedralise each structure (TetGen, surface kept).
    pub tetrahedralize: bool,
    pub tet_options: TetOptions,
}

impl Default for MeshingOptions {
    fn default() -> Self {
        MeshingOptions {
            smooth_mm: 0.0,
            taubin_iterations: 0,
            target_edge_mm: 1.5,
            remesh_iterations: 5,
            tetrahedralize: true,
            tet_options: TetOptions {
                quality_radius_edge: Some(1.414),
                ..TetOptions::default()
            },
        }
    }
}

/// One structure's meshes.
#[derive(Clone, Debug)]
pub struct StructureMesh {
    pub structure: Structure,
    pub surface: TriMesh,
    pub volume: Option<TetMesh>,
    /// Voxel-mask volume (mL) before any processing, for comparison.
    pub mask_volume_ml: f64,
    /// Voxel volume (mL) of the cleaned mask that was meshed: its largest
    /// component, cavities filled.
    pub cleaned_mask_ml: f64,
    /// Seconds spent in each stage.
    pub timings: StageTimes,
}

#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct StageTimes {
    pub extract_s: f64,
    pub remesh_s: f64,
    pub tetrahedralize_s: f64,
}

/// The structure's mask in the crop: largest 6-connected component, enclosed
/// cavities filled. 1 inside, 0 outside.
fn clean_mask(map: &LabelMap, label: u8, c: &Crop, affine: Matrix4<f64>) -> LabelMap {
    let mut m = LabelMap::new(c.dims, affine);
    for k in 0..c.dims[2] {
        for j in 0..c.dims[1] {
            for i in 0..c.dims[0] {
                let src = map.index(i + c.lo[0], j + c.lo[1], k + c.lo[2]);
                let dst = m.index(i, j, k);
                m.data[dst] = u8::from(map.data[src] == label);
            }
        }
    }
    diagnose::keep_largest_components(&mut m);
    // Background components that do not reach the crop's border are cavities.
    let inverted = LabelMap {
        data: m.data.iter().map(|&x| if x == 1 { 0 } else { 1 }).collect(),
        ..m.clone()
    };
    let cc = diagnose::components(&inverted);
    let mut touches_border = vec![false; cc.info.len() + 1];
    let [nx, ny, nz] = c.dims;
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                if i == 0 || j == 0 || k == 0 || i + 1 == nx || j + 1 == ny || k + 1 == nz {
                    touches_border[cc.ids[m.index(i, j, k)] as usize] = true;
                }
            }
        }
    }
    for (v, &id) in cc.ids.iter().enumerate() {
        if id != 0 && !touches_border[id as usize] {
            m.data[v] = 1;
        }
    }
    m
}

/// Ranges of `mesh`'s sizes (mm): an edge of 0.01 mm on a heart would be
/// about a billion triangles; a blur of metres a kernel of millions of taps.
pub const MESH_EDGE_MM: (f64, f64) = (0.1, 50.0);
pub const MESH_SMOOTH_MM: (f64, f64) = (0.0, 20.0);
/// Taubin passes: past a few hundred the surface stops changing.
pub const MESH_MAX_TAUBIN: usize = 1000;

/// The one check of the per-structure mesher's sizes (the template stage
/// shares the edge's range), before anything is read.
pub fn check_mesh_options(edge_mm: f64, smooth_mm: f64, taubin: usize) -> Result<()> {
    Error::check_range("target_edge_mm", edge_mm, MESH_EDGE_MM, "mm")?;
    Error::check_range("smooth_mm", smooth_mm, MESH_SMOOTH_MM, "mm")?;
    Error::check_range(
        "taubin_iterations",
        taubin as f64,
        (0.0, MESH_MAX_TAUBIN as f64),
        "passes",
    )
}

/// The most surface triangles one `mesh` run may make: 2^24 (16.8 million,
/// about a GiB of surfaces; a whole heart at 1.5 mm has about 100 thousand).
pub const MAX_SURFACE_TRIANGLES: f64 = 16_777_216.0;
/// The most tets one `mesh` run may make: 2^25 (33.5 million).
pub const MAX_VOLUME_TETS: f64 = 33_554_432.0;
/// The widest mask blur, in voxels: wider means the voxels are far finer
/// than the smoothing (usually a pixdim in the wrong unit).
pub const MAX_BLUR_SIGMA_VOXELS: f64 = 50.0;

/// Refuses, before any work, a map whose meshes cannot fit in memory at
/// `edge_mm` (usually a wrong pixdim): the structures' voxel faces give
/// their surface area, hence about how many triangles of that edge cover
/// them, and their volume how many tets fill them. The error says how many
/// would be needed and what to change.
pub fn check_mesh_budget(map: &LabelMap, edge_mm: f64, smooth_mm: f64) -> Result<()> {
    use crate::volume::validate::MAX_COORDINATE_MM;
    let far = (0..8)
        .map(|c| {
            let ijk = [0, 1, 2].map(|a| ((c >> a) & 1) as f64 * map.dims[a] as f64);
            map.affine * nalgebra::Vector4::new(ijk[0], ijk[1], ijk[2], 1.0)
        })
        .flat_map(|p| [p.x, p.y, p.z])
        .find(|x| !(x.is_finite() && x.abs() <= MAX_COORDINATE_MM));
    if let Some(x) = far {
        return Err(Error::Invalid(format!(
            "the grid reaches world coordinates of {x:e} mm, beyond {MAX_COORDINATE_MM} mm: \
             not an anatomy in mm (check the sform/qform offsets and pixdim)"
        )));
    }
    let h = map.spacing();
    let widest = h.iter().map(|&h| smooth_mm / h).fold(0.0, f64::max);
    if widest > MAX_BLUR_SIGMA_VOXELS {
        return Err(Error::Invalid(format!(
            "`smooth_mm` {smooth_mm} is {widest:.0} voxels of {:?} mm, more than \
             {MAX_BLUR_SIGMA_VOXELS}: check the voxel spacing (pixdim) or lower `smooth_mm`",
            h
        )));
    }
    let area_mm2 = structure_face_area(map);
    let triangles = area_mm2 / (3f64.sqrt() / 4.0 * edge_mm * edge_mm);
    let volume_mm3 = map.data.iter().filter(|&&l| l != 0).count() as f64 * map.voxel_volume();
    let tets = volume_mm3 / (edge_mm.powi(3) / (6.0 * 2f64.sqrt()));
    if triangles > MAX_SURFACE_TRIANGLES || tets > MAX_VOLUME_TETS {
        return Err(Error::Invalid(format!(
            "at a {edge_mm} mm edge the meshes would have about {triangles:.3e} triangles and \
             {tets:.3e} tets ({area_mm2:.3e} mm^2 of surface, {volume_mm3:.3e} mm^3, voxels \
             {h:?} mm), more than the {MAX_SURFACE_TRIANGLES:.3e} and {MAX_VOLUME_TETS:.3e} \
             allowed: check the voxel spacing (pixdim, in mm?) or raise --target-edge"
        )));
    }
    Ok(())
}

/// The area (mm^2) of the voxel faces that bound each structure: between a
/// structure and anything else, or the grid's border. A face between two
/// structures counts for both, as each gets its own surface.
fn structure_face_area(map: &LabelMap) -> f64 {
    let [nx, ny, nz] = map.dims;
    let h = map.spacing();
    let face = [h[1] * h[2], h[0] * h[2], h[0] * h[1]];
    let strides = [1, nx, nx * ny];
    let mut faces = [0u64; 3];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let v = i + nx * (j + ny * k);
                let l = map.data[v];
                for (a, (&x, &n)) in [i, j, k].iter().zip(&map.dims).enumerate() {
                    // The face on the high side of voxel v along axis a.
                    let next = if x + 1 < n {
                        map.data[v + strides[a]]
                    } else {
                        0
                    };
                    let low_border = x == 0 && l != 0;
                    faces[a] += u64::from(l != next) * (u64::from(l != 0) + u64::from(next != 0))
                        + u64::from(low_border);
                }
            }
        }
    }
    (0..3).map(|a| faces[a] as f64 * face[a]).sum()
}

/// The extracted (not yet remeshed) surface of one structure, labelled
/// with it, and the voxel volume (mL) of the cleaned mask it came from.
pub fn raw_surface(map: &LabelMap, s: Structure, smooth_mm: f64) -> Result<(TriMesh, f64)> {
    let spacing = map.spacing();
    let margin = spacing.map(|h| ((3.0 * smooth_mm / h).ceil() as usize) + 2);
    let crop = Crop::around(map, |l| l == s.label(), margin).ok_or_else(|| {
        Error::Invalid(format!(
            "the label map has no {} ({})",
            s.name(),
            s.long_name()
        ))
    })?;
    let affine = crop.affine(map);
    let mask = clean_mask(map, s.label(), &crop, affine);
    let cleaned_ml =
        mask.data.iter().filter(|&&x| x == 1).count() as f64 * map.voxel_volume() / 1000.0;
    let mut field: Vec<f32> = mask.data.iter().map(|&x| x as f32).collect();
    gaussian_blur(&mut field, crop.dims, spacing.map(|h| smooth_mm / h));
    let mut surface = mesh::extract_level_set(&field, crop.dims, &affine, 0.5, true)?;
    if surface.triangles.is_empty() {
        return Err(Error::Invalid(format!(
            "{} vanished after smoothing with {smooth_mm} mm (structure thinner than the kernel?)",
            s.name()
        )));
    }
    surface.labels.fill(s.label());
    Ok((mesh::keep_largest_component(&surface), cleaned_ml))
}

/// Remeshes a closed surface with CGAL and checks it has no self-intersections.
/// Where a wall is thinner than the target edge, remeshing can fold it; a
/// failed check is retried from the extracted surface with the edge
/// shortened by a quarter each time (at most 4 tries, down to 0.42 x), then
/// once more after a light Taubin smoothing.
pub fn remesh_checked(surface: &TriMesh, opts: &MeshingOptions, name: &str) -> Result<TriMesh> {
    const TRIES: i32 = 4;
    let label = surface.labels.first().copied().unwrap_or(0);
    let mut last = 0;
    for attempt in 0..=TRIES {
        let edge = opts.target_edge_mm * 0.75f64.powi(attempt.min(TRIES - 1));
        let mut input = surface.clone();
        if attempt == TRIES {
            mesh::taubin_smooth(&mut input, 10);
        }
        let mut out =
            crate::ffi::cgal::isotropic_remesh(&input, edge, opts.remesh_iterations, false)?;
        out.labels.fill(label);
        let pairs = crate::ffi::cgal::self_intersections(&out)?;
        if pairs.is_empty() && out.is_closed() && out.edge_manifold() {
            return Ok(out);
        }
        last = pairs.len();
    }
    Err(Error::Invalid(format!(
        "{name}: the remeshed surface still has {last} self-intersecting face pairs after {} attempts (target edge {} mm down to {:.2} mm, then smoothed)",
        TRIES + 1,
        opts.target_edge_mm,
        opts.target_edge_mm * 0.75f64.powi(TRIES - 1)
    )))
}

/// Surfaces (and volumes) of every structure present in the map.
pub fn mesh_label_map(map: &LabelMap, opts: &MeshingOptions) -> Result<Vec<StructureMesh>> {
    let present: Vec<Structure> = Structure::ALL
        .into_iter()
        .filter(|s| map.data.contains(&s.label()))
        .collect();
    if present.is_empty() {
        return Err(Error::Invalid(
            "the label map holds no structure (all background)".into(),
        ));
    }
    let voxel_ml = map.voxel_volume() / 1000.0;
    present
        .par_iter()
        .map(|&s| {
            let clock = std::time::Instant::now();
            let (mut raw, cleaned_mask_ml) = raw_surface(map, s, opts.smooth_mm)?;
            mesh::taubin_smooth(&mut raw, opts.taubin_iterations);
            let extract_s = clock.elapsed().as_secs_f64();
            let surface = remesh_checked(&raw, opts, s.name())?;
            let remesh_s = clock.elapsed().as_secs_f64() - extract_s;
            let volume = if opts.tetrahedralize {
                let t = tetgen::tetrahedralize(
                    &surface.vertices,
                    &surface.triangles,
                    &opts.tet_options,
                )
                .map_err(|e| Error::Invalid(format!("{}: {e}", s.name())))?;
                let n = t.tets.len();
                Some(TetMesh {
                    vertices: t.vertices,
                    tets: t.tets,
                    regions: vec![s.label(); n],
                })
            } else {
                None
            };
            let tetrahedralize_s = clock.elapsed().as_secs_f64() - extract_s - remesh_s;
            let timings = StageTimes {
                extract_s,
                remesh_s,
                tetrahedralize_s,
            };
            Ok(StructureMesh {
                structure: s,
                surface,
                volume,
                mask_volume_ml: map.count(s) as f64 * voxel_ml,
                cleaned_mask_ml,
                timings,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn structure_face_area_counts_each_structure_s_own_boundary() {
        let mut m = LabelMap::isotropic([4, 3, 3], 2.0, [0.0; 3]);
        let (a, b) = (m.index(1, 1, 1), m.index(2, 1, 1));
        m.data[a] = 1;
        m.data[b] = 2;
        // Two touching cubes of side 2 mm, each with its own six faces.
        assert_eq!(structure_face_area(&m), 12.0 * 4.0);
        // A voxel on the grid's border still has six faces.
        let mut edge = LabelMap::isotropic([2, 2, 2], 1.0, [0.0; 3]);
        edge.data[0] = 1;
        assert_eq!(structure_face_area(&edge), 6.0);
    }

    #[test]
    fn the_mesh_budget_refuses_a_map_in_the_wrong_unit() {
        let mut m = LabelMap::isotropic([8, 8, 8], 1.0, [0.0; 3]);
        m.data.iter_mut().skip(100).take(200).for_each(|l| *l = 1);
        assert!(check_mesh_budget(&m, 1.5, 1.0).is_ok());
        let mut metres = m.clone();
        metres.affine *= Matrix4::new_scaling(1000.0);
        metres.affine[(3, 3)] = 1.0;
        let e = check_mesh_budget(&metres, 1.5, 1.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("pixdim") && e.contains("triangles"), "{e}");
        let mut micro = m.clone();
        micro.affine *= Matrix4::new_scaling(0.001);
        micro.affine[(3, 3)] = 1.0;
        let e = check_mesh_budget(&micro, 1.5, 1.0).unwrap_err().to_string();
        assert!(e.contains("voxels"), "{e}");
    }

    #[test]
    fn blur_preserves_mass_and_constant_fields() {
        let dims = [9, 7, 5];
        let mut v = vec![0f32; 9 * 7 * 5];
        v[4 + 9 * (3 + 7 * 2)] = 1.0;
        gaussian_blur(&mut v, dims, [1.0, 0.8, 0.6]);
        let total: f32 = v.iter().sum();
        assert!((total - 1.0).abs() < 1e-3, "{total}");
        let mut c = vec![0.5f32; 9 * 7 * 5];
        gaussian_blur(&mut c, dims, [1.5, 1.5, 1.5]);
        assert!(c.iter().all(|x| (x - 0.5).abs() < 1e-5));
    }

    #[test]
    fn clean_mask_drops_islands_and_fills_cavities() {
        let mut m = LabelMap::isotropic([12, 12, 12], 1.0, [0.0; 3]);
        for k in 2..9 {
            for j in 2..9 {
                for i in 2..9 {
                    let v = m.index(i, j, k);
                    m.data[v] = 1;
                }
            }
        }
        let cavity = m.index(5, 5, 5);
        m.data[cavity] = 0;
        let island = m.index(10, 10, 10);
        m.data[island] = 1;
        let crop = Crop::around(&m, |l| l == 1, [1, 1, 1]).unwrap();
        let clean = clean_mask(&m, 1, &crop, crop.affine(&m));
        assert_eq!(clean.data.iter().filter(|&&x| x == 1).count(), 7 * 7 * 7);
    }
}
