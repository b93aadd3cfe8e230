#!/usr/bin/env python3
"""Multi-label extraction against VTK, same input, same run (issue 4, "Measure").

Input: label maps of random adjacent Voronoi cells filling a ball (seeded, written once as
NIfTI, uint16, 1 mm voxels, background 0 outside the ball and a zero border so no peer is
cut open by the volume's edge):

  voronoi-128   128³, 60 cells     (the issue's "many-label phantom")
  voronoi-256   256³, 100 cells    (the issue's "256³ 100-label phantom")

Tools, each in its own process (wall time = load + extract + write, peak RSS of the process;
the extraction alone is timed inside each process and reported as `extract s`):

  medsurf-hybrid     `medsurf run FILE --preset raw --multilabel shared --shared-surface hybrid
                     -o out.vtm` (one .vtp block per label, interfaces shared)
  medsurf-dualcells  same with `--shared-surface dual-cells`
  vtk-surfacenets    vtkNIFTIImageReader -> vtkSurfaceNets3D (all labels, triangles, no
                     smoothing, output style default: every face once with BoundaryLabels)
                     -> vtkXMLPolyDataWriter
  vtk-dfe            vtkNIFTIImageReader -> vtkDiscreteFlyingEdges3D (all labels) -> writer
                     (each label its own surface; interfaces twice)

VTK runs on the STDThread SMP backend with --threads threads (default: all cores).

Checks, after timing, on the written files with one numpy routine for every tool: for each
label, the faces that bound it (medsurf: its block; surface nets: BoundaryLabels holds it;
DFE: the faces of its contour value) are split into edges; an edge used once is a hole
(boundary) edge, more than twice non-manifold. The table gives totals over labels and how
many labels are not closed 2-manifold. `label faces` sums each label's closed surface (an
interface face counts for both of its labels, in every tool).

Usage: .venv/bin/python benches/compare_multilabel.py [--cases voronoi-128 voronoi-256]
       [--repeats 3] [--threads 2] [--json out.json]
"""

import argparse
import json
import os
import statistics
import sys
from pathlib import Path

import numpy as np

from compare_decimate import edge_counts  # benches/ is on sys.path when run as a script
from compare_peers import timed

ROOT = Path(__file__).resolve().parent.parent
CASES = {"voronoi-128": (128, 60), "voronoi-256": (256, 100)}

VTK_SN = r"""
import sys, time, vtk
from vtkmodules.vtkCommonCore import vtkSMPTools
vtkSMPTools.SetBackend("STDThread"); vtkSMPTools.Initialize(int(sys.argv[3]))
r = vtk.vtkNIFTIImageReader(); r.SetFileName(sys.argv[1]); r.Update()
img = r.GetOutput()
import numpy as np
from vtkmodules.util.numpy_support import vtk_to_numpy
labels = [int(l) for l in np.unique(vtk_to_numpy(img.GetPointData().GetScalars())) if l != 0]
sn = vtk.vtkSurfaceNets3D(); sn.SetInputData(img)
for i, l in enumerate(labels): sn.SetValue(i, l)
sn.SetOutputMeshTypeToTriangles(); sn.SmoothingOff(); sn.SetOutputStyleToDefault()
t = time.perf_counter(); sn.Update(); dt = time.perf_counter() - t
w = vtk.vtkXMLPolyDataWriter(); w.SetInputData(sn.GetOutput()); w.SetFileName(sys.argv[2])
w.SetDataModeToAppended(); w.SetCompressorTypeToZLib(); w.Write()
print(dt)
"""

VTK_DFE = r"""
import sys, time, vtk
from vtkmodules.vtkCommonCore import vtkSMPTools
vtkSMPTools.SetBackend("STDThread"); vtkSMPTools.Initialize(int(sys.argv[3]))
r = vtk.vtkNIFTIImageReader(); r.SetFileName(sys.argv[1]); r.Update()
img = r.GetOutput()
import numpy as np
from vtkmodules.util.numpy_support import vtk_to_numpy
labels = [int(l) for l in np.unique(vtk_to_numpy(img.GetPointData().GetScalars())) if l != 0]
fe = vtk.vtkDiscreteFlyingEdges3D(); fe.SetInputData(img)
for i, l in enumerate(labels): fe.SetValue(i, l)
fe.ComputeNormalsOff(); fe.ComputeGradientsOff(); fe.ComputeScalarsOn()
t = time.perf_counter(); fe.Update(); dt = time.perf_counter() - t
w = vtk.vtkXMLPolyDataWriter(); w.SetInputData(fe.GetOutput()); w.SetFileName(sys.argv[2])
w.SetDataModeToAppended(); w.SetCompressorTypeToZLib(); w.Write()
print(dt)
"""


def voronoi(n, cells, seed=7):
    """Random Voronoi cells filling a ball of radius 0.42 n (label 0 outside)."""
    rng = np.random.default_rng(seed)
    c = (n - 1) / 2.0
    rad = 0.42 * n
    seeds = []
    while len(seeds) < cells:
        p = rng.uniform(c - rad, c + rad, 3)
        if np.linalg.norm(p - c) < rad:
            seeds.append(p)
    seeds = np.array(seeds)
    from scipy.spatial import cKDTree

    tree = cKDTree(seeds)
    out = np.zeros((n, n, n), dtype=np.uint16)
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    for k in range(n):
        pts = np.stack([ii.ravel(), jj.ravel(), np.full(ii.size, k)], axis=1).astype(np.float64)
        inside = np.linalg.norm(pts - c, axis=1) < rad
        lab = np.zeros(ii.size, dtype=np.uint16)
        if inside.any():
            _, idx = tree.query(pts[inside])
            lab[inside] = idx.astype(np.uint16) + 1
        out[:, :, k] = lab.reshape(n, n)
    return out


def write_case(name, path):
    import nibabel as nib

    n, cells = CASES[name]
    data = voronoi(n, cells)
    img = nib.Nifti1Image(data, np.diag([1.0, 1.0, 1.0, 1.0]))
    img.header.set_xyzt_units("mm")
    nib.save(img, str(path))
    return sorted(int(l) for l in np.unique(data) if l != 0)


def polys(pd):
    """Triangles (n, 3) of a vtkPolyData (every cell must be a triangle)."""
    from vtkmodules.util.numpy_support import vtk_to_numpy

    ca = pd.GetPolys()
    off = vtk_to_numpy(ca.GetOffsetsArray())
    conn = vtk_to_numpy(ca.GetConnectivityArray())
    if len(off) > 1 and not np.all(np.diff(off) == 3):
        raise SystemExit("non-triangle cells in an output")
    return conn.reshape(-1, 3).astype(np.int64)


def defects(tris):
    """(hole edges, non-manifold edges) of one label's triangles (vertex ids as written)."""
    return edge_counts(tris) if len(tris) else (0, 0)


def check(tool, out):
    """Per-label defects of one tool's output: list of (label, faces, holes, nonmanifold)."""
    import vtk
    from vtkmodules.util.numpy_support import vtk_to_numpy

    rows = []
    if tool.startswith("medsurf"):
        r = vtk.vtkXMLMultiBlockDataReader()
        r.SetFileName(str(out))
        r.Update()
        mb = r.GetOutput()
        for b in range(mb.GetNumberOfBlocks()):
            pd = mb.GetBlock(b)
            name = mb.GetMetaData(b).Get(vtk.vtkCompositeDataSet.NAME())
            if pd is None or name == "interfaces":
                continue
            t = polys(pd)
            h, nm = defects(t)
            rows.append((name, len(t), h, nm))
        return rows
    r = vtk.vtkXMLPolyDataReader()
    r.SetFileName(str(out))
    r.Update()
    pd = r.GetOutput()
    t = polys(pd)
    if tool == "vtk-surfacenets":
        bl = vtk_to_numpy(pd.GetCellData().GetArray("BoundaryLabels")).astype(np.int64)
        for l in np.unique(bl):
            if l == 0:
                continue
            sel = (bl[:, 0] == l) | (bl[:, 1] == l)
            h, nm = defects(t[sel])
            rows.append((int(l), int(sel.sum()), h, nm))
    else:
        sc = vtk_to_numpy(pd.GetPointData().GetScalars()).astype(np.int64)
        fl = sc[t[:, 0]]
        for l in np.unique(fl):
            sel = fl == l
            h, nm = defects(t[sel])
            rows.append((int(l), int(sel.sum()), h, nm))
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="+", default=list(CASES))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--medsurf", default=str(ROOT / "target/release/medsurf"))
    ap.add_argument("--work", default=str(ROOT / "target/peer-bench"))
    ap.add_argument("--json", help="also write the results here")
    a = ap.parse_args()
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    results = []
    for case in a.cases:
        nii = work / f"{case}.nii.gz"
        if not nii.exists():
            labels = write_case(case, nii)
            print(f"{case}: wrote {nii} with {len(labels)} labels", flush=True)

        def ms(method):
            return lambda: [a.medsurf, "run", str(nii), "--preset", "raw", "--multilabel", "shared",
                            "--shared-surface", method, "-o", str(work / f"{case}-{method}.vtm"),
                            "--report", str(work / f"{case}-{method}.json")]

        tools = {
            "medsurf-hybrid": (ms("hybrid"), work / f"{case}-hybrid.vtm"),
            "medsurf-dualcells": (ms("dual-cells"), work / f"{case}-dual-cells.vtm"),
            "vtk-surfacenets": (lambda: [py, "-c", VTK_SN, str(nii), str(work / f"{case}-sn.vtp"), str(a.threads)],
                                work / f"{case}-sn.vtp"),
            "vtk-dfe": (lambda: [py, "-c", VTK_DFE, str(nii), str(work / f"{case}-dfe.vtp"), str(a.threads)],
                        work / f"{case}-dfe.vtp"),
        }
        row = {"case": case}
        for name, (cmd, out) in tools.items():
            times, rss, ext = [], [], []
            for _ in range(a.repeats):
                dt, mem, stdout = timed(cmd())
                times.append(dt)
                rss.append(mem)
                if name.startswith("medsurf"):
                    rep = json.loads(Path(str(out).replace(".vtm", ".json")).read_text())
                    ext.append(rep["timings_s"].get("extract", float("nan")))
                else:
                    ext.append(float(stdout.strip().splitlines()[-1]))
            rows = check(name, out)
            faces = sum(r[1] for r in rows)
            row[name] = {
                "median_s": statistics.median(times), "times_s": times, "extract_median_s": statistics.median(ext),
                "peak_rss_mib": max(rss), "label_faces": faces, "labels": len(rows),
                "hole_edges": sum(r[2] for r in rows), "nonmanifold_edges": sum(r[3] for r in rows),
                "labels_not_closed_manifold": sum(1 for r in rows if r[2] or r[3]),
            }
            x = row[name]
            print(f"{case} {name:18s} wall {x['median_s']:7.3f} s  extract {x['extract_median_s']:7.3f} s  "
                  f"peak {x['peak_rss_mib']:7.0f} MiB  label faces {faces}  holes {x['hole_edges']}  "
                  f"non-manifold {x['nonmanifold_edges']}  bad labels {x['labels_not_closed_manifold']}/{len(rows)}",
                  flush=True)
        results.append(row)
    print()
    print("| case | tool | wall s (median) | extract s | peak MiB | label faces | hole edges | non-manifold edges "
          "| labels not closed+manifold |")
    print("|---|---|---|---|---|---|---|---|---|")
    for row in results:
        for name, x in row.items():
            if name == "case":
                continue
            print(f"| {row['case']} | {name} | {x['median_s']:.2f} | {x['extract_median_s']:.2f} | "
                  f"{x['peak_rss_mib']:.0f} | {x['label_faces']} | {x['hole_edges']} | {x['nonmanifold_edges']} | "
                  f"{x['labels_not_closed_manifold']}/{x['labels']} |")
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
