//! STL files: binary writing, binary or ASCII reading.

use std::collections::HashMap;
use std::io::{BufWriter, Write};
use std::path::Path;

use super::{check_indices, read_all};
use crate::base::error::{Error, Result};
use crate::base::fsutil::write_atomically;
use crate::base::geom::{cross, norm, sub};
use crate::mesh::TriMesh;

/// Writes a binary STL (coordinates rounded to f32, normals from the
/// triangles; labels are not stored: write one structure per file).
pub fn write_stl(path: &Path, mesh: &TriMesh) -> Result<()> {
    check_indices(
        path,
        mesh.vertices.len(),
        mesh.triangles.iter().flatten().copied(),
    )?;
    let tris: Vec<stl_io::Triangle> = mesh
        .triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
            let n = cross(sub(b, a), sub(c, a));
            let len = norm(n);
            let n = if len > 0.0 {
                n.map(|x| x / len)
            } else {
                [0.0; 3]
            };
            stl_io::Triangle {
                normal: stl_io::Vector::new(n.map(|x| x as f32)),
                vertices: [a, b, c].map(|p| stl_io::Vector::new(p.map(|x| x as f32))),
            }
        })
        .collect();
    write_atomically(path, |f| {
        let mut w = BufWriter::new(f);
        stl_io::write_stl(&mut w, tris.iter())?;
        w.flush()
    })
}

/// A binary STL's triangle count must match its size exactly (84 bytes of
/// header and count, 50 per triangle): a file longer or shorter than its
/// count says is damaged, and reading it by the count would drop data
/// silently. ASCII files are told apart by their bytes, not by a leading
/// `solid`: many exporters start a binary header with that word too.
fn check_binary_size(path: &Path, bytes: &[u8]) -> Result<()> {
    if bytes.len() < 84 || is_ascii_stl(bytes) {
        return Ok(());
    }
    let count = u32::from_le_bytes(bytes[80..84].try_into().expect("4 bytes")) as u64;
    let expected = 84 + 50 * count;
    if expected != bytes.len() as u64 {
        return Err(Error::format(
            path,
            format!(
                "binary STL header says {count} triangles ({expected} bytes) but the file has {} bytes ({} triangles' worth): damaged or truncated",
                bytes.len(),
                (bytes.len() as u64).saturating_sub(84) / 50
            ),
        ));
    }
    Ok(())
}

/// An ASCII STL: `solid` first, then text only (binary triangles hold
/// float bytes outside printable ASCII).
fn is_ascii_stl(bytes: &[u8]) -> bool {
    bytes.starts_with(b"solid")
        && bytes
            .iter()
            .all(|&b| b.is_ascii_graphic() || b.is_ascii_whitespace())
}

pub(super) fn read_stl(path: &Path) -> Result<TriMesh> {
    let bytes = read_all(path)?;
    check_binary_size(path, &bytes)?;
    let mut cursor = std::io::Cursor::new(&bytes[..]);
    let reader = stl_io::create_stl_reader(&mut cursor)
        .map_err(|e| Error::format(path, format!("not a valid STL file: {e}")))?;
    let mut index: HashMap<[u32; 3], u32> = HashMap::new();
    let mut mesh = TriMesh::default();
    for (f, tri) in reader.enumerate() {
        let tri = tri.map_err(|e| Error::format(path, format!("STL triangle {f}: {e}")))?;
        let mut t = [0u32; 3];
        for (k, v) in tri.vertices.iter().enumerate() {
            if v.0.iter().any(|x| !x.is_finite()) {
                return Err(Error::format(
                    path,
                    format!("STL triangle {f} has a non-finite coordinate {:?}", v.0),
                ));
            }
            let key = v.0.map(|x| (x + 0.0).to_bits());
            let next = mesh.vertices.len() as u32;
            t[k] = *index.entry(key).or_insert_with(|| {
                mesh.vertices.push(v.0.map(f64::from));
                next
            });
        }
        mesh.triangles.push(t);
        mesh.labels.push(0);
    }
    if mesh.triangles.is_empty() {
        return Err(Error::format(path, "no triangles"));
    }
    Ok(mesh)
}
