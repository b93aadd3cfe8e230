#!/usr/bin/env python3
"""Peer comparison: medsurf marching cubes against VTK and scikit-image, same input, same run.

For each blob phantom (256³, 512³ by default) this script writes the phantom as NIfTI with
`medsurf phantom`, then times, each in its own process so peak memory can be read:

  medsurf   `medsurf run FILE --method mc -o out.vtp --no-truth` (load + extract + write;
            the report's topology check is included in the wall time)
  vtk-fe    vtkNIFTIImageReader -> vtkDiscreteFlyingEdges3D -> vtkXMLPolyDataWriter
            (SMP backend STDThread with the machine's cores; the wheel's default is
            sequential)
  skimage   nibabel load -> skimage.measure.marching_cubes(level=0.5) per label ->
            vtkXMLPolyDataWriter

It prints, per size, the median wall time of N repeats, peak RSS, triangle counts, and the
ratio of each peer's time to medsurf's (> 1 means medsurf is faster).

Usage: .venv/bin/python benches/compare_peers.py [--sizes 256 512] [--repeats 3]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

VTK_FE = r"""
import sys, vtk
from vtkmodules.vtkCommonCore import vtkSMPTools
vtkSMPTools.SetBackend("STDThread"); vtkSMPTools.Initialize(int(sys.argv[3]))
r = vtk.vtkNIFTIImageReader(); r.SetFileName(sys.argv[1]); r.Update()
img = r.GetOutput()
lo, hi = img.GetScalarRange()
fe = vtk.vtkDiscreteFlyingEdges3D(); fe.SetInputConnection(r.GetOutputPort())
import numpy as np
from vtkmodules.util.numpy_support import vtk_to_numpy
labels = np.unique(vtk_to_numpy(img.GetPointData().GetScalars()))
labels = [int(l) for l in labels if l != 0]
for i, l in enumerate(labels): fe.SetValue(i, l)
fe.ComputeNormalsOff(); fe.ComputeGradientsOff(); fe.ComputeScalarsOn()
w = vtk.vtkXMLPolyDataWriter(); w.SetInputConnection(fe.GetOutputPort()); w.SetFileName(sys.argv[2])
w.SetDataModeToAppended(); w.SetCompressorTypeToZLib(); w.Write()
print(fe.GetOutput().GetNumberOfCells())
"""

SKIMAGE = r"""
import sys, numpy as np, nibabel as nib, vtk
from skimage.measure import marching_cubes
from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
img = nib.load(sys.argv[1]); data = np.asanyarray(img.dataobj)
labels = [int(l) for l in np.unique(data) if l != 0]
verts_all, faces_all, off = [], [], 0
for l in labels:
    m = np.pad((data == l).astype(np.uint8), 1)
    v, f, _, _ = marching_cubes(m, level=0.5, spacing=tuple(float(s) for s in img.header.get_zooms()[:3]))
    verts_all.append(v); faces_all.append(f + off); off += len(v)
v = np.concatenate(verts_all).astype(np.float32); f = np.concatenate(faces_all).astype(np.int64)
pts = vtk.vtkPoints(); pts.SetData(numpy_to_vtk(v, deep=True))
cells = vtk.vtkCellArray()
offsets = np.arange(0, 3 * len(f) + 1, 3, dtype=np.int64)
cells.SetData(numpy_to_vtkIdTypeArray(offsets, deep=True), numpy_to_vtkIdTypeArray(f.ravel(), deep=True))
pd = vtk.vtkPolyData(); pd.SetPoints(pts); pd.SetPolys(cells)
w = vtk.vtkXMLPolyDataWriter(); w.SetInputData(pd); w.SetFileName(sys.argv[2])
w.SetDataModeToAppended(); w.SetCompressorTypeToZLib(); w.Write()
print(len(f))
"""


def timed(cmd):
    """Runs cmd, returns (seconds, peak RSS MiB, stdout)."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, status, ru = os.wait4(p.pid, 0)
    dt = time.perf_counter() - t0
    out = p.stdout.read()
    err = p.stderr.read()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{cmd[0]} failed:\n{err}")
    return dt, ru.ru_maxrss / 1024.0, out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--medsurf", default=str(ROOT / "target/release/medsurf"))
    ap.add_argument("--work", default=str(ROOT / "target/peer-bench"))
    ap.add_argument("--skip-skimage", action="store_true")
    ap.add_argument("--json", help="also write the results here")
    a = ap.parse_args()
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    results = []
    for n in a.sizes:
        nii = work / f"blobs-{n}.nii.gz"
        if not nii.exists():
            subprocess.run([a.medsurf, "phantom", f"blobs-{n}", "-o", str(nii)], check=True)
        tools = {
            "medsurf": lambda: [a.medsurf, "run", str(nii), "--method", "mc", "-o", str(work / "ms.vtp"),
                                "--preset", "raw", "--no-truth", "--report", str(work / "ms.json")],
            "vtk-fe": lambda: [py, "-c", VTK_FE, str(nii), str(work / "vtk.vtp"), str(a.threads)],
        }
        if not a.skip_skimage:
            tools["skimage"] = lambda: [py, "-c", SKIMAGE, str(nii), str(work / "sk.vtp")]
        row = {"size": n}
        for name, cmd in tools.items():
            times, rss, tris = [], [], None
            for _ in range(a.repeats):
                dt, mem, out = timed(cmd())
                times.append(dt)
                rss.append(mem)
                if name == "medsurf":
                    rep = json.loads((work / "ms.json").read_text())
                    tris = sum(s["faces"] for s in rep["surfaces"])
                    row["medsurf_stages_s"] = rep["timings_s"]
                else:
                    tris = int(out.strip().splitlines()[-1])
            row[name] = {"median_s": statistics.median(times), "times_s": times, "peak_rss_mib": max(rss),
                         "triangles": tris}
            print(f"{n}³ {name:8s} median {statistics.median(times):7.3f} s  peak {max(rss):8.1f} MiB  "
                  f"triangles {tris}", flush=True)
        for name in tools:
            if name != "medsurf":
                row[f"{name}_over_medsurf"] = row[name]["median_s"] / row["medsurf"]["median_s"]
        results.append(row)
    print()
    print("| volume | tool | median s | peak MiB | triangles | time ÷ medsurf |")
    print("|---|---|---|---|---|---|")
    for row in results:
        for name in ["medsurf", "vtk-fe", "skimage"]:
            if name in row:
                r = row[name]
                ratio = row["medsurf"]["median_s"] and r["median_s"] / row["medsurf"]["median_s"]
                print(f"| {row['size']}³ | {name} | {r['median_s']:.3f} | {r['peak_rss_mib']:.0f} | "
                      f"{r['triangles']} | {ratio:.2f} |")
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
