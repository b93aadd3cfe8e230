#!/usr/bin/env python3
"""Scale benchmark (issue 16, "Measure"): medsurf's default preset against 3D Slicer's
closed-surface export rebuilt from VTK, on 100+-label atlases, same input, same run.

Cases (built-in phantoms, written once with `medsurf phantom NAME -o NAME.nii.gz`):

  atlas-like    181 x 217 x 181, 1 mm, 121 labels (brain-atlas-like: touching cells,
                1 and 2 mm sulci, thin capsules and plates)
  atlas-large   512 x 512 x 400, 0.8 x 0.8 x 1.5 mm, 121 labels (TotalSegmentator-sized)

Tools, each in its own process (wall time = load to write; peak RSS from GNU time):

  medsurf       `medsurf run X.nii.gz -o X.vtm --report X.json` (the default preset; the
                report's timings_s gives the stages)
  slicer-vtk    3D Slicer's binary-labelmap -> closed-surface conversion rebuilt from VTK:
                per label, the label's bounding box plus one voxel (Slicer keeps each
                segment cropped to its extent) -> vtkDiscreteFlyingEdges3D (value = label)
                -> vtkWindowedSincPolyDataFilter (20 iterations, pass band
                10^(-4 x smoothing factor) = 0.01 for Slicer's default factor 0.5, as
                vtkBinaryLabelmapToClosedSurfaceConversionRule computes it; normalize
                coordinates on, boundary and feature-edge smoothing off, non-manifold
                smoothing on) -> vtkPolyDataNormals
                (consistency on, splitting off) -> vtkAppendPolyData -> one .vtp with a
                `label` cell array; vtkSMPTools on STDThread with --threads threads.

Checks, after timing, with one numpy routine for both tools, in voxel index space
(medsurf writes LPS world mm, mapped back through the NIfTI affine; the VTK pipeline works
in `index x spacing`):

  faces                  total triangles of all labels
  labels not closed/2-manifold   an edge used once is a hole, more than twice non-manifold
  voxelisation           each label's surface is voxelised at the voxel centres by ray
                         parity: rays along k through every (i, j) centre column (shifted
                         by 1e-6 voxel in i and j so no ray runs through a vertex or along
                         an edge), crossings sorted per column, centres between the 1st and
                         2nd, 3rd and 4th... crossing are inside (a column with an odd number
                         of crossings is counted as `odd columns` and left empty)
  overlap voxels         voxel centres inside two or more labels' surfaces
  unclaimed voxels       foreground voxel centres inside no label's surface, in total and at
                         interfaces (a 6-neighbour carries another foreground label)
  Dice / sensitivity / precision  per label against `label map == label` at the centres:
                         the table gives the minimum and median over labels

The last table gives medsurf / slicer-vtk per case: median wall time and peak RSS.

Usage: python benches/compare_scale.py [PHANTOM ...] (default atlas-like)
       [--repeat 3] [--threads 2] [--medsurf target/release/medsurf] [--timeout 1200]
       [--tools medsurf slicer-vtk] [--no-check] [--json out.json]
(a venv with benches/requirements.txt: numpy, scipy, nibabel, vtk)
"""

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CASES = ["atlas-like"]

SLICER_VTK = r"""
import sys, time
import numpy as np
import vtk
from vtkmodules.vtkCommonCore import vtkSMPTools
from vtkmodules.util.numpy_support import vtk_to_numpy, numpy_to_vtk
vtkSMPTools.SetBackend("STDThread"); vtkSMPTools.Initialize(int(sys.argv[3]))
r = vtk.vtkNIFTIImageReader(); r.SetFileName(sys.argv[1]); r.Update()
img = r.GetOutput()
nx, ny, nz = img.GetDimensions()
lab = vtk_to_numpy(img.GetPointData().GetScalars()).reshape(nz, ny, nx)
from scipy import ndimage
boxes = ndimage.find_objects(lab)
app = vtk.vtkAppendPolyData()
for l0, sl in enumerate(boxes):
    if sl is None:
        continue
    l = l0 + 1
    (k0, k1), (j0, j1), (i0, i1) = [(s.start, s.stop - 1) for s in sl]
    voi = vtk.vtkExtractVOI(); voi.SetInputData(img)
    voi.SetVOI(max(i0 - 1, 0), min(i1 + 1, nx - 1), max(j0 - 1, 0), min(j1 + 1, ny - 1),
               max(k0 - 1, 0), min(k1 + 1, nz - 1))
    fe = vtk.vtkDiscreteFlyingEdges3D(); fe.SetInputConnection(voi.GetOutputPort())
    fe.SetValue(0, l); fe.ComputeNormalsOff(); fe.ComputeGradientsOff(); fe.ComputeScalarsOff()
    ws = vtk.vtkWindowedSincPolyDataFilter(); ws.SetInputConnection(fe.GetOutputPort())
    ws.SetNumberOfIterations(20); ws.SetPassBand(0.01)
    ws.BoundarySmoothingOff(); ws.FeatureEdgeSmoothingOff(); ws.NonManifoldSmoothingOn()
    ws.NormalizeCoordinatesOn()
    nm = vtk.vtkPolyDataNormals(); nm.SetInputConnection(ws.GetOutputPort())
    nm.ConsistencyOn(); nm.SplittingOff(); nm.Update()
    pd = vtk.vtkPolyData(); pd.ShallowCopy(nm.GetOutput())
    a = numpy_to_vtk(np.full(pd.GetNumberOfCells(), l, dtype=np.int32), deep=True)
    a.SetName("label"); pd.GetCellData().AddArray(a)
    app.AddInputData(pd)
app.Update()
w = vtk.vtkXMLPolyDataWriter(); w.SetInputData(app.GetOutput()); w.SetFileName(sys.argv[2])
w.SetDataModeToAppended(); w.SetCompressorTypeToZLib(); w.Write()
"""


def timed(cmd, timeout):
    """Runs cmd in its own process group; (seconds, peak RSS MiB) or None on timeout.

    The peak RSS is GNU time's (`/usr/bin/time -f %M`): the rusage of a child forked from
    this (large) Python process can carry the parent's pages copied before the exec
    (measured: 766 MiB for the VTK export forked after the checks, 320 MiB alone)."""
    t0 = time.perf_counter()
    p = subprocess.Popen(["/usr/bin/time", "-f", "maxrss_kib %M"] + cmd, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    while True:
        pid, status, ru = os.wait4(p.pid, os.WNOHANG)
        if pid:
            break
        if time.perf_counter() - t0 > timeout:
            os.killpg(p.pid, signal.SIGTERM)
            os.wait4(p.pid, 0)
            return None
        time.sleep(0.05)
    dt = time.perf_counter() - t0
    err = p.stderr.read()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{cmd[0]} failed:\n{err}")
    m = re.findall(r"^maxrss_kib (\d+)$", err, re.M)
    if not m:
        raise SystemExit(f"no /usr/bin/time output for {cmd[0]}:\n{err}")
    return dt, int(m[-1]) / 1024.0


def polys(pd):
    from vtkmodules.util.numpy_support import vtk_to_numpy

    ca = pd.GetPolys()
    off = vtk_to_numpy(ca.GetOffsetsArray())
    conn = vtk_to_numpy(ca.GetConnectivityArray())
    if len(off) > 1 and not np.all(np.diff(off) == 3):
        raise SystemExit("non-triangle cells in an output")
    return conn.reshape(-1, 3).astype(np.int64)


def edge_defects(tris):
    """(hole edges, non-manifold edges) of one label's triangles."""
    if len(tris) == 0:
        return 0, 0
    e = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    e.sort(axis=1)
    _, c = np.unique(e, axis=0, return_counts=True)
    return int((c == 1).sum()), int((c > 2).sum())


def read_surfaces(tool, out, affine, spacing):
    """{label: (points in voxel index space (n, 3), triangles (m, 3))}."""
    import vtk
    from vtkmodules.util.numpy_support import vtk_to_numpy

    res = {}
    if tool == "medsurf":
        r = vtk.vtkXMLMultiBlockDataReader()
        r.SetFileName(str(out))
        r.Update()
        mb = r.GetOutput()
        inv = np.linalg.inv(affine)
        for b in range(mb.GetNumberOfBlocks()):
            pd = mb.GetBlock(b)
            name = mb.GetMetaData(b).Get(vtk.vtkCompositeDataSet.NAME())
            if pd is None or pd.GetNumberOfCells() == 0:
                continue
            arr = pd.GetCellData().GetArray("label")
            if arr is not None:
                l = int(vtk_to_numpy(arr)[0])
            else:
                m = re.search(r"(\d+)$", name or "")
                if not m:
                    continue
                l = int(m.group(1))
            lps = vtk_to_numpy(pd.GetPoints().GetData()).astype(np.float64)
            ras = lps * np.array([-1.0, -1.0, 1.0])  # medsurf writes LPS, NIfTI is RAS
            ijk = ras @ inv[:3, :3].T + inv[:3, 3]
            res[l] = (ijk, polys(pd))
        return res
    r = vtk.vtkXMLPolyDataReader()
    r.SetFileName(str(out))
    r.Update()
    pd = r.GetOutput()
    pts = vtk_to_numpy(pd.GetPoints().GetData()).astype(np.float64) / np.asarray(spacing)
    t = polys(pd)
    lab = vtk_to_numpy(pd.GetCellData().GetArray("label")).astype(np.int64)
    for l in np.unique(lab):
        sel = t[lab == l]
        used, inv_idx = np.unique(sel, return_inverse=True)
        res[int(l)] = (pts[used], inv_idx.reshape(-1, 3))
    return res


def voxelise(pts, tris, dims):
    """Voxel centres inside a closed surface by ray parity along k.

    Returns (origin (i0, j0, k0), boolean mask of the surface's index box, odd columns)."""
    eps = np.array([1e-6 * np.pi / 3, 1e-6 * np.e / 3])
    lo = np.maximum(np.floor(pts.min(0)).astype(int), 0)
    hi = np.minimum(np.ceil(pts.max(0)).astype(int), np.asarray(dims) - 1)
    shape = hi - lo + 1
    mask = np.zeros(shape, dtype=bool)
    p = pts - lo
    a, b, c = p[tris[:, 0]], p[tris[:, 1]], p[tris[:, 2]]
    xy = np.stack([a[:, :2], b[:, :2], c[:, :2]], axis=1) - eps  # ray at (i, j) + eps
    tmin = np.ceil(xy.min(1)).astype(int)
    tmax = np.floor(xy.max(1)).astype(int)
    ni = tmax[:, 0] - tmin[:, 0] + 1
    nj = tmax[:, 1] - tmin[:, 1] + 1
    keep = (ni > 0) & (nj > 0)
    cols, zs = [], []
    # Triangles are about a voxel wide: loop over the few (di, dj) offsets in their boxes.
    for di in range(int(ni[keep].max(initial=0))):
        for dj in range(int(nj[keep].max(initial=0))):
            sel = keep & (di < ni) & (dj < nj)
            if not sel.any():
                continue
            qi = tmin[sel, 0] + di
            qj = tmin[sel, 1] + dj
            q = np.stack([qi, qj], axis=1).astype(np.float64)
            v = xy[sel]
            # Edge functions: the point is inside iff all three have the same sign.
            def ef(u, w):
                return (w[:, 0] - u[:, 0]) * (q[:, 1] - u[:, 1]) - (w[:, 1] - u[:, 1]) * (q[:, 0] - u[:, 0])
            e0, e1, e2 = ef(v[:, 0], v[:, 1]), ef(v[:, 1], v[:, 2]), ef(v[:, 2], v[:, 0])
            area = e0 + e1 + e2
            hit = ((e0 > 0) & (e1 > 0) & (e2 > 0)) | ((e0 < 0) & (e1 < 0) & (e2 < 0))
            if not hit.any():
                continue
            za, zb, zc = a[sel, 2], b[sel, 2], c[sel, 2]
            # Barycentric weights: e1 ↔ vertex 0, e2 ↔ vertex 1, e0 ↔ vertex 2.
            z = (e1 * za + e2 * zb + e0 * zc) / np.where(area == 0, 1, area)
            cols.append((qi[hit] * shape[1] + qj[hit]))
            zs.append(z[hit])
    if not cols:
        return lo, mask, 0
    col = np.concatenate(cols)
    z = np.concatenate(zs)
    order = np.lexsort((z, col))
    col, z = col[order], z[order]
    starts = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])
    counts = np.diff(np.r_[starts, len(col)])
    odd = counts % 2 == 1
    rank = np.arange(len(col)) - np.repeat(starts, counts)
    bad = np.repeat(odd, counts)
    col, z, rank = col[~bad], z[~bad], rank[~bad]
    enter = rank % 2 == 0
    k0 = np.ceil(z[enter]).astype(int)
    k1 = np.floor(z[~enter]).astype(int)
    cz = col[enter]
    diff = np.zeros((shape[0] * shape[1], shape[2] + 1), dtype=np.int32)
    k0c = np.clip(k0, 0, shape[2])
    k1c = np.clip(k1 + 1, 0, shape[2])
    ok = k1c > k0c
    np.add.at(diff, (cz[ok], k0c[ok]), 1)
    np.add.at(diff, (cz[ok], k1c[ok]), -1)
    mask = (np.cumsum(diff, axis=1)[:, :-1] > 0).reshape(shape)
    return lo, mask, int(odd.sum())


def check(tool, out, labelmap, affine, spacing):
    surfaces = read_surfaces(tool, out, affine, spacing)
    dims = labelmap.shape
    claims = np.zeros(dims, dtype=np.uint8)
    rows = []
    odd_total = 0
    for l, (pts, tris) in sorted(surfaces.items()):
        holes, nonman = edge_defects(tris)
        lo, m, odd = voxelise(pts, tris, dims)
        odd_total += odd
        sl = tuple(slice(lo[a], lo[a] + m.shape[a]) for a in range(3))
        claims[sl] += m.astype(np.uint8)
        truth = labelmap == l
        tp = int((m & truth[sl]).sum())
        fp = int(m.sum()) - tp
        fn = int(truth.sum()) - tp
        dice = 2 * tp / max(2 * tp + fp + fn, 1)
        rows.append({"label": l, "faces": len(tris), "holes": holes, "nonmanifold": nonman,
                     "dice": dice, "sensitivity": tp / max(tp + fn, 1), "precision": tp / max(tp + fp, 1)})
    fg = labelmap > 0
    interface = np.zeros(dims, dtype=bool)
    for ax in range(3):
        a = np.swapaxes(labelmap, 0, ax)
        i = np.swapaxes(interface, 0, ax)
        d = (a[1:] != a[:-1]) & (a[1:] > 0) & (a[:-1] > 0)
        i[1:] |= d
        i[:-1] |= d
    missing = set(int(x) for x in np.unique(labelmap) if x) - set(surfaces)
    return {
        "faces": sum(r["faces"] for r in rows),
        "labels": len(rows),
        "labels_missing": len(missing),
        "labels_not_closed_manifold": sum(1 for r in rows if r["holes"] or r["nonmanifold"]),
        "overlap_voxels": int((claims >= 2).sum()),
        "unclaimed_voxels": int((fg & (claims == 0)).sum()),
        "unclaimed_interface_voxels": int((interface & (claims == 0)).sum()),
        "odd_columns": odd_total,
        "dice_min": min(r["dice"] for r in rows),
        "dice_median": statistics.median(r["dice"] for r in rows),
        "sensitivity_min": min(r["sensitivity"] for r in rows),
        "precision_min": min(r["precision"] for r in rows),
        "worst_label": min(rows, key=lambda r: r["dice"])["label"],
        "per_label": rows,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("cases", nargs="*", default=DEFAULT_CASES, metavar="PHANTOM",
                    help="built-in phantom names (default atlas-like; atlas-large is the big one)")
    ap.add_argument("--tools", nargs="+", default=["medsurf", "slicer-vtk"])
    ap.add_argument("--repeat", "--repeats", dest="repeats", type=int, default=3,
                    help="runs per tool; the median wall time is reported")
    ap.add_argument("--no-check", action="store_true",
                    help="timings only (skip the voxel-centre Dice and mesh checks)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--medsurf", default=str(ROOT / "target/release/medsurf"))
    ap.add_argument("--work", default=str(ROOT / "target/scale-bench"))
    ap.add_argument("--timeout", type=float, default=1200.0,
                    help="seconds per run; a run past it is stopped and reported as such")
    ap.add_argument("--json", help="also write the results here")
    a = ap.parse_args()
    import nibabel as nib

    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    results = []
    for case in a.cases:
        nii = work / f"{case}.nii.gz"
        if not nii.exists():
            subprocess.run([a.medsurf, "phantom", case, "-o", str(nii)], check=True, stdout=subprocess.DEVNULL)
        img = nib.load(str(nii))
        labelmap = np.asarray(img.dataobj)
        spacing = [float(s) for s in img.header.get_zooms()[:3]]
        tools = {
            "medsurf": ([a.medsurf, "run", str(nii), "-o", str(work / f"{case}.vtm"),
                         "--report", str(work / f"{case}.json")], work / f"{case}.vtm"),
            "slicer-vtk": ([sys.executable, "-c", SLICER_VTK, str(nii), str(work / f"{case}-slicer.vtp"),
                            str(a.threads)], work / f"{case}-slicer.vtp"),
        }
        for name in a.tools:
            cmd, out = tools[name]
            times, rss = [], []
            for _ in range(a.repeats):
                r = timed(cmd, a.timeout)
                if r is None:
                    break
                times.append(r[0])
                rss.append(r[1])
            row = {"case": case, "tool": name, "times_s": times}
            if len(times) < a.repeats:
                row["stopped_after_s"] = a.timeout
                print(f"{case} {name}: stopped after {a.timeout:.0f} s", flush=True)
                if not times:
                    results.append(row)
                    continue
            row.update(median_s=statistics.median(times), peak_rss_mib=max(rss))
            if name == "medsurf":
                rep = json.loads((work / f"{case}.json").read_text())
                row["timings_s"] = rep.get("timings_s", {})
                print(f"{case} medsurf stages (last run): " + ", ".join(
                    f"{k} {v:.2f}" for k, v in row["timings_s"].items()
                    if isinstance(v, (int, float))), flush=True)
            results.append(row)
            if a.no_check:
                print(f"{case} {name:10s} wall {row['median_s']:8.2f} s  peak {row['peak_rss_mib']:7.0f} MiB "
                      f" runs {[round(t, 2) for t in times]}", flush=True)
                continue
            row.update(check(name, out, labelmap, img.affine, spacing))
            per = row.pop("per_label")
            row["worst_label_row"] = next(r for r in per if r["label"] == row["worst_label"])
            print(f"{case} {name:10s} wall {row['median_s']:8.2f} s  peak {row['peak_rss_mib']:7.0f} MiB  "
                  f"faces {row['faces']}  open {row['labels_not_closed_manifold']}/{row['labels']}  "
                  f"overlap {row['overlap_voxels']}  unclaimed {row['unclaimed_voxels']} "
                  f"({row['unclaimed_interface_voxels']} at interfaces)  Dice min {row['dice_min']:.4f} "
                  f"median {row['dice_median']:.4f}", flush=True)
    print()
    print("| case | tool | wall s (median) | peak MiB | faces | labels not closed/manifold | overlap voxels "
          "| unclaimed fg voxels (at interfaces) | Dice min / median | sensitivity min | precision min |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        if "median_s" in r and "faces" not in r:
            continue  # --no-check: timings only, in the ratio table below
        if "median_s" not in r:
            print(f"| {r['case']} | {r['tool']} | stopped after {r['stopped_after_s']:.0f} s | | | | | | | | |")
            continue
        n = f" (of {len(r['times_s'])})" if "stopped_after_s" in r else ""
        print(f"| {r['case']} | {r['tool']} | {r['median_s']:.2f}{n} | {r['peak_rss_mib']:.0f} | {r['faces']} | "
              f"{r['labels_not_closed_manifold']}/{r['labels']} | {r['overlap_voxels']} | "
              f"{r['unclaimed_voxels']} ({r['unclaimed_interface_voxels']}) | {r['dice_min']:.4f} / "
              f"{r['dice_median']:.4f} | {r['sensitivity_min']:.4f} | {r['precision_min']:.4f} |")
    print()
    print("| case | medsurf wall s | slicer-vtk wall s | wall ratio (medsurf / vtk) | medsurf peak MiB "
          "| slicer-vtk peak MiB | RSS ratio |")
    print("|---|---|---|---|---|---|---|")
    for case in a.cases:
        m = next((r for r in results if r["case"] == case and r["tool"] == "medsurf" and "median_s" in r), None)
        v = next((r for r in results if r["case"] == case and r["tool"] == "slicer-vtk" and "median_s" in r), None)
        if m and v:
            print(f"| {case} | {m['median_s']:.2f} | {v['median_s']:.2f} | {m['median_s'] / v['median_s']:.2f} | "
                  f"{m['peak_rss_mib']:.0f} | {v['peak_rss_mib']:.0f} | {m['peak_rss_mib'] / v['peak_rss_mib']:.2f} |")
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
