//! Mesh files: VTK XML (`.vtp` surfaces, `.vtu` volumes) and STL, read and
//! written; every output goes through [`crate::fsutil::write_atomically`].
//!
//! Writing ([`write_vtp`], [`write_vtu`]) uses the pure-Rust `vtkio`
//! 0.7.0-rc2: inline binary, base64, zlib-compressed blocks, UInt64 headers,
//! little endian, Float64 points, Int32 arrays. vtkio has no field data in
//! its XML model (it silently drops `Attribute::Field`), so the dataset-level
//! `<FieldData>` (`Units` = "mm", `Labels` = "1 LV,2 RV,3 LA,4 RA,5 Myo,6 Ao,7 PA")
//! is spliced into the XML text vtkio produces, as VTK's own ASCII string
//! arrays (character codes, each string ended by 0).
//!
//! Reading ([`read_surface`], [`read_volume`]) uses a small reader of its own
//! (quick-xml + base64 + flate2): vtkio 0.7.0-rc2 panics ("capacity overflow"
//! in its zlib block decoder) on VTK's own appended, zlib-compressed files such
//! as the real template `wh_template.vtp`, and it silently drops arrays it
//! cannot decode. The reader handles what VTK 9 writes for one piece: `ascii`,
//! inline `binary` and `appended` data (base64 or raw), no compression or
//! `vtkZLibDataCompressor`, UInt32 or UInt64 headers, either byte order, every
//! numeric scalar type. LZ4/LZMA compression and multi-piece files are errors.
//!
//! Labels: the internal structure label (1..=7, [`crate::anatomy`]) of a
//! surface face is read from, in this order, the cell array `StructureId`
//! (always internal: it is what [`write_vtp`] writes), the cell arrays
//! `ModelFaceID` or `RegionId`, or the point array `RegionId` (a face takes
//! its vertices' common value; vertices that disagree are an error); values of
//! the last three are file values in the given [`LabelConvention`] (the real
//! template's `RegionId` is MMWHS). No label array: label 0.
//!
//! Every error names the file and the cause ([`Error::format`]).

use std::collections::HashMap;
use std::io::{BufWriter, Read, Write};
use std::path::Path;

use base64::engine::general_purpose::STANDARD as B64;
use base64::Engine;
use vtkio::model::{
    Attribute, Attributes, ByteOrder, CellType, Cells, DataSet, IOBuffer, PolyDataPiece,
    UnstructuredGridPiece, Version, VertexNumbers, Vtk,
};

use crate::anatomy::{LabelConvention, Structure};
use crate::error::{Error, Result};
use crate::fsutil::write_atomically;
use crate::mesh::{TetMesh, TriMesh};

/// VTK cell type codes used here.
const VTK_TRIANGLE: u8 = 5;
const VTK_TETRA: u8 = 10;

/// zlib level for written files (6: zlib's default balance).
const ZLIB_LEVEL: u32 = 6;

/// Optional per-point and per-cell arrays written next to the standard ones
/// (svMultiPhysics face files need both ids; see [`crate::svmp`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SurfaceArrays {
    /// Point array `GlobalNodeID` (Int32, 1-based volume node ids), one per vertex.
    pub global_node_id: Option<Vec<i32>>,
    /// Cell array `GlobalElementID` (Int32, 1-based parent tet ids), one per triangle.
    pub global_element_id: Option<Vec<i32>>,
    /// Cell array `ModelFaceID` (Int32); when `None` it is the face's label.
    pub model_face_id: Option<Vec<i32>>,
}

/// The `Labels` field-data string: internal label order.
pub fn labels_string() -> String {
    Structure::ALL
        .iter()
        .map(|s| format!("{} {}", s.label(), s.name()))
        .collect::<Vec<_>>()
        .join(",")
}

// ---------------------------------------------------------------------------
// Writing
// ---------------------------------------------------------------------------

fn invalid(path: &Path, reason: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("cannot write {}: {reason}", path.display()))
}

fn flat_points(vertices: &[[f64; 3]]) -> Vec<f64> {
    vertices.iter().flat_map(|v| v.iter().copied()).collect()
}

fn check_indices(path: &Path, nverts: usize, cells: impl Iterator<Item = u32>) -> Result<()> {
    for i in cells {
        if i as usize >= nverts {
            return Err(invalid(
                path,
                format!("vertex index {i} out of range ({nverts} vertices)"),
            ));
        }
    }
    Ok(())
}

fn int_array(name: &str, data: Vec<i32>) -> Attribute {
    Attribute::scalars(name, 1).with_data(IOBuffer::I32(data))
}

/// The per-vertex label taken from its faces: the label of the first face
/// (lowest index) that uses the vertex, 0 for unused vertices.
pub fn vertex_labels(mesh: &TriMesh) -> Vec<u8> {
    let mut out = vec![0u8; mesh.vertices.len()];
    let mut set = vec![false; mesh.vertices.len()];
    for (t, &l) in mesh.triangles.iter().zip(&mesh.labels) {
        for &i in t {
            if !set[i as usize] {
                set[i as usize] = true;
                out[i as usize] = l;
            }
        }
    }
    out
}

/// Serialises `vtk` with zlib compression and adds the field data.
fn xml_bytes(path: &Path, vtk: Vtk) -> Result<Vec<u8>> {
    let file = vtk
        .try_into_xml_format(vtkio::xml::Compressor::ZLib, ZLIB_LEVEL)
        .map_err(|e| invalid(path, format!("vtkio: {e}")))?;
    let mut buf = Vec::new();
    file.write(&mut buf)
        .map_err(|e| invalid(path, format!("vtkio: {e}")))?;
    let text = String::from_utf8(buf).map_err(|_| invalid(path, "vtkio wrote non-UTF-8 XML"))?;
    Ok(add_field_data(path, &text)?.into_bytes())
}

/// One VTK ASCII string array: character codes, each string ended by 0.
fn string_array(name: &str, value: &str) -> String {
    let codes: Vec<String> = value.bytes().chain([0u8]).map(|b| b.to_string()).collect();
    format!(
        "<DataArray type=\"String\" Name=\"{name}\" NumberOfTuples=\"1\" format=\"ascii\">{}</DataArray>",
        codes.join(" ")
    )
}

/// Inserts `<FieldData>` as the first child of the dataset element.
fn add_field_data(path: &Path, xml: &str) -> Result<String> {
    let field = format!(
        "<FieldData>{}{}</FieldData>",
        string_array("Units", "mm"),
        string_array("Labels", &labels_string())
    );
    for tag in ["<PolyData", "<UnstructuredGrid"] {
        if let Some(start) = xml.find(tag) {
            let end = start
                + xml[start..]
                    .find('>')
                    .ok_or_else(|| invalid(path, "vtkio wrote broken XML"))?;
            let mut out = String::with_capacity(xml.len() + field.len());
            out.push_str(&xml[..=end]);
            out.push_str(&field);
            out.push_str(&xml[end + 1..]);
            return Ok(out);
        }
    }
    Err(invalid(path, "vtkio wrote no dataset element"))
}

fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomically(path, |f| f.write_all(bytes))
}

/// Writes a triangle surface as VTK XML PolyData (see the module docs for the
/// encoding). Arrays: cell `StructureId` (Int32, internal label), cell
/// `ModelFaceID` (Int32, the label unless [`SurfaceArrays::model_face_id`]),
/// point `RegionId` (Int32, [`vertex_labels`]), and the optional ids of `extra`.
pub fn write_vtp(path: &Path, mesh: &TriMesh, extra: &SurfaceArrays) -> Result<()> {
    let (nv, nf) = (mesh.vertices.len(), mesh.triangles.len());
    if mesh.labels.len() != nf {
        return Err(invalid(
            path,
            format!("{} labels for {nf} triangles", mesh.labels.len()),
        ));
    }
    check_indices(path, nv, mesh.triangles.iter().flatten().copied())?;
    let check_len = |what: &str, len: usize, want: usize| {
        if len == want {
            Ok(())
        } else {
            Err(invalid(
                path,
                format!("{what} has {len} values, expected {want}"),
            ))
        }
    };
    let mut point = vec![int_array(
        "RegionId",
        vertex_labels(mesh).into_iter().map(i32::from).collect(),
    )];
    if let Some(ids) = &extra.global_node_id {
        check_len("GlobalNodeID", ids.len(), nv)?;
        point.push(int_array("GlobalNodeID", ids.clone()));
    }
    let structure: Vec<i32> = mesh.labels.iter().map(|&l| i32::from(l)).collect();
    let face_id = match &extra.model_face_id {
        Some(ids) => {
            check_len("ModelFaceID", ids.len(), nf)?;
            ids.clone()
        }
        None => structure.clone(),
    };
    let mut cell = vec![
        int_array("StructureId", structure),
        int_array("ModelFaceID", face_id),
    ];
    if let Some(ids) = &extra.global_element_id {
        check_len("GlobalElementID", ids.len(), nf)?;
        cell.push(int_array("GlobalElementID", ids.clone()));
    }
    let piece = PolyDataPiece {
        points: IOBuffer::F64(flat_points(&mesh.vertices)),
        polys: Some(VertexNumbers::XML {
            connectivity: mesh.triangles.iter().flatten().map(|&i| i as u64).collect(),
            offsets: (1..=nf as u64).map(|k| 3 * k).collect(),
        }),
        data: Attributes { point, cell },
        ..Default::default()
    };
    write_piece(path, piece)
}

/// Writes a tetrahedral volume as VTK XML UnstructuredGrid: VTK_TETRA cells,
/// point `GlobalNodeID` (Int32, 1..=N), cell `GlobalElementID` (Int32, 1..=M),
/// cell `ModelRegionID` and `StructureId` (Int32, both the tet's region).
pub fn write_vtu(path: &Path, mesh: &TetMesh) -> Result<()> {
    let (nv, nt) = (mesh.vertices.len(), mesh.tets.len());
    if mesh.regions.len() != nt {
        return Err(invalid(
            path,
            format!("{} regions for {nt} tets", mesh.regions.len()),
        ));
    }
    if nv > i32::MAX as usize || nt > i32::MAX as usize {
        return Err(invalid(path, "too many points or cells for Int32 ids"));
    }
    check_indices(path, nv, mesh.tets.iter().flatten().copied())?;
    let region: Vec<i32> = mesh.regions.iter().map(|&r| i32::from(r)).collect();
    let piece = UnstructuredGridPiece {
        points: IOBuffer::F64(flat_points(&mesh.vertices)),
        cells: Cells {
            cell_verts: VertexNumbers::XML {
                connectivity: mesh.tets.iter().flatten().map(|&i| i as u64).collect(),
                offsets: (1..=nt as u64).map(|k| 4 * k).collect(),
            },
            types: vec![CellType::Tetra; nt],
        },
        data: Attributes {
            point: vec![int_array("GlobalNodeID", (1..=nv as i32).collect())],
            cell: vec![
                int_array("GlobalElementID", (1..=nt as i32).collect()),
                int_array("ModelRegionID", region.clone()),
                int_array("StructureId", region),
            ],
        },
    };
    write_piece(path, piece)
}

/// Wraps one dataset piece as little-endian VTK XML and writes it atomically.
fn write_piece(path: &Path, piece: impl Into<DataSet>) -> Result<()> {
    let vtk = Vtk {
        version: Version::new_xml(1, 0),
        title: String::new(),
        byte_order: ByteOrder::LittleEndian,
        data: DataSet::inline(piece),
        file_path: None,
    };
    write_bytes(path, &xml_bytes(path, vtk)?)
}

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
            let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let n = [
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            ];
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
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

// ---------------------------------------------------------------------------
// Reading: dispatch
// ---------------------------------------------------------------------------

fn ext_of(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

fn read_all(path: &Path) -> Result<Vec<u8>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if bytes.is_empty() {
        return Err(Error::format(path, "empty file"));
    }
    Ok(bytes)
}

/// Reads a triangle surface from `.vtp` (polygons must be triangles), `.vtu`
/// (triangle cells only) or `.stl` (binary or ASCII; vertices welded by exact
/// coordinate equality, label 0). Labels: see the module docs; `convention`
/// says how `ModelFaceID`/`RegionId` values map to internal labels.
pub fn read_surface(path: &Path, convention: LabelConvention) -> Result<TriMesh> {
    match ext_of(path).as_str() {
        "vtp" | "vtu" => {
            let bytes = read_all(path)?;
            let file = parse_vtk_xml(path, &bytes)?;
            surface_from_xml(path, &file, convention)
        }
        "stl" => read_stl(path),
        e => Err(Error::format(
            path,
            format!("unknown surface file extension '{e}' (expected .vtp, .vtu or .stl)"),
        )),
    }
}

/// Reads a tetrahedral volume from `.vtu` (tetrahedra only). Regions come from
/// the cell array `StructureId`, else `ModelRegionID`, else 0.
pub fn read_volume(path: &Path) -> Result<TetMesh> {
    if ext_of(path) != "vtu" {
        return Err(Error::format(
            path,
            format!(
                "unknown volume file extension '{}' (expected .vtu)",
                ext_of(path)
            ),
        ));
    }
    let bytes = read_all(path)?;
    let file = parse_vtk_xml(path, &bytes)?;
    if file.kind != "UnstructuredGrid" {
        return Err(Error::format(
            path,
            format!("expected an UnstructuredGrid, found {}", file.kind),
        ));
    }
    let vertices = file.points(path)?;
    let (conn, sizes) = file.topology(path, "Cells", vertices.len())?;
    let types = file.cell_types(path, sizes.len())?;
    if sizes.is_empty() {
        return Err(Error::format(path, "no cells"));
    }
    let mut tets = Vec::with_capacity(sizes.len());
    let mut k = 0;
    for (c, (&n, &ty)) in sizes.iter().zip(&types).enumerate() {
        if ty != VTK_TETRA || n != 4 {
            return Err(Error::format(
                path,
                format!("cell {c} has VTK type {ty} with {n} points; only tetrahedra (type 10) are supported"),
            ));
        }
        tets.push([conn[k], conn[k + 1], conn[k + 2], conn[k + 3]]);
        k += n;
    }
    let regions = match ["StructureId", "ModelRegionID"]
        .iter()
        .find_map(|n| file.cell_array(n))
    {
        Some(a) => a
            .integers(path, &file)?
            .into_iter()
            .enumerate()
            .map(|(c, v)| {
                u8::try_from(v).map_err(|_| {
                    Error::format(
                        path,
                        format!(
                            "cell array {}: region {v} of cell {c} outside 0..=255",
                            a.name
                        ),
                    )
                })
            })
            .collect::<Result<Vec<u8>>>()?,
        None => vec![0; tets.len()],
    };
    if regions.len() != tets.len() {
        return Err(Error::format(
            path,
            format!("{} region values for {} cells", regions.len(), tets.len()),
        ));
    }
    Ok(TetMesh {
        vertices,
        tets,
        regions,
    })
}

fn surface_from_xml(path: &Path, file: &XmlFile, convention: LabelConvention) -> Result<TriMesh> {
    let vertices = file.points(path)?;
    let (conn, sizes) = match file.kind.as_str() {
        "PolyData" => {
            for other in ["Verts", "Lines", "Strips"] {
                let n = file.piece_count(other);
                if n > 0 {
                    return Err(Error::format(
                        path,
                        format!("{n} {other} cells: only triangle polygons are supported"),
                    ));
                }
            }
            file.topology(path, "Polys", vertices.len())?
        }
        "UnstructuredGrid" => {
            let (conn, sizes) = file.topology(path, "Cells", vertices.len())?;
            let types = file.cell_types(path, sizes.len())?;
            if let Some((c, ty)) = types.iter().enumerate().find(|(_, &t)| t != VTK_TRIANGLE) {
                return Err(Error::format(
                    path,
                    format!("cell {c} has VTK type {ty}; a surface .vtu must hold triangles (type 5) only"),
                ));
            }
            (conn, sizes)
        }
        k => {
            return Err(Error::format(
                path,
                format!("expected PolyData or UnstructuredGrid, found {k}"),
            ))
        }
    };
    if sizes.is_empty() {
        return Err(Error::format(path, "no triangles"));
    }
    if let Some((c, n)) = sizes.iter().enumerate().find(|(_, &n)| n != 3) {
        return Err(Error::format(
            path,
            format!("polygon {c} has {n} vertices; only triangles are supported"),
        ));
    }
    let triangles: Vec<[u32; 3]> = conn.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let nf = triangles.len();
    let map = |name: &str, v: i64, convention: LabelConvention| -> Result<u8> {
        convention.to_internal(v).ok_or_else(|| {
            Error::format(
                path,
                format!("{name} value {v} is not a label in the {convention} convention"),
            )
        })
    };
    let labels = if let Some(a) = file.cell_array("StructureId") {
        let vals = a.integers(path, file)?;
        vals.iter()
            .map(|&v| map("StructureId", v, LabelConvention::ImageChd))
            .collect::<Result<Vec<_>>>()?
    } else if let Some(a) = file
        .cell_array("ModelFaceID")
        .or_else(|| file.cell_array("RegionId"))
    {
        let vals = a.integers(path, file)?;
        vals.iter()
            .map(|&v| map(&a.name, v, convention))
            .collect::<Result<Vec<_>>>()?
    } else if let Some(a) = file.point_array("RegionId") {
        let vals = a.integers(path, file)?;
        if vals.len() != vertices.len() {
            return Err(Error::format(
                path,
                format!(
                    "point RegionId has {} values for {} points",
                    vals.len(),
                    vertices.len()
                ),
            ));
        }
        let mut labels = Vec::with_capacity(nf);
        for (f, t) in triangles.iter().enumerate() {
            let [a, b, c] = t.map(|i| vals[i as usize]);
            if a != b || a != c {
                return Err(Error::format(
                    path,
                    format!("triangle {f} mixes point RegionId values {a}, {b}, {c}"),
                ));
            }
            labels.push(map("RegionId", a, convention)?);
        }
        labels
    } else {
        vec![0; nf]
    };
    if labels.len() != nf {
        return Err(Error::format(
            path,
            format!("{} label values for {nf} triangles", labels.len()),
        ));
    }
    Ok(TriMesh {
        vertices,
        triangles,
        labels,
    })
}

fn read_stl(path: &Path) -> Result<TriMesh> {
    let bytes = read_all(path)?;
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

// ---------------------------------------------------------------------------
// Reading: the VTK XML reader
// ---------------------------------------------------------------------------

#[derive(Clone, Copy, Debug, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "Int8" | "Char" => Scalar::I8,
            "UInt8" | "UnsignedChar" => Scalar::U8,
            "Int16" => Scalar::I16,
            "UInt16" => Scalar::U16,
            "Int32" => Scalar::I32,
            "UInt32" => Scalar::U32,
            "Int64" => Scalar::I64,
            "UInt64" => Scalar::U64,
            "Float32" => Scalar::F32,
            "Float64" => Scalar::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::I64 | Scalar::U64 | Scalar::F64 => 8,
        }
    }
    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }
}

/// Decoded values: floats keep f64, integers keep i64 (exact).
enum Values {
    F(Vec<f64>),
    I(Vec<i64>),
}

#[derive(Debug)]
struct XmlArray {
    /// Element holding it: PointData, CellData, Points, Polys, Cells, FieldData...
    parent: String,
    name: String,
    ty: Option<Scalar>,
    type_name: String,
    ncomp: usize,
    format: String,
    offset: Option<usize>,
    text: Vec<u8>,
}

#[derive(Debug, Default)]
struct XmlFile {
    kind: String,
    big_endian: bool,
    header64: bool,
    zlib: bool,
    /// Piece attributes (NumberOfPoints, NumberOfPolys, ...).
    piece: HashMap<String, String>,
    arrays: Vec<XmlArray>,
    /// Appended payload (after the `_`), and whether it is base64.
    appended: Option<(Vec<u8>, bool)>,
}

fn attr_map(path: &Path, e: &quick_xml::events::BytesStart) -> Result<HashMap<String, String>> {
    let mut m = HashMap::new();
    for a in e.attributes() {
        let a = a.map_err(|err| Error::format(path, format!("garbled XML attribute: {err}")))?;
        let key = String::from_utf8_lossy(a.key.as_ref()).into_owned();
        let val = a
            .unescape_value()
            .map_err(|err| Error::format(path, format!("garbled XML attribute value: {err}")))?;
        m.insert(key, val.into_owned());
    }
    Ok(m)
}

fn find_bytes(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

fn rfind_bytes(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).rposition(|w| w == needle)
}

/// Parses the XML structure (not the arrays' values).
fn parse_vtk_xml(path: &Path, bytes: &[u8]) -> Result<XmlFile> {
    use quick_xml::events::Event;
    let mut file = XmlFile::default();
    // The appended section may hold raw bytes: cut it off before parsing.
    let xml_end = match find_bytes(bytes, b"<AppendedData") {
        Some(start) => {
            let head = &bytes[start..];
            let gt = find_bytes(head, b">")
                .ok_or_else(|| Error::format(path, "truncated <AppendedData> element"))?;
            let tag = String::from_utf8_lossy(&head[..gt]).into_owned();
            let base64 = !tag.contains("\"raw\"");
            let after = &head[gt + 1..];
            let us = after
                .iter()
                .position(|&b| b == b'_')
                .ok_or_else(|| Error::format(path, "appended data has no '_' marker"))?;
            let payload = &after[us + 1..];
            let close = rfind_bytes(payload, b"</AppendedData>")
                .ok_or_else(|| Error::format(path, "truncated file: no </AppendedData>"))?;
            let mut data = payload[..close].to_vec();
            if base64 {
                while data.last().is_some_and(|b| b.is_ascii_whitespace()) {
                    data.pop();
                }
            }
            file.appended = Some((data, base64));
            start
        }
        None => bytes.len(),
    };
    let mut reader = quick_xml::Reader::from_reader(&bytes[..xml_end]);
    let mut stack: Vec<String> = Vec::new();
    let mut current: Option<XmlArray> = None;
    let mut saw_root = false;
    let mut closed_root = false;
    let mut pieces = 0;
    loop {
        let ev = reader.read_event().map_err(|e| {
            Error::format(
                path,
                format!("garbled XML at byte {}: {e}", reader.buffer_position()),
            )
        })?;
        let (start, empty) = match &ev {
            Event::Start(e) => (Some(e.clone()), false),
            Event::Empty(e) => (Some(e.clone()), true),
            _ => (None, false),
        };
        if let Some(e) = start {
            let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
            let attrs = attr_map(path, &e)?;
            if !saw_root {
                if name != "VTKFile" {
                    return Err(Error::format(
                        path,
                        format!("not a VTK XML file: first element is <{name}>"),
                    ));
                }
                saw_root = true;
                file.kind = attrs.get("type").cloned().unwrap_or_default();
                file.big_endian = attrs.get("byte_order").is_some_and(|b| b == "BigEndian");
                file.header64 = attrs.get("header_type").is_some_and(|h| h == "UInt64");
                match attrs.get("compressor").map(String::as_str) {
                    None | Some("") => {}
                    Some("vtkZLibDataCompressor") => file.zlib = true,
                    Some(c) => {
                        return Err(Error::format(
                            path,
                            format!("unsupported compressor {c} (only zlib)"),
                        ))
                    }
                }
            } else if name == "Piece" {
                pieces += 1;
                if pieces > 1 {
                    return Err(Error::format(
                        path,
                        "more than one <Piece>: multi-piece files are not supported",
                    ));
                }
                file.piece = attrs.clone();
            } else if name == "DataArray" {
                let type_name = attrs.get("type").cloned().unwrap_or_default();
                let ncomp = match attrs.get("NumberOfComponents") {
                    Some(n) => n.trim().parse().map_err(|_| {
                        Error::format(path, format!("bad NumberOfComponents '{n}'"))
                    })?,
                    None => 1,
                };
                let offset =
                    match attrs.get("offset") {
                        Some(o) => Some(o.trim().parse().map_err(|_| {
                            Error::format(path, format!("bad appended offset '{o}'"))
                        })?),
                        None => None,
                    };
                let arr = XmlArray {
                    parent: stack.last().cloned().unwrap_or_default(),
                    name: attrs.get("Name").cloned().unwrap_or_default(),
                    ty: Scalar::parse(&type_name),
                    type_name,
                    ncomp,
                    format: attrs
                        .get("format")
                        .cloned()
                        .unwrap_or_else(|| "ascii".into()),
                    offset,
                    text: Vec::new(),
                };
                if empty {
                    file.arrays.push(arr);
                } else {
                    current = Some(arr);
                }
            }
            if !empty {
                stack.push(name);
            }
            continue;
        }
        match ev {
            Event::Text(t) => {
                if let (Some(arr), Some("DataArray")) =
                    (current.as_mut(), stack.last().map(String::as_str))
                {
                    arr.text.extend_from_slice(&t);
                }
            }
            Event::CData(t) => {
                if let Some(arr) = current.as_mut() {
                    arr.text.extend_from_slice(&t);
                }
            }
            Event::End(e) => {
                let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
                if stack.pop().as_deref() != Some(name.as_str()) {
                    return Err(Error::format(
                        path,
                        format!("garbled XML: unexpected </{name}>"),
                    ));
                }
                if name == "DataArray" {
                    if let Some(arr) = current.take() {
                        file.arrays.push(arr);
                    }
                }
                if name == "VTKFile" {
                    closed_root = true;
                }
            }
            Event::Eof => break,
            _ => {}
        }
    }
    if !saw_root {
        return Err(Error::format(
            path,
            "not a VTK XML file (no <VTKFile> element)",
        ));
    }
    if file.appended.is_none() && !closed_root {
        return Err(Error::format(path, "truncated XML: no closing </VTKFile>"));
    }
    if file.appended.is_some() && stack.first().map(String::as_str) != Some("VTKFile") {
        return Err(Error::format(path, "garbled XML before <AppendedData>"));
    }
    if pieces == 0 {
        return Err(Error::format(path, "no <Piece> element"));
    }
    Ok(file)
}

/// Decodes base64 that may be several separately padded streams back to back
/// (VTK encodes compression headers and data blocks separately).
fn b64_segments(path: &Path, what: &str, text: &[u8]) -> Result<Vec<u8>> {
    let clean: Vec<u8> = text
        .iter()
        .copied()
        .filter(|b| !b.is_ascii_whitespace())
        .collect();
    let mut out = Vec::with_capacity(clean.len() / 4 * 3);
    let mut start = 0;
    let mut i = 0;
    while i < clean.len() {
        if clean[i] == b'=' {
            while i < clean.len() && clean[i] == b'=' {
                i += 1;
            }
            decode_b64_into(path, what, &clean[start..i], &mut out)?;
            start = i;
        } else {
            i += 1;
        }
    }
    if start < clean.len() {
        decode_b64_into(path, what, &clean[start..], &mut out)?;
    }
    Ok(out)
}

fn decode_b64_into(path: &Path, what: &str, seg: &[u8], out: &mut Vec<u8>) -> Result<()> {
    let v = B64.decode(seg).map_err(|e| {
        Error::format(
            path,
            format!("array {what}: bad base64 data ({e}); truncated or garbled file?"),
        )
    })?;
    out.extend_from_slice(&v);
    Ok(())
}

impl XmlFile {
    fn piece_count(&self, key: &str) -> usize {
        let attr = format!("NumberOf{key}");
        self.piece
            .get(&attr)
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or(0)
    }

    fn array_in(&self, parent: &str, name: &str) -> Option<&XmlArray> {
        self.arrays
            .iter()
            .find(|a| a.parent == parent && a.name == name)
    }
    fn cell_array(&self, name: &str) -> Option<&XmlArray> {
        self.array_in("CellData", name)
    }
    fn point_array(&self, name: &str) -> Option<&XmlArray> {
        self.array_in("PointData", name)
    }

    fn header_num(&self, b: &[u8]) -> usize {
        if self.header64 {
            let a: [u8; 8] = b[..8].try_into().unwrap();
            (if self.big_endian {
                u64::from_be_bytes(a)
            } else {
                u64::from_le_bytes(a)
            }) as usize
        } else {
            let a: [u8; 4] = b[..4].try_into().unwrap();
            (if self.big_endian {
                u32::from_be_bytes(a)
            } else {
                u32::from_le_bytes(a)
            }) as usize
        }
    }

    /// The raw (encoded) bytes of an appended array: from its offset to the
    /// next array's offset.
    fn appended_slice(&self, path: &Path, arr: &XmlArray) -> Result<(&[u8], bool)> {
        let (data, base64) = self.appended.as_ref().ok_or_else(|| {
            Error::format(
                path,
                format!(
                    "array {} is appended but the file has no <AppendedData>",
                    arr.name
                ),
            )
        })?;
        let off = arr.offset.ok_or_else(|| {
            Error::format(path, format!("appended array {} has no offset", arr.name))
        })?;
        if off > data.len() {
            return Err(Error::format(
                path,
                format!(
                    "array {}: offset {off} beyond the appended data ({} bytes); truncated file?",
                    arr.name,
                    data.len()
                ),
            ));
        }
        let end = self
            .arrays
            .iter()
            .filter_map(|a| a.offset)
            .filter(|&o| o > off)
            .min()
            .unwrap_or(data.len())
            .min(data.len());
        Ok((&data[off..end], *base64))
    }

    /// Decoded bytes (header removed, decompressed) of a binary array.
    fn binary_bytes(&self, path: &Path, arr: &XmlArray) -> Result<Vec<u8>> {
        let raw: Vec<u8> = if arr.format == "appended" {
            let (slice, base64) = self.appended_slice(path, arr)?;
            if base64 {
                b64_segments(path, &arr.name, slice)?
            } else {
                slice.to_vec()
            }
        } else {
            b64_segments(path, &arr.name, &arr.text)?
        };
        let h = if self.header64 { 8 } else { 4 };
        let short = || {
            Error::format(
                path,
                format!(
                    "array {}: binary data shorter than its header says; truncated file?",
                    arr.name
                ),
            )
        };
        if raw.len() < h {
            return Err(short());
        }
        if !self.zlib {
            let n = self.header_num(&raw);
            if raw.len() - h < n {
                return Err(short());
            }
            return Ok(raw[h..h + n].to_vec());
        }
        let nblocks = self.header_num(&raw);
        let hlen = (3usize.checked_add(nblocks).ok_or_else(short)?)
            .checked_mul(h)
            .ok_or_else(short)?;
        if raw.len() < hlen {
            return Err(short());
        }
        let block = self.header_num(&raw[h..]);
        let last = self.header_num(&raw[2 * h..]);
        let mut out = Vec::new();
        let mut pos = hlen;
        for b in 0..nblocks {
            let csize = self.header_num(&raw[(3 + b) * h..]);
            if raw.len() - pos < csize {
                return Err(short());
            }
            let want = if b + 1 == nblocks && last != 0 {
                last
            } else {
                block
            };
            let before = out.len();
            flate2::read::ZlibDecoder::new(&raw[pos..pos + csize])
                .take((want as u64).saturating_add(1))
                .read_to_end(&mut out)
                .map_err(|e| {
                    Error::format(
                        path,
                        format!(
                            "array {}: bad zlib data ({e}); truncated or garbled file?",
                            arr.name
                        ),
                    )
                })?;
            if out.len() - before != want {
                return Err(Error::format(
                    path,
                    format!(
                        "array {}: zlib block {b} inflates to {} bytes, expected {want}",
                        arr.name,
                        out.len() - before
                    ),
                ));
            }
            pos += csize;
        }
        Ok(out)
    }

    fn values(&self, path: &Path, arr: &XmlArray) -> Result<Values> {
        let ty = arr.ty.ok_or_else(|| {
            Error::format(
                path,
                format!("array {}: unsupported type '{}'", arr.name, arr.type_name),
            )
        })?;
        match arr.format.as_str() {
            "ascii" => {
                let text = std::str::from_utf8(&arr.text).map_err(|_| {
                    Error::format(path, format!("array {}: non-text ASCII data", arr.name))
                })?;
                let bad = |tok: &str| {
                    Error::format(path, format!("array {}: bad number '{tok}'", arr.name))
                };
                if ty.is_float() {
                    text.split_ascii_whitespace()
                        .map(|t| t.parse::<f64>().map_err(|_| bad(t)))
                        .collect::<Result<Vec<_>>>()
                        .map(Values::F)
                } else {
                    text.split_ascii_whitespace()
                        .map(|t| t.parse::<i64>().map_err(|_| bad(t)))
                        .collect::<Result<Vec<_>>>()
                        .map(Values::I)
                }
            }
            "binary" | "appended" => {
                let bytes = self.binary_bytes(path, arr)?;
                let s = ty.size();
                if bytes.len() % s != 0 {
                    return Err(Error::format(
                        path,
                        format!(
                            "array {}: {} bytes is not a whole number of {} values",
                            arr.name,
                            bytes.len(),
                            arr.type_name
                        ),
                    ));
                }
                let be = self.big_endian;
                let chunk = |c: &[u8]| -> [u8; 8] {
                    let mut a = [0u8; 8];
                    if be {
                        for (k, &b) in c.iter().rev().enumerate() {
                            a[k] = b;
                        }
                    } else {
                        a[..c.len()].copy_from_slice(c);
                    }
                    a
                };
                let it = bytes.chunks_exact(s).map(chunk);
                Ok(match ty {
                    Scalar::F32 => Values::F(
                        it.map(|a| f32::from_le_bytes(a[..4].try_into().unwrap()) as f64)
                            .collect(),
                    ),
                    Scalar::F64 => Values::F(it.map(f64::from_le_bytes).collect()),
                    Scalar::I8 => Values::I(it.map(|a| a[0] as i8 as i64).collect()),
                    Scalar::U8 => Values::I(it.map(|a| a[0] as i64).collect()),
                    Scalar::I16 => Values::I(
                        it.map(|a| i16::from_le_bytes([a[0], a[1]]) as i64)
                            .collect(),
                    ),
                    Scalar::U16 => Values::I(
                        it.map(|a| u16::from_le_bytes([a[0], a[1]]) as i64)
                            .collect(),
                    ),
                    Scalar::I32 => Values::I(
                        it.map(|a| i32::from_le_bytes(a[..4].try_into().unwrap()) as i64)
                            .collect(),
                    ),
                    Scalar::U32 => Values::I(
                        it.map(|a| u32::from_le_bytes(a[..4].try_into().unwrap()) as i64)
                            .collect(),
                    ),
                    Scalar::I64 => Values::I(it.map(i64::from_le_bytes).collect()),
                    Scalar::U64 => Values::I(
                        it.map(|a| i64::try_from(u64::from_le_bytes(a)).unwrap_or(-1))
                            .collect(),
                    ),
                })
            }
            f => Err(Error::format(
                path,
                format!("array {}: unknown format '{f}'", arr.name),
            )),
        }
    }

    fn required<'a>(&'a self, path: &Path, parent: &str, name: &str) -> Result<&'a XmlArray> {
        self.array_in(parent, name)
            .or_else(|| {
                if parent == "Points" {
                    self.arrays.iter().find(|a| a.parent == "Points")
                } else {
                    None
                }
            })
            .ok_or_else(|| Error::format(path, format!("missing <{parent}> array {name}")))
    }

    fn points(&self, path: &Path) -> Result<Vec<[f64; 3]>> {
        let n = self.piece_count("Points");
        if n == 0 {
            return Err(Error::format(path, "no points"));
        }
        let arr = self.required(path, "Points", "Points")?;
        if arr.ncomp != 3 {
            return Err(Error::format(
                path,
                format!("points have {} components, expected 3", arr.ncomp),
            ));
        }
        let vals: Vec<f64> = match self.values(path, arr)? {
            Values::F(v) => v,
            Values::I(v) => v.into_iter().map(|x| x as f64).collect(),
        };
        if n.checked_mul(3) != Some(vals.len()) {
            return Err(Error::format(
                path,
                format!(
                    "{} point coordinates for {n} points; truncated file?",
                    vals.len()
                ),
            ));
        }
        if let Some(i) = vals.iter().position(|x| !x.is_finite()) {
            return Err(Error::format(
                path,
                format!("point {} has a non-finite coordinate ({})", i / 3, vals[i]),
            ));
        }
        Ok(vals.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
    }

    /// Connectivity (checked against `npoints`) and cell sizes of a topology element.
    fn topology(
        &self,
        path: &Path,
        parent: &str,
        npoints: usize,
    ) -> Result<(Vec<u32>, Vec<usize>)> {
        let ncells = self.piece_count(if parent == "Cells" { "Cells" } else { parent });
        if ncells == 0 {
            return Ok((Vec::new(), Vec::new()));
        }
        let conn = self
            .required(path, parent, "connectivity")?
            .integers(path, self)?;
        let offsets = self
            .required(path, parent, "offsets")?
            .integers(path, self)?;
        if offsets.len() != ncells {
            return Err(Error::format(
                path,
                format!(
                    "{} offsets for {ncells} cells; truncated file?",
                    offsets.len()
                ),
            ));
        }
        let mut sizes = Vec::with_capacity(ncells);
        let mut prev = 0i64;
        for (c, &o) in offsets.iter().enumerate() {
            if o < prev || o as usize > conn.len() {
                return Err(Error::format(
                    path,
                    format!(
                        "cell {c}: offset {o} out of range (connectivity has {} entries)",
                        conn.len()
                    ),
                ));
            }
            sizes.push((o - prev) as usize);
            prev = o;
        }
        let used = prev as usize;
        let conn = conn[..used]
            .iter()
            .map(|&i| {
                if i < 0 || i as usize >= npoints {
                    Err(Error::format(
                        path,
                        format!("point index {i} out of range ({npoints} points)"),
                    ))
                } else {
                    Ok(i as u32)
                }
            })
            .collect::<Result<Vec<u32>>>()?;
        Ok((conn, sizes))
    }

    fn cell_types(&self, path: &Path, ncells: usize) -> Result<Vec<u8>> {
        if ncells == 0 {
            return Ok(Vec::new());
        }
        let t = self
            .required(path, "Cells", "types")?
            .integers(path, self)?;
        if t.len() != ncells {
            return Err(Error::format(
                path,
                format!("{} cell types for {ncells} cells", t.len()),
            ));
        }
        Ok(t.into_iter()
            .map(|x| u8::try_from(x).unwrap_or(0))
            .collect())
    }
}

impl XmlArray {
    /// The values as integers; float arrays must hold integral values.
    fn integers(&self, path: &Path, file: &XmlFile) -> Result<Vec<i64>> {
        match file.values(path, self)? {
            Values::I(v) => Ok(v),
            Values::F(v) => v
                .into_iter()
                .map(|x| {
                    if x.fract() == 0.0 && x.abs() < 9.0e15 {
                        Ok(x as i64)
                    } else {
                        Err(Error::format(
                            path,
                            format!("array {}: value {x} is not an integer", self.name),
                        ))
                    }
                })
                .collect(),
        }
    }
}
