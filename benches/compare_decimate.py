#!/usr/bin/env python3
"""Peer comparison of decimators: the same surface, 90 % reduction, same run.

Inputs (default: smoothed:sphere smoothed:vessel-tree phantom:blobs-256 phantom:blobs-512):
`phantom:NAME` is the raw marching-cubes surface of all labels of a phantom (blobs-256:
~0.86 M triangles, blobs-512: ~2.89 M), `smoothed:NAME` the same after medsurf's default
smoothing; each is written
once by `examples/decimate_bench.rs none`.

Decimators (each timed in-process, I/O excluded, median of --repeats runs):
  medsurf-cli        `medsurf run CASE.nii.gz --decimate 0.9` (the phantom written as NIfTI;
                     labels separate, no distance-aware protection, the input's smoothing,
                     chord balancing off so it decimates as the library default does):
                     the report's `decimate` + `measure` stage times (`timings_s`), i.e. what
                     a user waits for beyond extraction, including the report's measurement
                     of the decimated surface; its distances are to the CLI's own
                     undecimated surface (same run without --decimate)
  medsurf-cli-passes the same with `--qem-driver passes`
  medsurf-qem        medsurf::decimate::decimate_qem, default options
  medsurf-qem-passes the same with QemOptions::driver = Passes (one pass-structured run
                     instead of the regions on surfaces above 65 536 faces)
  medsurf-schroeder  medsurf::decimate::decimate_schroeder, default options
  vtk-quadric        vtkQuadricDecimation, TargetReduction 0.9
  vtk-pro-topo       vtkDecimatePro, TargetReduction 0.9, PreserveTopology on
  vtk-pro            vtkDecimatePro, TargetReduction 0.9, PreserveTopology off (defaults)
  fast-simpl         fast_simplification.simplify(target_reduction=0.9)
  meshoptimizer      meshoptimizer.simplify (meshopt_simplify, C++, one thread) to 10 % of
                     the indices with target_error 1.0 (relative: no error bound)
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
       [--binary target/release/examples/decimate_bench] [--cli target/release/medsurf]
       (pip install -r benches/requirements.txt for the peers)
"""

import argparse
import json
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


def meshopt(pts, faces):
    import meshoptimizer

    idx = np.ascontiguousarray(faces.astype(np.uint32).ravel())
    pos = np.ascontiguousarray(pts.astype(np.float32))
    dest = np.zeros_like(idx)
    target = 3 * (len(faces) // 10)
    t = time.perf_counter()
    n = meshoptimizer.simplify(dest, idx, pos, target_index_count=target, target_error=1.0)
    secs = time.perf_counter() - t
    f = dest[:n].reshape(-1, 3).astype(np.int64)
    used, inv = np.unique(f, return_inverse=True)
    return pts[used], inv.reshape(-1, 3), secs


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


CLI_SMOOTHING = {
    # decimate_bench's `smoothed:NAME`: smooth::SmoothOptions::default() (windowed sinc,
    # pass band 0.01, 20 terms); the CLI restores the voxel volume where the library
    # default restores the input's, so the CLI row is measured against its own surface.
    "smoothed": ["--smooth", "sinc", "--pass-band", "0.01", "--iterations", "20"],
    "phantom": ["--smooth", "none"],
}


def medsurf_cli(cli, inp_name, repeats, tmp, extra=()):
    """The CLI row: (points, faces, median seconds, undecimated surface); `extra` are
    further flags of the decimating run (e.g. the QEM driver)."""
    kind, name = inp_name.split(":", 1)
    case = Path(tmp) / f"{name}.nii.gz"
    if not case.exists():
        subprocess.run([str(cli), "phantom", name, "-o", str(case)], check=True,
                       capture_output=True)
    flags = ["--multilabel", "separate", "--no-distance-aware", "--qem-balance", "false",
             *CLI_SMOOTHING[kind]]
    undec = Path(tmp) / "cli-undecimated.vtp"
    subprocess.run([str(cli), "run", str(case), *flags, "-o", str(undec)], check=True,
                   capture_output=True)
    out = Path(tmp) / "cli-decimated.vtp"
    rep = Path(tmp) / "cli-report.json"
    times = []
    for _ in range(repeats):
        subprocess.run([str(cli), "run", str(case), *flags, *extra, "--decimate", "0.9",
                        "-o", str(out), "--report", str(rep)], check=True, capture_output=True)
        ts = json.loads(rep.read_text())["timings_s"]
        times.append(ts["decimate"] + ts["measure"])
        print(f"    cli timings_s decimate {ts['decimate']:.3f} measure {ts['measure']:.3f}",
              flush=True)
    pts, faces = to_numpy(read_vtp(out))
    return pts, faces, statistics.median(times), read_vtp(undec)


def compare(binary, cli, inp_name, a, tmp):
    src = Path(tmp) / "input.vtp"
    subprocess.run([str(binary), "none", inp_name, "1", str(src)], check=True)
    inp = read_vtp(src)
    pts, faces = to_numpy(inp)
    nf = len(faces)
    print(f"input {inp_name}: {nf} faces, {len(pts)} vertices, edges (boundary, non-manifold) "
          f"= {edge_counts(faces)}", flush=True)
    peers = [
        ("medsurf-cli", None),
        ("medsurf-cli-passes", None),
        ("medsurf-qem", None),
        ("medsurf-qem-passes", None),
        ("medsurf-schroeder", None),
        ("fast-simpl", fast_simpl),
        ("meshoptimizer", meshopt),
        ("vtk-quadric", vtk_filter(quadric)),
        ("vtk-pro-topo", vtk_filter(pro(True))),
        ("vtk-pro", vtk_filter(pro(False))),
        ("pymeshlab", pymeshlab_qem),
    ]
    rows = []
    for name, run in peers:
        if name in a.skip:
            continue
        ref_in, ref_pts, ref_nf = inp, pts, nf
        try:
            if name in ("medsurf-cli", "medsurf-cli-passes"):
                extra = ["--qem-driver", "passes"] if name.endswith("passes") else []
                p, f, secs, ref_in = medsurf_cli(cli, inp_name, a.repeats, tmp, extra)
                ref_pts, _ = to_numpy(ref_in)
                ref_nf = ref_in.GetNumberOfPolys()
            elif run is None:
                method = {"medsurf-qem": "qem", "medsurf-qem-passes": "qem+passes",
                          "medsurf-schroeder": "schroeder"}[name]
                p, f, secs = medsurf(binary, method, src, a.repeats, tmp)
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
        d_out = max_dist(p, ref_in)
        d_in = max_dist(ref_pts, out_pd)
        rows.append((name, len(f), secs, ref_nf / secs / 1e6, b, nm, d_out, d_in))
        print(f"  {name}: done in {secs:.3f} s", flush=True)
    ref = next((r[3] for r in rows if r[0] == "fast-simpl"), None)
    mo = next((r[3] for r in rows if r[0] == "meshoptimizer"), None)
    print()
    print(f"{inp_name}, {nf} faces, 90 %:")
    print()
    print("| decimator | faces | time s (median) | M input tri/s | × fast-simpl | × meshopt | "
          "boundary edges | non-manifold edges | max dist out→in mm | max dist in→out mm |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        ratio = f"{r[3] / ref:.2f}" if ref else "–"
        ratio_mo = f"{r[3] / mo:.2f}" if mo else "–"
        print(f"| {r[0]} | {r[1]} | {r[2]:.3f} | {r[3]:.2f} | {ratio} | {ratio_mo} | {r[4]} | "
              f"{r[5]} | {r[6]:.3f} | {r[7]:.3f} |")
    print(flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--inputs", nargs="*",
        default=["smoothed:sphere", "smoothed:vessel-tree", "phantom:blobs-256",
                 "phantom:blobs-512"],
    )
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip", nargs="*", default=[])
    ap.add_argument("--no-build", action="store_true")
    ap.add_argument("--binary", help="decimate_bench binary to use (skips the build)")
    ap.add_argument("--cli", help="medsurf binary for the CLI row (default: beside --binary's "
                    "examples/ folder)")
    a = ap.parse_args()
    if a.binary:
        binary = Path(a.binary)
        cli = Path(a.cli) if a.cli else binary.parent.parent / "medsurf"
        for inp_name in a.inputs:
            with tempfile.TemporaryDirectory() as tmp:
                compare(binary, cli, inp_name, a, tmp)
        return
    if not a.no_build:
        subprocess.run(
            ["cargo", "build", "--release", "--example", "decimate_bench", "--bin", "medsurf"],
            cwd=ROOT, check=True,
        )
    meta = subprocess.run(
        ["cargo", "metadata", "--format-version", "1", "--no-deps"],
        cwd=ROOT, capture_output=True, text=True, check=True,
    ).stdout
    target = Path(re.search(r'"target_directory":"([^"]+)"', meta).group(1))
    binary = target / "release" / "examples" / "decimate_bench"
    cli = Path(a.cli) if a.cli else target / "release" / "medsurf"
    for inp_name in a.inputs:
        with tempfile.TemporaryDirectory() as tmp:
            compare(binary, cli, inp_name, a, tmp)


if __name__ == "__main__":
    sys.exit(main())
