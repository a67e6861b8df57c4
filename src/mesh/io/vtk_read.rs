//! The VTK XML reader (see the [module docs](super)): [`parse_vtk_xml`] reads
//! the file's structure (elements, attributes, the arrays' encoded text and
//! the appended payload); arrays are decoded on demand ([`XmlFile::values`]).

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

use base64::engine::general_purpose::STANDARD as B64;
use base64::Engine;
use quick_xml::events::{BytesEnd, BytesStart, Event};

use super::{ext_of, read_all};
use crate::base::anatomy::LabelConvention;
use crate::base::error::{Error, Result};
use crate::mesh::{TetMesh, TriMesh};

/// The most values one array may decode to: 2^25 (256 MiB as f64 or i64;
/// the connectivity of 8 million tets, the coordinates of 11 million
/// points), so no file, however it lies, makes the reader hold more than
/// about a GiB.
const MAX_ARRAY_VALUES: usize = 1 << 25;

/// VTK cell type codes used here.
const VTK_TRIANGLE: u8 = 5;
const VTK_TETRA: u8 = 10;

// ---------------------------------------------------------------------------
// Meshes from a parsed file
// ---------------------------------------------------------------------------

/// Reads a triangle surface from a `.vtp` or `.vtu` file (see
/// [`super::read_surface`]).
pub(super) fn read_vtk_surface(path: &Path, convention: LabelConvention) -> Result<TriMesh> {
    let bytes = read_all(path)?;
    let file = parse_vtk_xml(path, &bytes)?;
    surface_from_xml(path, &file, convention)
}

/// The patch complex of a conforming mesh as `chdmesh` writes it
/// (`surfaces.vtp`): every boundary and interface face once, labelled with
/// the structure inside it (`StructureId`), and the label outside it (0:
/// background) from `ModelFaceID`, which is 10 x inside + outside for a
/// patch, 100 or more for a cap (background outside) and 90 for the
/// epicardium's part of the solid's base (the myocardium inside,
/// background outside). `None` when the
/// file is no such complex (a face whose `ModelFaceID` follows neither
/// rule, as in svMultiPhysics' face-numbered files).
pub fn read_patch_complex(path: &Path) -> Result<Option<(TriMesh, Vec<u8>)>> {
    if ext_of(path) != "vtp" {
        return Ok(None);
    }
    let bytes = read_all(path)?;
    let file = parse_vtk_xml(path, &bytes)?;
    let (Some(_), Some(ids)) = (
        file.cell_array("StructureId"),
        file.cell_array("ModelFaceID"),
    ) else {
        return Ok(None);
    };
    let ids = ids.integers(path, &file)?;
    if !ids.iter().any(|&v| v >= 10) {
        return Ok(None);
    }
    let mesh = surface_from_xml(path, &file, LabelConvention::ImageChd)?;
    // Each face's outside label, or None for a face that follows neither rule
    // (then the file is some other labelled surface, read as such).
    let outside: Option<Vec<u8>> = ids
        .iter()
        .zip(&mesh.labels)
        .map(|(&id, &inside)| match id {
            100.. if inside != 0 => Some(0),
            id if id == i64::from(crate::mesh::SOLID_BASE_TAG)
                && inside == crate::base::anatomy::Structure::Myo.label() =>
            {
                Some(0)
            }
            10..=79
                if inside != 0
                    && id / 10 == i64::from(inside)
                    && id % 10 <= 7
                    && id % 10 != id / 10 =>
            {
                Some((id % 10) as u8)
            }
            _ => None,
        })
        .collect();
    let Some(outside) = outside else {
        return Ok(None);
    };
    Ok(Some((mesh, outside)))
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
    if file.kind != DatasetKind::UnstructuredGrid {
        return Err(Error::format(
            path,
            format!("expected an UnstructuredGrid, found {}", file.kind),
        ));
    }
    let vertices = file.points(path)?;
    let tets = volume_tets(path, &file, vertices.len())?;
    let regions = volume_regions(path, &file, tets.len())?;
    Ok(TetMesh {
        vertices,
        tets,
        regions,
    })
}

/// The cells of a volume, which must all be tetrahedra.
fn volume_tets(path: &Path, file: &XmlFile, npoints: usize) -> Result<Vec<[u32; 4]>> {
    let (conn, sizes) = file.topology(path, Section::Cells, npoints)?;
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
    Ok(tets)
}

/// The region of each tet: `StructureId`, else `ModelRegionID`, else 0.
fn volume_regions(path: &Path, file: &XmlFile, ntets: usize) -> Result<Vec<u8>> {
    let regions = match ["StructureId", "ModelRegionID"]
        .iter()
        .find_map(|n| file.cell_array(n))
    {
        Some(a) => a
            .integers(path, file)?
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
        None => vec![0; ntets],
    };
    if regions.len() != ntets {
        return Err(Error::format(
            path,
            format!("{} region values for {ntets} cells", regions.len()),
        ));
    }
    Ok(regions)
}

fn surface_from_xml(path: &Path, file: &XmlFile, convention: LabelConvention) -> Result<TriMesh> {
    let vertices = file.points(path)?;
    let (conn, sizes) = surface_topology(path, file, vertices.len())?;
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
    let labels = surface_labels(path, file, &triangles, vertices.len(), convention)?;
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

/// Connectivity and cell sizes of a surface: the polygons of PolyData (no
/// verts, lines or strips), or the cells of an UnstructuredGrid (triangles).
fn surface_topology(path: &Path, file: &XmlFile, npoints: usize) -> Result<(Vec<u32>, Vec<usize>)> {
    match &file.kind {
        DatasetKind::PolyData => {
            for other in [Section::Verts, Section::Lines, Section::Strips] {
                let n = file.piece_count(other);
                if n > 0 {
                    return Err(Error::format(
                        path,
                        format!(
                            "{n} {} cells: only triangle polygons are supported",
                            other.name()
                        ),
                    ));
                }
            }
            file.topology(path, Section::Polys, npoints)
        }
        DatasetKind::UnstructuredGrid => {
            let (conn, sizes) = file.topology(path, Section::Cells, npoints)?;
            let types = file.cell_types(path, sizes.len())?;
            if let Some((c, ty)) = types.iter().enumerate().find(|(_, &t)| t != VTK_TRIANGLE) {
                return Err(Error::format(
                    path,
                    format!("cell {c} has VTK type {ty}; a surface .vtu must hold triangles (type 5) only"),
                ));
            }
            Ok((conn, sizes))
        }
        k => Err(Error::format(
            path,
            format!("expected PolyData or UnstructuredGrid, found {k}"),
        )),
    }
}

/// A file value of the array `name` as an internal label.
fn label_of(path: &Path, name: &str, v: i64, convention: LabelConvention) -> Result<u8> {
    convention.to_internal(v).ok_or_else(|| {
        Error::format(
            path,
            format!("{name} value {v} is not a label in the {convention} convention"),
        )
    })
}

/// The label of each triangle, from the first label array present (see the
/// module docs).
fn surface_labels(
    path: &Path,
    file: &XmlFile,
    triangles: &[[u32; 3]],
    npoints: usize,
    convention: LabelConvention,
) -> Result<Vec<u8>> {
    if let Some(a) = file.cell_array("StructureId") {
        let vals = a.integers(path, file)?;
        vals.iter()
            .map(|&v| label_of(path, "StructureId", v, LabelConvention::ImageChd))
            .collect()
    } else if let Some(a) = file
        .cell_array("ModelFaceID")
        .or_else(|| file.cell_array("RegionId"))
    {
        let vals = a.integers(path, file)?;
        vals.iter()
            .map(|&v| label_of(path, &a.name, v, convention))
            .collect()
    } else if let Some(a) = file.point_array("RegionId") {
        let vals = a.integers(path, file)?;
        point_region_labels(path, &vals, triangles, npoints, convention)
    } else {
        Ok(vec![0; triangles.len()])
    }
}

/// Triangle labels from the point array `RegionId`: each triangle takes its
/// corners' common value.
fn point_region_labels(
    path: &Path,
    vals: &[i64],
    triangles: &[[u32; 3]],
    npoints: usize,
    convention: LabelConvention,
) -> Result<Vec<u8>> {
    if vals.len() != npoints {
        return Err(Error::format(
            path,
            format!(
                "point RegionId has {} values for {npoints} points",
                vals.len()
            ),
        ));
    }
    let mut labels = Vec::with_capacity(triangles.len());
    for (f, t) in triangles.iter().enumerate() {
        let [a, b, c] = t.map(|i| vals[i as usize]);
        if a != b || a != c {
            return Err(Error::format(
                path,
                format!("triangle {f} mixes point RegionId values {a}, {b}, {c}"),
            ));
        }
        labels.push(label_of(path, "RegionId", a, convention)?);
    }
    Ok(labels)
}

// ---------------------------------------------------------------------------
// The file's structure
// ---------------------------------------------------------------------------

/// The numeric scalar types of VTK's `type` attribute.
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
    /// VTK's name of the type.
    fn name(self) -> &'static str {
        match self {
            Scalar::I8 => "Int8",
            Scalar::U8 => "UInt8",
            Scalar::I16 => "Int16",
            Scalar::U16 => "UInt16",
            Scalar::I32 => "Int32",
            Scalar::U32 => "UInt32",
            Scalar::I64 => "Int64",
            Scalar::U64 => "UInt64",
            Scalar::F32 => "Float32",
            Scalar::F64 => "Float64",
        }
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

/// An array's `type`: a numeric scalar, or another type (such as the
/// `String` of field data), an error only when the array's values are read.
#[derive(Clone, Debug, PartialEq)]
enum DataType {
    Scalar(Scalar),
    Unsupported(String),
}

impl DataType {
    fn parse(s: Option<&String>) -> DataType {
        let s = s.map_or("", String::as_str);
        Scalar::parse(s).map_or_else(|| DataType::Unsupported(s.to_string()), DataType::Scalar)
    }
}

/// An array's `format` attribute (`ascii` when absent); an unknown one is
/// an error only when the array's values are read.
#[derive(Clone, Debug, PartialEq)]
enum Encoding {
    Ascii,
    Binary,
    Appended,
    Unknown(String),
}

impl Encoding {
    fn parse(s: Option<&String>) -> Encoding {
        match s.map(String::as_str) {
            None | Some("ascii") => Encoding::Ascii,
            Some("binary") => Encoding::Binary,
            Some("appended") => Encoding::Appended,
            Some(f) => Encoding::Unknown(f.to_string()),
        }
    }
}

/// The `type` attribute of `<VTKFile>`.
#[derive(Clone, Debug, Default, PartialEq)]
enum DatasetKind {
    PolyData,
    UnstructuredGrid,
    /// No `type` attribute.
    #[default]
    Missing,
    Other(String),
}

impl DatasetKind {
    fn parse(s: Option<&String>) -> DatasetKind {
        match s.map(String::as_str) {
            None => DatasetKind::Missing,
            Some("PolyData") => DatasetKind::PolyData,
            Some("UnstructuredGrid") => DatasetKind::UnstructuredGrid,
            Some(k) => DatasetKind::Other(k.to_string()),
        }
    }
}

impl std::fmt::Display for DatasetKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            DatasetKind::PolyData => "PolyData",
            DatasetKind::UnstructuredGrid => "UnstructuredGrid",
            DatasetKind::Missing => "",
            DatasetKind::Other(k) => k,
        })
    }
}

/// `byte_order`: little endian unless `BigEndian`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
enum Endian {
    #[default]
    Little,
    Big,
}

/// `header_type` of binary blocks: UInt32 unless `UInt64`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
enum HeaderType {
    #[default]
    UInt32,
    UInt64,
}

impl HeaderType {
    fn size(self) -> usize {
        match self {
            HeaderType::UInt32 => 4,
            HeaderType::UInt64 => 8,
        }
    }
}

/// `compressor`: none, or `vtkZLibDataCompressor` (others are errors).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
enum Compressor {
    #[default]
    None,
    ZLib,
}

/// The element that holds a `<DataArray>`.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Section {
    PointData,
    CellData,
    Points,
    Verts,
    Lines,
    Strips,
    Polys,
    Cells,
    /// Any other element (FieldData, ...): never looked up.
    Other,
}

impl Section {
    const NAMED: [Section; 8] = [
        Section::PointData,
        Section::CellData,
        Section::Points,
        Section::Verts,
        Section::Lines,
        Section::Strips,
        Section::Polys,
        Section::Cells,
    ];
    fn name(self) -> &'static str {
        match self {
            Section::PointData => "PointData",
            Section::CellData => "CellData",
            Section::Points => "Points",
            Section::Verts => "Verts",
            Section::Lines => "Lines",
            Section::Strips => "Strips",
            Section::Polys => "Polys",
            Section::Cells => "Cells",
            Section::Other => "other",
        }
    }
    fn from_name(s: &str) -> Section {
        Section::NAMED
            .into_iter()
            .find(|x| x.name() == s)
            .unwrap_or(Section::Other)
    }
}

/// Decoded values: floats keep f64, integers keep i64 (exact).
enum Values {
    F(Vec<f64>),
    I(Vec<i64>),
}

#[derive(Debug)]
struct XmlArray {
    /// Element holding it.
    parent: Section,
    name: String,
    ty: DataType,
    ncomp: usize,
    encoding: Encoding,
    offset: Option<usize>,
    text: Vec<u8>,
}

/// Whether the appended payload is base64 or raw bytes.
#[derive(Clone, Copy, Debug, PartialEq)]
enum AppendedEncoding {
    Base64,
    Raw,
}

/// The appended payload (after the `_`).
#[derive(Debug)]
struct Appended {
    data: Vec<u8>,
    encoding: AppendedEncoding,
}

#[derive(Debug, Default)]
struct XmlFile {
    kind: DatasetKind,
    byte_order: Endian,
    header: HeaderType,
    compressor: Compressor,
    /// Piece attributes (NumberOfPoints, NumberOfPolys, ...).
    piece: HashMap<String, String>,
    arrays: Vec<XmlArray>,
    appended: Option<Appended>,
}

fn attr_map(path: &Path, e: &BytesStart) -> Result<HashMap<String, String>> {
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

/// The appended section, which may hold raw bytes, is cut off before the XML
/// is parsed: returns where the XML ends and the appended payload.
fn split_appended(path: &Path, bytes: &[u8]) -> Result<(usize, Option<Appended>)> {
    let Some(start) = find_bytes(bytes, b"<AppendedData") else {
        return Ok((bytes.len(), None));
    };
    let head = &bytes[start..];
    let gt = find_bytes(head, b">")
        .ok_or_else(|| Error::format(path, "truncated <AppendedData> element"))?;
    let tag = String::from_utf8_lossy(&head[..gt]).into_owned();
    let encoding = if tag.contains("\"raw\"") {
        AppendedEncoding::Raw
    } else {
        AppendedEncoding::Base64
    };
    let after = &head[gt + 1..];
    let us = after
        .iter()
        .position(|&b| b == b'_')
        .ok_or_else(|| Error::format(path, "appended data has no '_' marker"))?;
    let payload = &after[us + 1..];
    let close = rfind_bytes(payload, b"</AppendedData>")
        .ok_or_else(|| Error::format(path, "truncated file: no </AppendedData>"))?;
    let mut data = payload[..close].to_vec();
    if encoding == AppendedEncoding::Base64 {
        while data.last().is_some_and(|b| b.is_ascii_whitespace()) {
            data.pop();
        }
    }
    Ok((start, Some(Appended { data, encoding })))
}

/// Parses the XML structure (not the arrays' values).
fn parse_vtk_xml(path: &Path, bytes: &[u8]) -> Result<XmlFile> {
    let (xml_end, appended) = split_appended(path, bytes)?;
    let mut parser = Parser {
        path,
        file: XmlFile {
            appended,
            ..XmlFile::default()
        },
        stack: Vec::new(),
        current: None,
        saw_root: false,
        closed_root: false,
        pieces: 0,
    };
    let mut reader = quick_xml::Reader::from_reader(&bytes[..xml_end]);
    loop {
        let ev = reader.read_event().map_err(|e| {
            Error::format(
                path,
                format!("garbled XML at byte {}: {e}", reader.buffer_position()),
            )
        })?;
        match ev {
            Event::Start(e) => parser.start(&e, false)?,
            Event::Empty(e) => parser.start(&e, true)?,
            Event::Text(t) => parser.text(&t),
            Event::CData(t) => parser.cdata(&t),
            Event::End(e) => parser.end(&e)?,
            Event::Eof => break,
            _ => {}
        }
    }
    parser.finish()
}

/// The state of [`parse_vtk_xml`] between XML events.
struct Parser<'p> {
    path: &'p Path,
    file: XmlFile,
    /// Names of the open elements.
    stack: Vec<String>,
    /// The `<DataArray>` being read.
    current: Option<XmlArray>,
    saw_root: bool,
    closed_root: bool,
    pieces: usize,
}

impl Parser<'_> {
    fn start(&mut self, e: &BytesStart, empty: bool) -> Result<()> {
        let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
        let attrs = attr_map(self.path, e)?;
        if !self.saw_root {
            self.root(&name, &attrs)?;
        } else if name == "Piece" {
            self.pieces += 1;
            if self.pieces > 1 {
                return Err(Error::format(
                    self.path,
                    "more than one <Piece>: multi-piece files are not supported",
                ));
            }
            self.file.piece = attrs;
        } else if name == "DataArray" {
            let arr = self.data_array(&attrs)?;
            if empty {
                self.file.arrays.push(arr);
            } else {
                self.current = Some(arr);
            }
        }
        if !empty {
            self.stack.push(name);
        }
        Ok(())
    }

    /// The `<VTKFile>` element: dataset type, byte order, header type, compressor.
    fn root(&mut self, name: &str, attrs: &HashMap<String, String>) -> Result<()> {
        if name != "VTKFile" {
            return Err(Error::format(
                self.path,
                format!("not a VTK XML file: first element is <{name}>"),
            ));
        }
        self.saw_root = true;
        let file = &mut self.file;
        file.kind = DatasetKind::parse(attrs.get("type"));
        if attrs.get("byte_order").is_some_and(|b| b == "BigEndian") {
            file.byte_order = Endian::Big;
        }
        if attrs.get("header_type").is_some_and(|h| h == "UInt64") {
            file.header = HeaderType::UInt64;
        }
        file.compressor = match attrs.get("compressor").map(String::as_str) {
            None | Some("") => Compressor::None,
            Some("vtkZLibDataCompressor") => Compressor::ZLib,
            Some(c) => {
                return Err(Error::format(
                    self.path,
                    format!("unsupported compressor {c} (only zlib)"),
                ))
            }
        };
        Ok(())
    }

    fn data_array(&self, attrs: &HashMap<String, String>) -> Result<XmlArray> {
        let path = self.path;
        let ncomp = match attrs.get("NumberOfComponents") {
            Some(n) => n
                .trim()
                .parse()
                .map_err(|_| Error::format(path, format!("bad NumberOfComponents '{n}'")))?,
            None => 1,
        };
        let offset = match attrs.get("offset") {
            Some(o) => Some(
                o.trim()
                    .parse()
                    .map_err(|_| Error::format(path, format!("bad appended offset '{o}'")))?,
            ),
            None => None,
        };
        Ok(XmlArray {
            parent: Section::from_name(self.stack.last().map_or("", String::as_str)),
            name: attrs.get("Name").cloned().unwrap_or_default(),
            ty: DataType::parse(attrs.get("type")),
            ncomp,
            encoding: Encoding::parse(attrs.get("format")),
            offset,
            text: Vec::new(),
        })
    }

    /// Text directly inside a `<DataArray>` (not inside a nested element).
    fn text(&mut self, t: &[u8]) {
        if let (Some(arr), Some("DataArray")) =
            (self.current.as_mut(), self.stack.last().map(String::as_str))
        {
            arr.text.extend_from_slice(t);
        }
    }

    fn cdata(&mut self, t: &[u8]) {
        if let Some(arr) = self.current.as_mut() {
            arr.text.extend_from_slice(t);
        }
    }

    fn end(&mut self, e: &BytesEnd) -> Result<()> {
        let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
        if self.stack.pop().as_deref() != Some(name.as_str()) {
            return Err(Error::format(
                self.path,
                format!("garbled XML: unexpected </{name}>"),
            ));
        }
        if name == "DataArray" {
            if let Some(arr) = self.current.take() {
                self.file.arrays.push(arr);
            }
        }
        if name == "VTKFile" {
            self.closed_root = true;
        }
        Ok(())
    }

    fn finish(self) -> Result<XmlFile> {
        let path = self.path;
        if !self.saw_root {
            return Err(Error::format(
                path,
                "not a VTK XML file (no <VTKFile> element)",
            ));
        }
        if self.file.appended.is_none() && !self.closed_root {
            return Err(Error::format(path, "truncated XML: no closing </VTKFile>"));
        }
        if self.file.appended.is_some() && self.stack.first().map(String::as_str) != Some("VTKFile")
        {
            return Err(Error::format(path, "garbled XML before <AppendedData>"));
        }
        if self.pieces == 0 {
            return Err(Error::format(path, "no <Piece> element"));
        }
        Ok(self.file)
    }
}

// ---------------------------------------------------------------------------
// Decoding arrays
// ---------------------------------------------------------------------------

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

/// Binary data shorter than its header says.
fn short_data(path: &Path, arr: &XmlArray) -> Error {
    Error::format(
        path,
        format!(
            "array {}: binary data shorter than its header says; truncated file?",
            arr.name
        ),
    )
}

/// One zlib block of `arr` inflated onto `out`; it must inflate to `want` bytes.
fn inflate_block(
    path: &Path,
    arr: &XmlArray,
    b: usize,
    data: &[u8],
    want: usize,
    out: &mut Vec<u8>,
) -> Result<()> {
    let before = out.len();
    flate2::read::ZlibDecoder::new(data)
        .take((want as u64).saturating_add(1))
        .read_to_end(out)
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
    Ok(())
}

/// An integer in the file's byte order, widened to 8 little-endian bytes.
fn widen(c: &[u8], order: Endian) -> [u8; 8] {
    let mut a = [0u8; 8];
    match order {
        Endian::Big => {
            for (k, &b) in c.iter().rev().enumerate() {
                a[k] = b;
            }
        }
        Endian::Little => a[..c.len()].copy_from_slice(c),
    }
    a
}

fn ascii_values(path: &Path, arr: &XmlArray, ty: Scalar) -> Result<Values> {
    let text = std::str::from_utf8(&arr.text)
        .map_err(|_| Error::format(path, format!("array {}: non-text ASCII data", arr.name)))?;
    let bad = |tok: &str| Error::format(path, format!("array {}: bad number '{tok}'", arr.name));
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

/// Decoded binary `bytes` of the array `name` as values of type `ty`.
fn binary_values(
    path: &Path,
    name: &str,
    bytes: &[u8],
    ty: Scalar,
    order: Endian,
) -> Result<Values> {
    let s = ty.size();
    if !bytes.len().is_multiple_of(s) {
        return Err(Error::format(
            path,
            format!(
                "array {name}: {} bytes is not a whole number of {} values",
                bytes.len(),
                ty.name()
            ),
        ));
    }
    let it = bytes.chunks_exact(s).map(|c| widen(c, order));
    let u32_of = |a: [u8; 8]| u32::from_le_bytes([a[0], a[1], a[2], a[3]]);
    Ok(match ty {
        Scalar::F32 => Values::F(it.map(|a| f32::from_bits(u32_of(a)) as f64).collect()),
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
        Scalar::I32 => Values::I(it.map(|a| u32_of(a) as i32 as i64).collect()),
        Scalar::U32 => Values::I(it.map(|a| u32_of(a) as i64).collect()),
        Scalar::I64 => Values::I(it.map(i64::from_le_bytes).collect()),
        Scalar::U64 => Values::I(
            it.map(|a| {
                let v = u64::from_le_bytes(a);
                i64::try_from(v).map_err(|_| {
                    Error::format(
                        path,
                        format!(
                            "array {name}: UInt64 value {v} is out of range (above {})",
                            i64::MAX
                        ),
                    )
                })
            })
            .collect::<Result<Vec<_>>>()?,
        ),
    })
}

impl XmlFile {
    fn piece_count(&self, section: Section) -> usize {
        let attr = format!("NumberOf{}", section.name());
        self.piece
            .get(&attr)
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or(0)
    }

    fn array_in(&self, parent: Section, name: &str) -> Option<&XmlArray> {
        self.arrays
            .iter()
            .find(|a| a.parent == parent && a.name == name)
    }
    fn cell_array(&self, name: &str) -> Option<&XmlArray> {
        self.array_in(Section::CellData, name)
    }
    fn point_array(&self, name: &str) -> Option<&XmlArray> {
        self.array_in(Section::PointData, name)
    }

    fn header_num(&self, b: &[u8]) -> usize {
        match self.header {
            HeaderType::UInt64 => {
                let a: [u8; 8] = b[..8].try_into().unwrap();
                (match self.byte_order {
                    Endian::Big => u64::from_be_bytes(a),
                    Endian::Little => u64::from_le_bytes(a),
                }) as usize
            }
            HeaderType::UInt32 => {
                let a: [u8; 4] = b[..4].try_into().unwrap();
                (match self.byte_order {
                    Endian::Big => u32::from_be_bytes(a),
                    Endian::Little => u32::from_le_bytes(a),
                }) as usize
            }
        }
    }

    /// The raw (encoded) bytes of an appended array: from its offset to the
    /// next array's offset.
    fn appended_slice(&self, path: &Path, arr: &XmlArray) -> Result<(&[u8], AppendedEncoding)> {
        let appended = self.appended.as_ref().ok_or_else(|| {
            Error::format(
                path,
                format!(
                    "array {} is appended but the file has no <AppendedData>",
                    arr.name
                ),
            )
        })?;
        let data = &appended.data;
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
        Ok((&data[off..end], appended.encoding))
    }

    /// The bytes of a binary array, base64 decoded, with their header.
    fn encoded_bytes(&self, path: &Path, arr: &XmlArray) -> Result<Vec<u8>> {
        if arr.encoding != Encoding::Appended {
            return b64_segments(path, &arr.name, &arr.text);
        }
        let (slice, encoding) = self.appended_slice(path, arr)?;
        match encoding {
            AppendedEncoding::Base64 => b64_segments(path, &arr.name, slice),
            AppendedEncoding::Raw => Ok(slice.to_vec()),
        }
    }

    /// Decoded bytes (header removed, decompressed) of a binary array.
    fn binary_bytes(&self, path: &Path, arr: &XmlArray) -> Result<Vec<u8>> {
        let raw = self.encoded_bytes(path, arr)?;
        let h = self.header.size();
        if raw.len() < h {
            return Err(short_data(path, arr));
        }
        match self.compressor {
            Compressor::None => {
                let n = self.header_num(&raw);
                if raw.len() - h < n {
                    return Err(short_data(path, arr));
                }
                Ok(raw[h..h + n].to_vec())
            }
            Compressor::ZLib => self.inflate(path, arr, &raw),
        }
    }

    /// The zlib blocks of `raw` (header: block count, block size, last block
    /// size, compressed sizes), inflated.
    fn inflate(&self, path: &Path, arr: &XmlArray, raw: &[u8]) -> Result<Vec<u8>> {
        let h = self.header.size();
        let short = || short_data(path, arr);
        let nblocks = self.header_num(raw);
        let hlen = (3usize.checked_add(nblocks).ok_or_else(short)?)
            .checked_mul(h)
            .ok_or_else(short)?;
        if raw.len() < hlen {
            return Err(short());
        }
        let block = self.header_num(&raw[h..]);
        let last = self.header_num(&raw[2 * h..]);
        self.check_inflated_size(path, arr, nblocks, block, last)?;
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
            inflate_block(path, arr, b, &raw[pos..pos + csize], want, &mut out)?;
            pos += csize;
        }
        Ok(out)
    }

    /// Refuses, before inflating anything, a zlib header that announces more
    /// bytes than `arr` can hold: its piece's count times its components
    /// where the file gives one (points, point and cell data, offsets, cell
    /// types), and [`MAX_ARRAY_VALUES`] always. A small file cannot then
    /// inflate into gigabytes.
    fn check_inflated_size(
        &self,
        path: &Path,
        arr: &XmlArray,
        nblocks: usize,
        block: usize,
        last: usize,
    ) -> Result<()> {
        let tail = if last == 0 { block } else { last };
        let announced = match nblocks {
            0 => 0,
            n => (n - 1).saturating_mul(block).saturating_add(tail),
        };
        let size = match arr.ty {
            DataType::Scalar(s) => s.size(),
            DataType::Unsupported(_) => 1,
        };
        let (limit, why) = self.value_limit(arr);
        let limit_bytes = limit.saturating_mul(size);
        if announced > limit_bytes {
            return Err(Error::format(
                path,
                format!(
                    "array {}: its zlib header announces {announced} bytes, more than \
                     the {limit_bytes} it can hold ({why}); corrupt or hostile file?",
                    arr.name
                ),
            ));
        }
        Ok(())
    }

    /// The most values `arr` may hold, and why.
    fn value_limit(&self, arr: &XmlArray) -> (usize, String) {
        let cells = || match self.kind {
            DatasetKind::PolyData => [
                Section::Verts,
                Section::Lines,
                Section::Strips,
                Section::Polys,
            ]
            .into_iter()
            .map(|s| self.piece_count(s))
            .fold(0usize, usize::saturating_add),
            _ => self.piece_count(Section::Cells),
        };
        let counted = match arr.parent {
            Section::Points | Section::PointData => {
                Some((self.piece_count(Section::Points), "points"))
            }
            Section::CellData => Some((cells(), "cells")),
            Section::Other => None,
            topology if arr.name == "offsets" || arr.name == "types" => {
                Some((self.piece_count(topology), "cells"))
            }
            _ => None,
        };
        let cap = (
            MAX_ARRAY_VALUES,
            format!("at most {MAX_ARRAY_VALUES} values per array"),
        );
        match counted {
            Some((n, what)) if n.saturating_mul(arr.ncomp) < MAX_ARRAY_VALUES => (
                n.saturating_mul(arr.ncomp),
                format!("{n} {what} x {} components", arr.ncomp),
            ),
            _ => cap,
        }
    }

    fn values(&self, path: &Path, arr: &XmlArray) -> Result<Values> {
        let ty = match &arr.ty {
            DataType::Scalar(s) => *s,
            DataType::Unsupported(t) => {
                return Err(Error::format(
                    path,
                    format!("array {}: unsupported type '{t}'", arr.name),
                ))
            }
        };
        match &arr.encoding {
            Encoding::Ascii => ascii_values(path, arr, ty),
            Encoding::Binary | Encoding::Appended => {
                let bytes = self.binary_bytes(path, arr)?;
                binary_values(path, &arr.name, &bytes, ty, self.byte_order)
            }
            Encoding::Unknown(f) => Err(Error::format(
                path,
                format!("array {}: unknown format '{f}'", arr.name),
            )),
        }
    }

    fn required<'a>(&'a self, path: &Path, parent: Section, name: &str) -> Result<&'a XmlArray> {
        self.array_in(parent, name)
            .or_else(|| {
                if parent == Section::Points {
                    self.arrays.iter().find(|a| a.parent == Section::Points)
                } else {
                    None
                }
            })
            .ok_or_else(|| Error::format(path, format!("missing <{}> array {name}", parent.name())))
    }

    fn points(&self, path: &Path) -> Result<Vec<[f64; 3]>> {
        let n = self.piece_count(Section::Points);
        if n == 0 {
            return Err(Error::format(path, "no points"));
        }
        let arr = self.required(path, Section::Points, "Points")?;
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
        parent: Section,
        npoints: usize,
    ) -> Result<(Vec<u32>, Vec<usize>)> {
        let ncells = self.piece_count(parent);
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
            .required(path, Section::Cells, "types")?
            .integers(path, self)?;
        if t.len() != ncells {
            return Err(Error::format(
                path,
                format!("{} cell types for {ncells} cells", t.len()),
            ));
        }
        t.into_iter()
            .enumerate()
            .map(|(c, x)| {
                u8::try_from(x).map_err(|_| {
                    Error::format(
                        path,
                        format!("cell {c} has VTK type {x}, which is not a cell type (0..=255)"),
                    )
                })
            })
            .collect()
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
