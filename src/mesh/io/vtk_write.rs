//! VTK XML writing ([`write_vtp`], [`write_vtu`]) through vtkio, with the
//! dataset-level `<FieldData>` spliced into the XML text vtkio produces (see
//! the [module docs](super)).

use std::io::Write;
use std::path::Path;

use vtkio::model::{
    Attribute, Attributes, ByteOrder, CellType, Cells, DataSet, IOBuffer, PolyDataPiece,
    UnstructuredGridPiece, Version, VertexNumbers, Vtk,
};

use super::{check_indices, invalid, labels_string, vertex_labels, SurfaceArrays, VolumeArrays};
use crate::base::error::Result;
use crate::base::fsutil::write_atomically;
use crate::mesh::{TetMesh, TriMesh};

/// zlib level for written files (6: zlib's default balance).
const ZLIB_LEVEL: u32 = 1;

fn flat_points(vertices: &[[f64; 3]]) -> Vec<f64> {
    vertices.iter().flat_map(|v| v.iter().copied()).collect()
}

fn int_array(name: &str, data: Vec<i32>) -> Attribute {
    Attribute::scalars(name, 1).with_data(IOBuffer::I32(data))
}

/// Serialises `vtk` with zlib compression, types the cell arrays as VTK
/// does and adds the field data where `field_data`.
fn xml_bytes(path: &Path, vtk: Vtk, field_data: bool) -> Result<Vec<u8>> {
    let file = vtk
        .try_into_xml_format(vtkio::xml::Compressor::ZLib, ZLIB_LEVEL)
        .map_err(|e| invalid(path, format!("vtkio: {e}")))?;
    let mut buf = Vec::new();
    file.write(&mut buf)
        .map_err(|e| invalid(path, format!("vtkio: {e}")))?;
    let text = String::from_utf8(buf).map_err(|_| invalid(path, "vtkio wrote non-UTF-8 XML"))?;
    let text = int64_cell_arrays(&text);
    Ok(if field_data {
        add_field_data(path, &text)?
    } else {
        text
    }
    .into_bytes())
}

/// vtkio writes `connectivity` and `offsets` as UInt64; VTK writes Int64,
/// and readers such as meshio take UInt64 for floating point. The indices
/// are below `i32::MAX` (checked before writing), so the bytes are the same.
fn int64_cell_arrays(xml: &str) -> String {
    xml.replace(
        "type=\"UInt64\" Name=\"connectivity\"",
        "type=\"Int64\" Name=\"connectivity\"",
    )
    .replace(
        "type=\"UInt64\" Name=\"offsets\"",
        "type=\"Int64\" Name=\"offsets\"",
    )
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
    if nv > i32::MAX as usize || nf > i32::MAX as usize {
        return Err(invalid(path, "too many points or cells for Int32 ids"));
    }
    check_indices(path, nv, mesh.triangles.iter().flatten().copied())?;
    let mut point = vec![int_array(
        "RegionId",
        vertex_labels(mesh).into_iter().map(i32::from).collect(),
    )];
    if let Some(ids) = &extra.global_node_id {
        check_count(path, "GlobalNodeID", ids.len(), nv)?;
        point.push(int_array("GlobalNodeID", ids.clone()));
    }
    let structure: Vec<i32> = mesh.labels.iter().map(|&l| i32::from(l)).collect();
    let face_id = match &extra.model_face_id {
        Some(ids) => {
            check_count(path, "ModelFaceID", ids.len(), nf)?;
            ids.clone()
        }
        None => structure.clone(),
    };
    let mut cell = vec![
        int_array("StructureId", structure),
        int_array("ModelFaceID", face_id),
    ];
    if let Some(ids) = &extra.global_element_id {
        check_count(path, "GlobalElementID", ids.len(), nf)?;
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
    write_piece(path, piece, true)
}

/// Writes a tetrahedral volume as VTK XML UnstructuredGrid: VTK_TETRA cells,
/// point `GlobalNodeID` (Int32, 1..=N), cell `GlobalElementID` (Int32, 1..=M),
/// cell `ModelRegionID` and `StructureId` (Int32, both the tet's region).
/// No field data: VTK's string arrays stop meshio (and so the FEniCS,
/// scikit-fem and SfePy users who read through it); the label table and
/// units are in the output folder's `info.json`.
pub fn write_vtu(path: &Path, mesh: &TetMesh) -> Result<()> {
    write_vtu_with(path, mesh, &VolumeArrays::default())
}

/// [`write_vtu`] with more arrays after the standard ones.
pub fn write_vtu_with(path: &Path, mesh: &TetMesh, extra: &VolumeArrays) -> Result<()> {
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
    let mut point = vec![int_array("GlobalNodeID", (1..=nv as i32).collect())];
    let mut cell = vec![
        int_array("GlobalElementID", (1..=nt as i32).collect()),
        int_array("ModelRegionID", region.clone()),
        int_array("StructureId", region),
    ];
    for (name, values) in &extra.point_scalars {
        check_count(path, name, values.len(), nv)?;
        point.push(Attribute::scalars(name.as_str(), 1).with_data(IOBuffer::F64(values.clone())));
    }
    for (name, values) in &extra.cell_ints {
        check_count(path, name, values.len(), nt)?;
        cell.push(int_array(name, values.clone()));
    }
    for (name, values) in &extra.cell_vectors {
        check_count(path, name, values.len(), nt)?;
        let flat = values.iter().flatten().copied().collect();
        cell.push(Attribute::scalars(name.as_str(), 3).with_data(IOBuffer::F64(flat)));
    }
    let piece = UnstructuredGridPiece {
        points: IOBuffer::F64(flat_points(&mesh.vertices)),
        cells: Cells {
            cell_verts: VertexNumbers::XML {
                connectivity: mesh.tets.iter().flatten().map(|&i| i as u64).collect(),
                offsets: (1..=nt as u64).map(|k| 4 * k).collect(),
            },
            types: vec![CellType::Tetra; nt],
        },
        data: Attributes { point, cell },
    };
    write_piece(path, piece, false)
}

fn check_count(path: &Path, name: &str, len: usize, want: usize) -> Result<()> {
    if len == want {
        Ok(())
    } else {
        Err(invalid(
            path,
            format!("{name} has {len} values, expected {want}"),
        ))
    }
}

/// Wraps one dataset piece as little-endian VTK XML and writes it atomically.
fn write_piece(path: &Path, piece: impl Into<DataSet>, field_data: bool) -> Result<()> {
    let vtk = Vtk {
        version: Version::new_xml(1, 0),
        title: String::new(),
        byte_order: ByteOrder::LittleEndian,
        data: DataSet::inline(piece),
        file_path: None,
    };
    write_bytes(path, &xml_bytes(path, vtk, field_data)?)
}
