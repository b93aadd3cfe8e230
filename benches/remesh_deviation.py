#!/usr/bin/env python3
"""How far a remeshed vessel surface lies from the smoothed triangle surface it remeshes.

An analysis tool for the remesher's acceptance check (`TubeMeshOptions::
max_deviation_voxels`, docs/remesh.md), not a test: per face of the remeshed surface (fan
triangles), the largest distance of four points (the centroid and three points at
barycentric (0.6, 0.2, 0.2) and its rotations) to the smoothed surface, then the maximum
over the mesh, the region it lies in, and the 50th / 99th percentiles.

Usage (the venv of benches/requirements.txt):
  medsurf run phantom:vessel-noisy --preset vessels --remesh tubes -o r.vtp
  medsurf run phantom:vessel-noisy --preset vessels -o s.vtp
  python benches/remesh_deviation.py r.vtp s.vtp
"""

import sys

import numpy as np
import pyvista as pv
import vtk


def deviation(remeshed, smoothed):
    m = pv.read(remeshed).triangulate()
    s = pv.read(smoothed).triangulate()
    loc = vtk.vtkCellLocator()
    loc.SetDataSet(s)
    loc.BuildLocator()
    faces = m.faces.reshape(-1, 4)[:, 1:]
    p = m.points
    worst = np.zeros(len(faces))
    cp = [0.0, 0.0, 0.0]
    cid, sid, d2 = vtk.reference(0), vtk.reference(0), vtk.reference(0.0)
    for w in [(1 / 3, 1 / 3, 1 / 3), (0.6, 0.2, 0.2), (0.2, 0.6, 0.2), (0.2, 0.2, 0.6)]:
        pts = w[0] * p[faces[:, 0]] + w[1] * p[faces[:, 1]] + w[2] * p[faces[:, 2]]
        for i, x in enumerate(pts):
            loc.FindClosestPoint(x, cp, cid, sid, d2)
            worst[i] = max(worst[i], d2.get() ** 0.5)
    return worst, m.cell_data["region"]


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    worst, region = deviation(sys.argv[1], sys.argv[2])
    k = int(np.argmax(worst))
    p50, p99 = np.quantile(worst, [0.5, 0.99])
    print(f"max {worst[k]:.3f} mm (region {int(region[k])}), p50 {p50:.3f}, p99 {p99:.3f}")


if __name__ == "__main__":
    main()
