#!/usr/bin/env python3
"""Smoothing fidelity against VTK's smoothers on the same extracted meshes, same run.

For each analytic phantom, medsurf extracts the raw marching-cubes surface (`--preset raw`);
then, on exactly that mesh,

- `slicer`: vtkWindowedSincPolyDataFilter with 3D Slicer's parameters (smoothing factor
  0.5 -> pass band 10^(-4*0.5) = 0.01, 20 iterations, NormalizeCoordinates on, non-manifold
  smoothing on, boundary and feature-edge smoothing off), run as Slicer does, in voxel
  index space (the mesh is mapped to IJK with the grid, smoothed, mapped back);
- `vtk-laplace`: vtkSmoothPolyDataFilter, 20 iterations, relaxation 0.5;
- `vtk-constrained`: vtkConstrainedSmoothingFilter, 20 iterations, relaxation 0.5,
  constraint distance half the smallest voxel spacing;

- `vtk-surfacenets`: vtkSurfaceNets3D on the label map itself (its own extraction and
  constrained smoothing, default settings: 16 iterations, relaxation 0.5, constraint box
  half a voxel), in voxel index space, mapped to world with the grid;

and medsurf's own presets (`surgical-planning`, the default; `medsurf run` end to end, the
smoothing time read from the report). Every result is measured by `medsurf compare`
against the phantom's analytic surface (volume error, mean / p95 / max distance from the
mesh to the truth); for two-spheres also the gap: the smallest distance from a vertex of
one sphere to the other sphere's surface (pyvista implicit distance), truth 2.0 mm. And
the voxel agreement (`medsurf compare --voxels`): the share of the mask's boundary voxel
centres the surface puts on the mask's side, and Dice at the voxel centres (1.0 for raw
marching cubes by construction).

Times: seconds per million input triangles, median of --repeat runs (VTK filter only;
medsurf's `smooth` stage from its report, which includes the constraint layer and volume
correction).

Usage: .venv/bin/python benches/compare_smoothing.py [--medsurf target/release/medsurf]
       [--repeat 3] [--cases all]

`--cases all` adds the rest of the analytic zoo (the vessel phantoms, three-labels,
thin-shell, the r 20 spheres, the torus; about 3 minutes with --repeat 1) and prints, per
phantom, issue 17's bound (two-sided Hausdorff <= raw marching cubes', mean <= 0.6 x raw)
and which smoothers meet it.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import pyvista as pv
import vtk

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

CASES = [
    ("sphere-r40", [1]),
    ("sphere-r40-aniso", [1]),
    ("sphere-r40-oblique", [1]),
    ("two-spheres", [1, 2]),
    ("vessel-tree", [1]),
]

# The rest of the analytic zoo (issue 17's "every phantom"): `--cases all` runs them too.
MORE_CASES = [
    ("sphere", [1]),
    ("sphere-aniso", [1]),
    ("sphere-oblique", [1]),
    ("torus", [1]),
    ("three-labels", [1, 2, 3]),
    ("thin-shell", [1]),
    ("vessel-y", [1]),
    ("vessel-cross", [1]),
    ("vessel-thin", [1]),
    ("vessel-ring", [1]),
    ("vessel-kissing", [1]),
    ("vessel-noisy", [1]),
]

# medsurf presets run per case (the default everywhere, plus the one meant for the shape).
PRESETS = {c: ["surgical-planning", "vessels"] for c, _ in CASES + MORE_CASES
           if c.startswith("vessel-")}


def phantom_ref(name):
    path = os.path.join(ROOT, "phantoms", name + ".toml")
    return "phantom:" + path


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"failed: {' '.join(cmd)}\n{r.stderr}")
    return r.stdout


def grid_matrix(report):
    """4x4 index -> LPS world matrix from a medsurf report's grid."""
    g = report["grid"]
    d = np.array(g["direction_columns"], dtype=float)  # list of columns
    s = np.array(g["spacing_mm"], dtype=float)
    m = np.eye(4)
    m[:3, :3] = d.T * s  # columns = direction * spacing
    m[:3, 3] = g["origin_lps_mm"]
    return m


def transformed(mesh, m):
    out = mesh.copy()
    pts = np.c_[out.points, np.ones(out.n_points)] @ m.T
    out.points = pts[:, :3]
    return out


def vtk_filter(kind, mesh, spacing):
    if kind == "slicer":
        f = vtk.vtkWindowedSincPolyDataFilter()
        f.SetPassBand(0.01)
        f.SetNumberOfIterations(20)
        f.NormalizeCoordinatesOn()
        f.BoundarySmoothingOff()
        f.FeatureEdgeSmoothingOff()
        f.NonManifoldSmoothingOn()
    elif kind == "vtk-laplace":
        f = vtk.vtkSmoothPolyDataFilter()
        f.SetNumberOfIterations(20)
        f.SetRelaxationFactor(0.5)
        f.BoundarySmoothingOff()
        f.FeatureEdgeSmoothingOff()
    elif kind == "vtk-constrained":
        f = vtk.vtkConstrainedSmoothingFilter()
        f.SetNumberOfIterations(20)
        f.SetRelaxationFactor(0.5)
        f.SetConstraintDistance(0.5 * min(spacing))
    else:
        raise ValueError(kind)
    f.SetInputData(mesh)
    t = time.perf_counter()
    f.Update()
    dt = time.perf_counter() - t
    return pv.wrap(f.GetOutput()), dt


def measure(medsurf, path, phantom, label):
    out = run([medsurf, "compare", path, f"{phantom}#{label}", "--voxels", f"{phantom}#{label}", "--json"])
    j = json.loads(out[: out.rindex("}") + 1])
    return {
        "dv": j["volume_rel_diff"],
        "mean": j["a_to_b_mm"]["mean"],
        "p95": j["a_to_b_mm"]["p95"],
        "max": j["a_to_b_mm"]["max"],
        # Two-sided: the Hausdorff distance and the mean of the two directed means (the
        # figures issue 17 compares against raw marching cubes).
        "hausdorff": j["hausdorff_mm"],
        "mean2": 0.5 * (j["a_to_b_mm"]["mean"] + j["b_to_a_mm"]["mean"]),
        "vox_share": j["voxels"]["share"],
        "vox_dice": j["voxels"]["dice"],
    }


def surface_nets(medsurf, ph, tmp, name, labels, m):
    """vtkSurfaceNets3D on the phantom's label map (voxel index space), mapped to world."""
    import nibabel as nib

    nii = os.path.join(tmp, f"{name}.nii.gz")
    run([medsurf, "phantom", ph[len("phantom:"):], "-o", nii])
    arr = np.asanyarray(nib.load(nii).dataobj)
    img = pv.ImageData(dimensions=arr.shape)
    img.point_data["labels"] = arr.flatten(order="F").astype(np.float32)
    outs, dt_total = {}, 0.0
    for l in labels:
        f = vtk.vtkSurfaceNets3D()
        f.SetInputData(img)
        f.SetValue(0, l)
        f.SetOutputMeshTypeToTriangles()
        t = time.perf_counter()
        f.Update()
        dt_total += time.perf_counter() - t
        outs[l] = transformed(pv.wrap(f.GetOutput()).extract_surface().triangulate().clean(), m)
    return outs, dt_total


def gap(a, b):
    d1 = np.abs(a.compute_implicit_distance(b)["implicit_distance"]).min()
    d2 = np.abs(b.compute_implicit_distance(a)["implicit_distance"]).min()
    return float(min(d1, d2))


def split_labels(mesh, labels):
    out = {}
    for l in labels:
        part = mesh.extract_cells(np.where(mesh.cell_data["label"] == l)[0])
        out[l] = part.extract_surface().triangulate().clean()
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--medsurf", default=os.path.join(ROOT, "target", "release", "medsurf"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cases", default=",".join(c for c, _ in CASES),
                    help="comma-separated phantom names, or `all` for the whole zoo")
    args = ap.parse_args()
    wanted = set(args.cases.split(","))
    if "all" in wanted:
        wanted = {c for c, _ in CASES + MORE_CASES}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, labels in CASES + MORE_CASES:
            if name not in wanted:
                continue
            ph = phantom_ref(name)
            raw_path = os.path.join(tmp, f"{name}-raw.vtp")
            rep_path = os.path.join(tmp, f"{name}-raw.json")
            run([args.medsurf, "run", ph, "--preset", "raw", "--no-compress", "-o", raw_path,
                 "--report", rep_path])
            rep = json.load(open(rep_path))
            m = grid_matrix(rep)
            spacing = rep["grid"]["spacing_mm"]
            raw = pv.read(raw_path)
            parts = split_labels(raw, labels)
            ntri = sum(p.n_cells for p in parts.values())
            results = {"raw": (parts, None)}
            for kind in ["slicer", "vtk-laplace", "vtk-constrained"]:
                outs, times = {}, []
                for _ in range(args.repeat):
                    outs, dt_total = {}, 0.0
                    for l, p in parts.items():
                        if kind == "slicer":
                            ijk = transformed(p, np.linalg.inv(m))
                            s, dt = vtk_filter(kind, ijk, spacing)
                            s = transformed(s, m)
                        else:
                            s, dt = vtk_filter(kind, p, spacing)
                        outs[l] = s
                        dt_total += dt
                    times.append(dt_total)
                results[kind] = (outs, statistics.median(times))
            times = []
            for _ in range(args.repeat):
                outs, dt = surface_nets(args.medsurf, ph, tmp, name, labels, m)
                times.append(dt)
            results["vtk-surfacenets"] = (outs, statistics.median(times))
            # medsurf end to end with its presets.
            for preset in PRESETS.get(name, ["surgical-planning"]):
                times = []
                for _ in range(args.repeat):
                    mp = os.path.join(tmp, f"{name}-{preset}.vtp")
                    mr = os.path.join(tmp, f"{name}-{preset}.json")
                    run([args.medsurf, "run", ph, "--preset", preset, "--no-compress",
                         "-o", mp, "--report", mr])
                    times.append(json.load(open(mr))["timings_s"].get("smooth", float("nan")))
                key = "medsurf" if preset == "surgical-planning" else f"medsurf-{preset}"
                results[key] = (split_labels(pv.read(mp), labels), statistics.median(times))
            for kind, (outs, dt) in results.items():
                per = []
                for l, s in outs.items():
                    path = os.path.join(tmp, f"{name}-{kind}-{l}.vtp")
                    s.save(path)
                    per.append(measure(args.medsurf, path, ph, l))
                row = {
                    "case": name,
                    "method": kind,
                    "dv_pct": 100 * max((x["dv"] for x in per), key=abs),
                    "mean": max(x["mean"] for x in per),
                    "p95": max(x["p95"] for x in per),
                    "max": max(x["max"] for x in per),
                    "hausdorff": max(x["hausdorff"] for x in per),
                    "mean2": max(x["mean2"] for x in per),
                    "vox_share": min(x["vox_share"] for x in per),
                    "vox_dice": min(x["vox_dice"] for x in per),
                    "gap": gap(outs[1], outs[2]) if len(outs) == 2 else None,
                    "s_per_mtri": None if dt is None else dt / (ntri / 1e6),
                }
                rows.append(row)
                print(json.dumps(row), file=sys.stderr)
    print(f"{'case':20} {'method':16} {'dV %':>8} {'mean':>7} {'p95':>7} {'max':>7} "
          f"{'H2':>7} {'mean2':>7} {'gap':>7} {'s/Mtri':>8} {'vox %':>8} {'Dice':>7}")
    for r in rows:
        gap_s = "" if r["gap"] is None else f"{r['gap']:.3f}"
        t = "" if r["s_per_mtri"] is None else f"{r['s_per_mtri']:.2f}"
        print(f"{r['case']:20} {r['method']:16} {r['dv_pct']:8.3f} {r['mean']:7.3f} "
              f"{r['p95']:7.3f} {r['max']:7.3f} {r['hausdorff']:7.3f} {r['mean2']:7.3f} "
              f"{gap_s:>7} {t:>8} {100 * r['vox_share']:8.3f} {r['vox_dice']:7.5f}")
    # Issue 17's goals per case: the default against raw marching cubes (two-sided
    # Hausdorff <= raw, mean <= 0.6 x raw), and whether any smoother meets them.
    print()
    print(f"{'case':20} {'raw H2':>7} {'raw m2':>7} {'default H2':>10} {'m2/raw':>7} "
          f"{'best smoother H2':>22} {'H2<=raw and m2<=0.6raw':>24}")
    for case in dict.fromkeys(r["case"] for r in rows):
        rs = {r["method"]: r for r in rows if r["case"] == case}
        raw, dflt = rs["raw"], rs["medsurf"]
        smoothers = {k: v for k, v in rs.items() if k != "raw"}
        best = min(smoothers, key=lambda k: smoothers[k]["hausdorff"])
        meets = [k for k, v in smoothers.items()
                 if v["hausdorff"] <= raw["hausdorff"] and v["mean2"] <= 0.6 * raw["mean2"]]
        print(f"{case:20} {raw['hausdorff']:7.3f} {raw['mean2']:7.3f} "
              f"{dflt['hausdorff']:10.3f} {dflt['mean2'] / raw['mean2']:7.2f} "
              f"{best + ' ' + format(smoothers[best]['hausdorff'], '.3f'):>22} "
              f"{','.join(meets) or '-':>24}")


if __name__ == "__main__":
    main()
