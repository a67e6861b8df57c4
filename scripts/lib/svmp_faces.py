"""The face files of an svMultiPhysics mesh-complete folder, as the
solver scripts read them: each `mesh-surfaces/*.vtp` names its nodes by
`GlobalNodeID` (1-based ids of the volume's nodes)."""
import pathlib

import numpy as np


def face_triangles(path):
    """One face file's triangles over the volume's 0-based nodes."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader
    r = vtkXMLPolyDataReader()
    r.SetFileName(str(path))
    r.Update()
    poly = r.GetOutput()
    ids = poly.GetPointData().GetArray("GlobalNodeID")
    if ids is None:
        raise ValueError(f"{path}: no GlobalNodeID point array (not an svMultiPhysics face file)")
    ids = vtk_to_numpy(ids).astype(np.int64) - 1
    return ids[vtk_to_numpy(poly.GetPolys().GetConnectivityArray()).reshape(-1, 3)]


def faces(folder):
    """Every face of a mesh-complete folder: (name, triangles), by name."""
    return [(f.stem, face_triangles(f)) for f in sorted(pathlib.Path(folder, "mesh-surfaces").glob("*.vtp"))]
