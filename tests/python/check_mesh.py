#!/usr/bin/env python3
"""Reads mesh files with VTK's own readers and pyvista; prints one JSON object.

Usage: check_mesh.py FILE...   (.vtp, .vtk, .stl, .vtm)

Output: {"vtk_version": ..., "files": {FILE: {...}}} where each entry holds
points, cells, volume, area (vtkMassProperties on triangles), bounds, point_arrays /
cell_arrays ({name: [type, ncomp]}), field (field-data strings), header (legacy/STL),
pyvista_points / pyvista_cells, blocks (for .vtm), errors (VTK error messages).
Used by tests/io_vtk_client.rs; exits 3 when vtk or pyvista cannot be imported.
"""
import json
import sys

try:
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy  # noqa: F401
except Exception as e:  # pragma: no cover
    print(json.dumps({"import_error": "vtk: %s" % e}))
    sys.exit(3)
try:
    import pyvista
except Exception as e:  # pragma: no cover
    print(json.dumps({"import_error": "pyvista: %s" % e}))
    sys.exit(3)


class Errors:
    def __init__(self):
        self.messages = []

    def __call__(self, obj, event):
        self.messages.append("%s: %s" % (obj.GetClassName(), event))

    def watch(self, obj):
        obj.AddObserver("ErrorEvent", self)
        obj.AddObserver("WarningEvent", self)


def arrays(attrs):
    out = {}
    for i in range(attrs.GetNumberOfArrays()):
        a = attrs.GetAbstractArray(i)
        out[a.GetName()] = [a.GetDataTypeAsString(), a.GetNumberOfComponents()]
    return out


def field_strings(fd):
    out = {}
    if fd is None:
        return out
    for i in range(fd.GetNumberOfArrays()):
        a = fd.GetAbstractArray(i)
        if isinstance(a, vtk.vtkStringArray) and a.GetNumberOfValues() > 0:
            out[a.GetName()] = a.GetValue(0)
    return out


def describe(pd):
    info = {
        "points": pd.GetNumberOfPoints(),
        "cells": pd.GetNumberOfCells(),
        "polys": pd.GetNumberOfPolys(),
        "bounds": list(pd.GetBounds()) if pd.GetNumberOfPoints() else None,
        "point_arrays": arrays(pd.GetPointData()),
        "cell_arrays": arrays(pd.GetCellData()),
        "field": field_strings(pd.GetFieldData()),
    }
    if pd.GetNumberOfPolys() > 0:
        mp = vtk.vtkMassProperties()
        mp.SetInputData(pd)
        mp.Update()
        info["volume"] = mp.GetVolume()
        info["area"] = mp.GetSurfaceArea()
        # Orientation as the client sees it: signed volume from the cell winding.
        import numpy as np
        tri = vtk.vtkTriangleFilter()
        tri.SetInputData(pd)
        tri.Update()
        t = tri.GetOutput()
        pts = vtk_to_numpy(t.GetPoints().GetData()).astype(np.float64)
        conn = vtk_to_numpy(t.GetPolys().GetConnectivityArray()).reshape(-1, 3)
        a, b, c = pts[conn[:, 0]], pts[conn[:, 1]], pts[conn[:, 2]]
        info["signed_volume"] = float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)
    else:
        info["volume"] = 0.0
        info["area"] = 0.0
    return info


def read_one(path):
    err = Errors()
    low = path.lower()
    if low.endswith(".vtp"):
        r = vtk.vtkXMLPolyDataReader()
    elif low.endswith(".vtk"):
        r = vtk.vtkPolyDataReader()
        r.ReadAllScalarsOn()
        r.ReadAllVectorsOn()
        r.ReadAllFieldsOn()
    elif low.endswith(".stl"):
        r = vtk.vtkSTLReader()
    elif low.endswith(".vtm"):
        r = vtk.vtkXMLMultiBlockDataReader()
    else:
        return {"errors": ["unknown extension"]}
    err.watch(r)
    r.SetFileName(path)
    r.Update()
    out = r.GetOutput()
    if low.endswith(".vtm"):
        info = {"blocks": []}
        for i in range(out.GetNumberOfBlocks()):
            b = out.GetBlock(i)
            meta = out.GetMetaData(i)
            name = meta.Get(vtk.vtkCompositeDataSet.NAME()) if meta is not None and meta.Has(vtk.vtkCompositeDataSet.NAME()) else None
            d = describe(b) if b is not None else {}
            d["name"] = name
            info["blocks"].append(d)
    else:
        info = describe(out)
    if hasattr(r, "GetHeader") and r.GetHeader() is not None:
        info["header"] = r.GetHeader()
    info["errors"] = err.messages
    try:
        m = pyvista.read(path)
        if isinstance(m, pyvista.MultiBlock):
            info["pyvista_block_names"] = [m.get_block_name(i) for i in range(m.n_blocks)]
            info["pyvista_points"] = int(sum(b.n_points for b in m))
            info["pyvista_cells"] = int(sum(b.n_cells for b in m))
        else:
            info["pyvista_points"] = int(m.n_points)
            info["pyvista_cells"] = int(m.n_cells)
    except Exception as e:
        info["pyvista_error"] = repr(e)
    return info


def main():
    res = {"vtk_version": vtk.vtkVersion.GetVTKVersion(), "pyvista_version": pyvista.__version__, "files": {}}
    for p in sys.argv[1:]:
        try:
            res["files"][p] = read_one(p)
        except Exception as e:
            res["files"][p] = {"errors": ["exception: %r" % e]}
    print(json.dumps(res))


if __name__ == "__main__":
    main()
