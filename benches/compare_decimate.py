#!/usr/bin/env python3
"""Peer comparison of decimators: the same surface, 90 % reduction, same run.

Inputs (default: smoothed:sphere smoothed:vessel-tree phantom:blobs-256): `phantom:NAME`
is the raw marching-cubes surface of all labels of a phantom (blobs-256: ~0.86 M
triangles), `smoothed:NAME` the same after medsurf's default smoothing; each is written
once by `examples/decimate_bench.rs none`.

Decimators (each timed in-process, I/O excluded, median of --repeats runs):
  medsurf-qem        medsurf::decimate::decimate_qem, default options
  medsurf-schroeder  medsurf::decimate::decimate_schroeder, default options
  vtk-quadric        vtkQuadricDecimation, TargetReduction 0.9
  vtk-pro-topo       vtkDecimatePro, TargetReduction 0.9, PreserveTopology on
  vtk-pro            vtkDecimatePro, TargetReduction 0.9, PreserveTopology off (defaults)
  fast-simpl         fast_simplification.simplify(target_reduction=0.9)
  pymeshlab          meshing_decimation_quadric_edge_collapse(targetperc=0.1), defaults

For every output: faces, time, M input triangles/s, boundary and non-manifold edges
(edges with 1 and >2 faces; the input has none), and the max distance (mm) of the
output vertices to the input surface and of the input vertices to the output surface
(exact point-to-triangle distances through vtkImplicitPolyDataDistance); the larger of
the two is the added (two-sided, vertex-sampled) Hausdorff to the undecimated mesh.
Times are medians of --repeats runs; the machine may be shared, so each row also gives
its throughput as a ratio to fast-simplification's, measured in the same run.

Usage: /work/main/.venv/bin/python benches/compare_decimate.py
       [--inputs smoothed:sphere ...] [--repeats 3] [--skip NAME ...] [--no-build]
       (pip install -r benches/requirements.txt for the peers)
"""

import argparse
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import vtk
from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray, vtk_to_numpy

ROOT = Path(__file__).resolve().parent.parent


def read_vtp(path):
    r = vtk.vtkXMLPolyDataReader()
    r.SetFileName(str(path))
    r.Update()
    return r.GetOutput()


def to_numpy(pd):
    pts = vtk_to_numpy(pd.GetPoints().GetData()).astype(np.float64)
    conn = vtk_to_numpy(pd.GetPolys().GetConnectivityArray()).reshape(-1, 3)
    return pts, conn.astype(np.int64)


def to_polydata(pts, faces):
    pd = vtk.vtkPolyData()
    p = vtk.vtkPoints()
    p.SetData(numpy_to_vtk(np.ascontiguousarray(pts, dtype=np.float64), deep=True))
    pd.SetPoints(p)
    faces = np.asarray(faces, dtype=np.int64)
    cells = vtk.vtkCellArray()
    offsets = np.arange(0, 3 * len(faces) + 1, 3, dtype=np.int64)
    cells.SetData(
        numpy_to_vtkIdTypeArray(offsets, deep=True),
        numpy_to_vtkIdTypeArray(faces.ravel().copy(), deep=True),
    )
    pd.SetPolys(cells)
    return pd


def edge_counts(faces):
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e.sort(axis=1)
    _, c = np.unique(e, axis=0, return_counts=True)
    return int((c == 1).sum()), int((c > 2).sum())


def max_dist(points, surface):
    f = vtk.vtkImplicitPolyDataDistance()
    f.SetInput(surface)
    out = vtk.vtkDoubleArray()
    f.FunctionValue(numpy_to_vtk(np.ascontiguousarray(points), deep=True), out)
    return float(np.abs(vtk_to_numpy(out)).max())


def vtk_filter(make):
    def run(pts, faces):
        pd = to_polydata(pts, faces)
        t = time.perf_counter()
        f = make()
        f.SetInputData(pd)
        f.Update()
        secs = time.perf_counter() - t
        o = f.GetOutput()
        return (*to_numpy(o), secs)

    return run


def quadric():
    f = vtk.vtkQuadricDecimation()
    f.SetTargetReduction(0.9)
    return f


def pro(topology):
    def make():
        f = vtk.vtkDecimatePro()
        f.SetTargetReduction(0.9)
        f.SetPreserveTopology(topology)
        return f

    return make


def fast_simpl(pts, faces):
    import fast_simplification

    t = time.perf_counter()
    p, f = fast_simplification.simplify(pts.astype(np.float32), faces.astype(np.int32), 0.9)
    return p.astype(np.float64), f.astype(np.int64), time.perf_counter() - t


def pymeshlab_qem(pts, faces):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(pts, faces.astype(np.int32)))
    t = time.perf_counter()
    ms.meshing_decimation_quadric_edge_collapse(targetperc=0.1)
    secs = time.perf_counter() - t
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64), secs


def medsurf(binary, method, mesh_path, repeats, tmp):
    out = Path(tmp) / f"{method}.vtp"
    r = subprocess.run(
        [str(binary), method, str(mesh_path), str(repeats), str(out)],
        capture_output=True, text=True, check=True,
    )
    m = re.search(r"median ([0-9.]+) s", r.stdout)
    pts, faces = to_numpy(read_vtp(out))
    return pts, faces, float(m.group(1))


def compare(binary, inp_name, a, tmp):
    src = Path(tmp) / "input.vtp"
    subprocess.run([str(binary), "none", inp_name, "1", str(src)], check=True)
    inp = read_vtp(src)
    pts, faces = to_numpy(inp)
    nf = len(faces)
    print(f"input {inp_name}: {nf} faces, {len(pts)} vertices, edges (boundary, non-manifold) "
          f"= {edge_counts(faces)}", flush=True)
    peers = [
        ("medsurf-qem", None),
        ("medsurf-schroeder", None),
        ("fast-simpl", fast_simpl),
        ("vtk-quadric", vtk_filter(quadric)),
        ("vtk-pro-topo", vtk_filter(pro(True))),
        ("vtk-pro", vtk_filter(pro(False))),
        ("pymeshlab", pymeshlab_qem),
    ]
    rows = []
    for name, run in peers:
        if name in a.skip:
            continue
        try:
            if run is None:
                p, f, secs = medsurf(binary, name.split("-")[1], src, a.repeats, tmp)
            else:
                times = []
                for _ in range(a.repeats):
                    p, f, s = run(pts, faces)
                    times.append(s)
                secs = statistics.median(times)
        except Exception as e:  # a missing peer is reported, not fatal
            print(f"{name}: unavailable ({e})", flush=True)
            continue
        b, nm = edge_counts(f)
        out_pd = to_polydata(p, f)
        d_out = max_dist(p, inp)
        d_in = max_dist(pts, out_pd)
        rows.append((name, len(f), secs, nf / secs / 1e6, b, nm, d_out, d_in))
        print(f"  {name}: done in {secs:.3f} s", flush=True)
    ref = next((r[3] for r in rows if r[0] == "fast-simpl"), None)
    print()
    print(f"{inp_name}, {nf} faces, 90 %:")
    print()
    print("| decimator | faces | time s (median) | M input tri/s | × fast-simpl | boundary edges | "
          "non-manifold edges | max dist out→in mm | max dist in→out mm |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        ratio = f"{r[3] / ref:.2f}" if ref else "–"
        print(f"| {r[0]} | {r[1]} | {r[2]:.3f} | {r[3]:.2f} | {ratio} | {r[4]} | {r[5]} | "
              f"{r[6]:.3f} | {r[7]:.3f} |")
    print(flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--inputs", nargs="*",
        default=["smoothed:sphere", "smoothed:vessel-tree", "phantom:blobs-256"],
    )
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip", nargs="*", default=[])
    ap.add_argument("--no-build", action="store_true")
    ap.add_argument("--binary", help="decimate_bench binary to use (skips the build)")
    a = ap.parse_args()
    if a.binary:
        binary = Path(a.binary)
        for inp_name in a.inputs:
            with tempfile.TemporaryDirectory() as tmp:
                compare(binary, inp_name, a, tmp)
        return
    if not a.no_build:
        subprocess.run(
            ["cargo", "build", "--release", "--example", "decimate_bench"], cwd=ROOT, check=True
        )
    meta = subprocess.run(
        ["cargo", "metadata", "--format-version", "1", "--no-deps"],
        cwd=ROOT, capture_output=True, text=True, check=True,
    ).stdout
    target = Path(re.search(r'"target_directory":"([^"]+)"', meta).group(1))
    binary = target / "release" / "examples" / "decimate_bench"
    for inp_name in a.inputs:
        with tempfile.TemporaryDirectory() as tmp:
            compare(binary, inp_name, a, tmp)


if __name__ == "__main__":
    sys.exit(main())
