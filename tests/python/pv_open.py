#!/usr/bin/env python3
"""Opens remeshed vessel models in ParaView (run with pvpython) and prints one JSON object.

Usage: pvpython pv_open.py FILE.vtp...

For each file, through ParaView's own pipeline (paraview.simple): the XML PolyData reader,
its cell and point counts, the cell sizes (how many triangles, quads, other polygons),
the cell arrays it exposes, the boundary and non-manifold edges that ParaView's Feature
Edges filter finds, and the enclosed volume and area of the triangulated surface (the
Triangulate filter, then vtkMassProperties on the fetched data). Exits 3 when
paraview.simple cannot be imported (not a pvpython). Used by tests/remesh_vessels.rs.
"""
import json
import sys

try:
    from paraview import servermanager as sm
    from paraview import simple as pv
    import vtk
except Exception as e:  # pragma: no cover
    print(json.dumps({"import_error": "paraview: %s" % e}))
    sys.exit(3)


def open_one(path):
    reader = pv.XMLPolyDataReader(FileName=[path])
    reader.UpdatePipeline()
    data = sm.Fetch(reader)
    sizes = {}
    for c in range(data.GetNumberOfCells()):
        n = data.GetCell(c).GetNumberOfPoints()
        sizes[str(n)] = sizes.get(str(n), 0) + 1
    cell_arrays = [
        data.GetCellData().GetArrayName(i) for i in range(data.GetCellData().GetNumberOfArrays())
    ]
    edges = pv.FeatureEdges(
        Input=reader,
        BoundaryEdges=1,
        FeatureEdges=0,
        NonManifoldEdges=0,
        ManifoldEdges=0,
    )
    edges.UpdatePipeline()
    boundary = sm.Fetch(edges).GetNumberOfCells()
    nm = pv.FeatureEdges(
        Input=reader,
        BoundaryEdges=0,
        FeatureEdges=0,
        NonManifoldEdges=1,
        ManifoldEdges=0,
    )
    nm.UpdatePipeline()
    nonmanifold = sm.Fetch(nm).GetNumberOfCells()
    tri = pv.Triangulate(Input=reader)
    tri.UpdatePipeline()
    mp = vtk.vtkMassProperties()
    mp.SetInputData(sm.Fetch(tri))
    mp.Update()
    region = data.GetCellData().GetArray("region")
    return {
        "points": data.GetNumberOfPoints(),
        "cells": data.GetNumberOfCells(),
        "cell_sizes": sizes,
        "cell_arrays": cell_arrays,
        "regions": int(region.GetRange()[1]) + 1 if region is not None else 0,
        "boundary_edges": boundary,
        "nonmanifold_edges": nonmanifold,
        "volume": mp.GetVolume(),
        "area": mp.GetSurfaceArea(),
        "bounds": list(data.GetBounds()),
    }


def main():
    out = {"paraview_version": pv.GetParaViewVersion().__str__(), "files": {}}
    for path in sys.argv[1:]:
        out["files"][path] = open_one(path)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
