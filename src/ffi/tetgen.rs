//! TetGen 1.5.0 (Debian `libtet1.5-dev`) behind a cxx bridge. The tet
//! quality it is judged by is [`crate::mesh::quality`].
//!
//! # Why TetGen runs in a child process
//!
//! TetGen reports errors with `throw int`, and in 1.5.0 its error path frees
//! memory twice: on a self-intersecting surface (without `-d`) the process
//! dies with SIGSEGV, which nothing in-process can catch. The shim
//! (`cpp/tetgen_shim.cc`) therefore `fork()`s; the child builds the
//! `tetgenio`, runs `tetrahedralize`, catches `int` and `std::exception`,
//! writes its arrays length-prefixed to a pipe and leaves with `_exit()`
//! (no destructors, no atexit handlers, no flushing of our buffers). The
//! parent reads the pipe while the child writes (no deadlock for large
//! meshes), `waitpid()`s, and turns every outcome into a `Result`:
//!
//! - the child died by a signal: `Err("tetgen crashed (signal 11, ...) on ...")`;
//! - TetGen threw: `Err("tetgen failed: code N (meaning) on ...")`;
//! - otherwise the arrays.
//!
//! TetGen's console output goes to a memory file owned by the parent, never
//! to our stdout; its last lines are quoted in error messages, and the
//! `Facet #a intersects facet #b` lines of `-d` are parsed from it (TetGen
//! reports the pairs nowhere else; its "Found N pairs" line over-counts, so
//! the distinct pairs are counted here).
//!
//! Cost: about 0.5 ms per call for a trivial input in a small process
//! (`cargo bench --bench tetgen_fork`), 1.3 ms on the crashing path. `fork()`
//! copies the parent's page tables, so the overhead grows with the parent's
//! resident memory: measured about 10 ms at +256 MB, 50 ms at +1 GB, 110 ms
//! at +2 GB. In a process holding a large model, prefer few large calls.
//!
//! Threads: calls may run concurrently from several threads. The child
//! runs only TetGen and glibc's allocator (which glibc keeps usable after
//! `fork()`), never Rust code, and ends with `_exit()`.
//!
//! # Guarantees
//!
//! - Input is checked in Rust before any C++ runs: finite coordinates,
//!   triangle indices in range, no triangle with a repeated vertex
//!   (`Error::Invalid`).
//! - Each input triangle `i` is its own TetGen facet with marker `i + 1`;
//!   pairs from [`self_intersections`] are 0-based triangle indices. TetGen
//!   (exact predicates) also counts touching pairs: triangles that meet only
//!   in a point or along a segment without sharing a vertex index.
//! - `-d` pairs are only reported without `-Q` (quiet silences them).
//! - With [`TetOptions::keep_surface`] (`-Y`), the first `N` output vertices
//!   are the `N` input vertices, in the same order and bit-identical; any
//!   Steiner points come after them. [`tetrahedralize`] checks this and
//!   returns an error otherwise (e.g. TetGen merged duplicate input
//!   vertices). Vertex correspondence across a cohort relies on it.
//! - Tetrahedra are returned in TetGen's corner order, which is VTK's: with
//!   `-p...Y` the signed volume from [`crate::mesh::quality::tet_quality`] is positive.

use crate::base::error::{Error, Result};

#[cxx::bridge(namespace = "chdmesh")]
mod ffi {
    /// What the C++ shim hands back. Empty `error` means success.
    struct TetgenOutput {
        /// Output points, 3 per vertex.
        points: Vec<f64>,
        /// Tetrahedra, 4 0-based corners each.
        tets: Vec<i32>,
        /// Whether `region` holds the first tet attribute (`-A`).
        has_region: bool,
        region: Vec<f64>,
        /// `trifacemarkerlist` of the output faces.
        face_markers: Vec<i32>,
        /// Distinct pairs of facet numbers printed by `-d`, 2 per pair,
        /// smaller first, sorted.
        pairs: Vec<i32>,
        error: String,
    }

    unsafe extern "C++" {
        include!("cpp/tetgen_shim.h");

        /// Runs TetGen in a fork()ed child. Never throws.
        fn run_tetgen(points: &[f64], triangles: &[i32], switches: &str) -> TetgenOutput;
    }
}

/// Everything a TetGen run produced, for callers that pass their own
/// switches ([`run`]).
#[derive(Debug, Clone, Default)]
pub struct TetgenRun {
    pub vertices: Vec<[f64; 3]>,
    pub tets: Vec<[u32; 4]>,
    /// First tetrahedron attribute (region number with `-A`), if any.
    pub regions: Option<Vec<f64>>,
    /// Markers of TetGen's output faces (`trifacemarkerlist`).
    pub face_markers: Vec<i32>,
    /// Distinct intersecting triangle pairs reported by `-d`, 0-based,
    /// `a < b`, sorted.
    pub intersecting_pairs: Vec<(u32, u32)>,
}

fn check_surface(vertices: &[[f64; 3]], triangles: &[[u32; 3]]) -> Result<()> {
    if vertices.is_empty() || triangles.is_empty() {
        return Err(Error::Invalid(format!(
            "tetgen: empty surface ({} vertices, {} triangles)",
            vertices.len(),
            triangles.len()
        )));
    }
    if vertices.len() > i32::MAX as usize || triangles.len() > (i32::MAX as usize) / 3 {
        return Err(Error::Invalid(
            "tetgen: surface too large for TetGen's int indices".into(),
        ));
    }
    if let Some(i) = vertices
        .iter()
        .position(|v| v.iter().any(|c| !c.is_finite()))
    {
        return Err(Error::Invalid(format!(
            "tetgen: vertex {i} has a non-finite coordinate {:?}",
            vertices[i]
        )));
    }
    let n = vertices.len();
    for (i, t) in triangles.iter().enumerate() {
        if let Some(&bad) = t.iter().find(|&&k| k as usize >= n) {
            return Err(Error::Invalid(format!(
                "tetgen: triangle {i} refers to vertex {bad}, but there are only {n} vertices"
            )));
        }
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            return Err(Error::Invalid(format!(
                "tetgen: triangle {i} repeats a vertex: {t:?}"
            )));
        }
    }
    Ok(())
}

/// Runs TetGen with the given switch string (e.g. `"pq1.2Y"`) on a
/// triangle surface, in a child process. Switches are passed as they are;
/// prefer [`tetrahedralize`] and [`self_intersections`].
pub fn run(vertices: &[[f64; 3]], triangles: &[[u32; 3]], switches: &str) -> Result<TetgenRun> {
    check_surface(vertices, triangles)?;
    if switches.contains('\0') {
        return Err(Error::Invalid("tetgen: switches contain a NUL byte".into()));
    }
    let points: Vec<f64> = vertices.iter().flatten().copied().collect();
    let tris: Vec<i32> = triangles.iter().flatten().map(|&k| k as i32).collect();
    let out = ffi::run_tetgen(&points, &tris, switches);
    if !out.error.is_empty() {
        return Err(Error::Invalid(out.error));
    }
    let nv = out.points.len() / 3;
    let vertices: Vec<[f64; 3]> = out
        .points
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    let mut tets = Vec::with_capacity(out.tets.len() / 4);
    for (t, c) in out.tets.chunks_exact(4).enumerate() {
        if c.iter().any(|&k| k < 0 || k as usize >= nv) {
            return Err(Error::Invalid(format!(
                "tetgen: output tetrahedron {t} has corners {c:?} outside 0..{nv}"
            )));
        }
        tets.push([c[0] as u32, c[1] as u32, c[2] as u32, c[3] as u32]);
    }
    let nt = triangles.len() as i32;
    let mut intersecting_pairs = Vec::with_capacity(out.pairs.len() / 2);
    for p in out.pairs.chunks_exact(2) {
        // Facet numbers are the markers i + 1.
        if p[0] < 1 || p[1] < 1 || p[0] > nt || p[1] > nt {
            return Err(Error::Invalid(format!(
                "tetgen: -d reported facet pair {p:?} outside 1..={nt}"
            )));
        }
        let (a, b) = ((p[0] - 1) as u32, (p[1] - 1) as u32);
        intersecting_pairs.push((a.min(b), a.max(b)));
    }
    intersecting_pairs.sort_unstable();
    intersecting_pairs.dedup();
    Ok(TetgenRun {
        vertices,
        tets,
        regions: out.has_region.then_some(out.region),
        face_markers: out.face_markers,
        intersecting_pairs,
    })
}

/// Pairs of triangles that intersect other than in shared vertices or
/// edges, as TetGen's `-d` finds them (exact predicates): 0-based triangle
/// indices, `a < b`, distinct and sorted. An empty list means the surface
/// is free of self-intersections.
pub fn self_intersections(
    vertices: &[[f64; 3]],
    triangles: &[[u32; 3]],
) -> Result<Vec<(u32, u32)>> {
    // No -Q: it silences the "Facet #a intersects facet #b" lines, the only
    // place TetGen reports the pairs. The output goes to the capture file.
    Ok(run(vertices, triangles, "pd")?.intersecting_pairs)
}

/// Options for [`tetrahedralize`], turned into TetGen switches by
/// [`TetOptions::switches`].
#[derive(Debug, Clone, PartialEq)]
pub struct TetOptions {
    /// Maximum radius-edge ratio (`-q<r>`; TetGen's default bound is 2.0,
    /// a regular tetrahedron scores 0.612).
    pub quality_radius_edge: Option<f64>,
    /// Minimum dihedral angle in degrees (`-q<r>/<d>`; with no radius-edge
    /// bound given, TetGen's default 2.0 is written out).
    pub min_dihedral_deg: Option<f64>,
    /// Maximum tetrahedron volume (`-a<v>`), in the input's units cubed.
    pub max_volume: Option<f64>,
    /// Keep the surface mesh: no Steiner points on it (`-Y`). Needed for
    /// vertex correspondence; default true.
    pub keep_surface: bool,
    /// TetGen's quiet switch (`-Q`). TetGen's output never reaches our
    /// stdout either way (it is captured); without `-Q` its last lines are
    /// quoted in error messages (e.g. which two segments intersect), so the
    /// default is false.
    pub quiet: bool,
}

impl Default for TetOptions {
    fn default() -> Self {
        TetOptions {
            quality_radius_edge: None,
            min_dihedral_deg: None,
            max_volume: None,
            keep_surface: true,
            quiet: false,
        }
    }
}

impl TetOptions {
    /// The TetGen switch string, e.g. `"pq1.2/18a0.01Y"`. Errors on
    /// non-positive or non-finite bounds.
    pub fn switches(&self) -> Result<String> {
        fn positive(name: &str, v: f64) -> Result<f64> {
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(Error::Invalid(format!(
                    "tetgen: {name} must be positive and finite, got {v}"
                )))
            }
        }
        // Rust's Display for f64 never uses an exponent, which TetGen's
        // switch parser would not read.
        let mut s = String::from("p");
        if self.quality_radius_edge.is_some() || self.min_dihedral_deg.is_some() {
            let r = positive(
                "quality_radius_edge",
                self.quality_radius_edge.unwrap_or(2.0),
            )?;
            s.push_str(&format!("q{r}"));
            if let Some(d) = self.min_dihedral_deg {
                let d = positive("min_dihedral_deg", d)?;
                if d >= 70.6 {
                    return Err(Error::Invalid(format!(
                        "tetgen: min_dihedral_deg {d} is not achievable (a regular tetrahedron has 70.53)"
                    )));
                }
                s.push_str(&format!("/{d}"));
            }
        }
        if let Some(v) = self.max_volume {
            s.push_str(&format!("a{}", positive("max_volume", v)?));
        }
        if self.keep_surface {
            s.push('Y');
        }
        if self.quiet {
            s.push('Q');
        }
        Ok(s)
    }
}

/// A tetrahedral mesh of the volume enclosed by a surface.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tetrahedralization {
    /// With `keep_surface`, the first `N` are the input vertices, in order.
    pub vertices: Vec<[f64; 3]>,
    /// 0-based corners in VTK order (positive signed volume).
    pub tets: Vec<[u32; 4]>,
}

/// Tetrahedralizes the volume enclosed by a closed triangle surface with
/// TetGen (in a child process; a crash of TetGen is an `Err`). With
/// `opts.keep_surface`, checks that the first `vertices.len()` output
/// vertices are the input vertices in the same order.
pub fn tetrahedralize(
    vertices: &[[f64; 3]],
    triangles: &[[u32; 3]],
    opts: &TetOptions,
) -> Result<Tetrahedralization> {
    let switches = opts.switches()?;
    let out = run(vertices, triangles, &switches)?;
    if opts.keep_surface {
        if out.vertices.len() < vertices.len() {
            return Err(Error::Invalid(format!(
                "tetgen -{switches}: {} output vertices for {} input vertices (duplicate or unused input vertices?)",
                out.vertices.len(),
                vertices.len()
            )));
        }
        if let Some(i) = vertices.iter().zip(&out.vertices).position(|(a, b)| a != b) {
            return Err(Error::Invalid(format!(
                "tetgen -{switches}: output vertex {i} is {:?}, input vertex {i} is {:?}: the surface vertices were not preserved in order",
                out.vertices[i], vertices[i]
            )));
        }
    }
    Ok(Tetrahedralization {
        vertices: out.vertices,
        tets: out.tets,
    })
}
