#!/usr/bin/env python3
"""Where a remeshed (or any) vessel surface is farthest from its capsule phantom's truth.

An analysis tool for issue 20, not a test: it prints the worst points of a surface in both
directions (mesh samples -> truth, truth samples -> mesh) and says what each lies on (a
free end's cap, a crease between two capsules: a crotch, or where two vessels touch, or
the tube), and it can measure what a
perfect reference would give: with `--oracle`, every vertex (or, with `--near MM`, every
vertex within MM of a second capsule's surface, i.e. near a crease) is first moved to the
nearest point of the analytic surface, so the residual is what the mesh's connectivity
and edge lengths alone leave (faces that bridge a crease, chords across a cap); with
`--crease MM` the vertices within MM of a crease line (where two capsules' surfaces
meet) are moved onto that line, as a mesh with a row of vertices there would have them.

Truth: the phantom's capsules (every vessel phantom in phantoms/ is a union of
capsules; its signed distance is the minimum over the capsules, exact outside, a lower
bound on the depth inside). Mesh samples: 15 barycentric points per triangle (quads
split by vtkTriangleFilter). Truth samples: 20 000 random points per capsule surface,
those on no other capsule's interior. Truth -> mesh distances are signed by the mesh's
normals (vtkImplicitPolyDataDistance): + = the truth point is outside the mesh, i.e. the
mesh lies inside the truth there.

Usage (the venv of benches/requirements.txt):
  medsurf run phantom:vessel-cross --preset vessels --remesh tubes -o cross.vtp
  python benches/remesh_worst_points.py vessel-cross cross.vtp [--oracle [--near 1.0]
      [--crease 0.5]] \
      [--write moved.vtp] [--top 5]
"""

import argparse
import sys
import tomllib
from pathlib import Path

import numpy as np
import vtk
from vtk.util.numpy_support import numpy_to_vtk, vtk_to_numpy

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benches"))
from compare_decimate import read_vtp as read  # noqa: E402

# A point near a second capsule lies on a crease (a crotch, or where two vessels touch)
# unless the two are consecutive pieces of one bent vessel: they share an end and their
# axes turn by less than this (the ring phantom's chain turns by 22.5 degrees a joint).
CROTCH_TURN_DEG = 30.0


class Capsules:
    def __init__(self, phantom):
        spec = tomllib.load(open(ROOT / "phantoms" / f"{phantom}.toml", "rb"))
        caps = [s for s in spec["shapes"] if s["kind"] == "capsule"]
        if len(caps) != len(spec["shapes"]):
            sys.exit(f"{phantom}: not a union of capsules (shapes other than capsule)")
        self.a = np.array([c["a"] for c in caps], float)
        self.b = np.array([c["b"] for c in caps], float)
        self.r = np.array([c["radius"] for c in caps], float)
        ends = np.concatenate([self.a, self.b])
        self.free = lambda p: (np.linalg.norm(ends - p, axis=1) < 1e-6).sum() == 1
        d = self.b - self.a
        self.dir = d / np.linalg.norm(d, axis=1)[:, None]

    def axis_points(self, p):
        """(n, capsules, 3) nearest axis points and (n, capsules) their parameter."""
        d = self.b - self.a
        t = ((p[:, None, :] - self.a[None]) * d[None]).sum(2) / (d * d).sum(1)[None]
        t = np.clip(t, 0.0, 1.0)
        return self.a[None] + t[..., None] * d[None], t

    def sdfs(self, p):
        q, t = self.axis_points(p)
        return np.linalg.norm(p[:, None] - q, axis=2) - self.r[None], t

    def sdf(self, p):
        return self.sdfs(p)[0].min(1)

    def where(self, p):
        s, t = self.sdfs(p[None])
        s, t = s[0], t[0]
        order = np.argsort(s)
        c, c2 = order[0], order[1] if len(order) > 1 else order[0]
        if t[c] < 1e-3 and self.free(self.a[c]) or t[c] > 1 - 1e-3 and self.free(self.b[c]):
            return f"cap of capsule {c} (r {self.r[c]})"
        turn, joined = self.turn_joined(c, c2)
        if len(order) > 1 and s[c2] < 1.5 and self.crease_pair(c, c2):
            return (f"crease of capsules {c} / {c2} (r {self.r[c]} / {self.r[c2]}, "
                    f"{s[c2]:.2f} mm from the second, axes {turn:.0f} deg apart"
                    f"{'' if joined else ', no common end'})")
        return f"tube of capsule {c} (r {self.r[c]}) at t {t[c]:.2f}"

    def surface_samples(self, per=20000, seed=1):
        rng = np.random.default_rng(seed)
        out = []
        for c in range(len(self.r)):
            ax = self.b[c] - self.a[c]
            u = rng.normal(size=(per, 3))
            u /= np.linalg.norm(u, axis=1)[:, None]
            t = rng.uniform(-0.3, 1.3, per)
            base = self.a[c] + np.clip(t, 0, 1)[:, None] * ax
            body = (t >= 0) & (t <= 1)
            v = u.copy()
            v[body] -= (v[body] @ self.dir[c])[:, None] * self.dir[c]
            v /= np.linalg.norm(v, axis=1)[:, None]
            end = ~body
            side = np.where(t < 0, -1.0, 1.0)
            v[end] = u[end] * np.sign((u[end] @ self.dir[c]) * side[end])[:, None]
            out.append(base + self.r[c] * v)
        pts = np.concatenate(out)
        return pts[np.abs(self.sdf(pts)) < 1e-9]

    def nearest_on_surface(self, p, rounds=20):
        """A point of the union's surface near each of `p`: moved to the surface of the
        capsule its signed distance comes from, again while that lands inside another
        capsule (near a crease it converges onto the crease line)."""
        x = p.copy()
        for _ in range(rounds):
            q, _ = self.axis_points(x)
            s = np.linalg.norm(x[:, None] - q, axis=2) - self.r[None]
            c = s.argmin(1)
            if np.all(np.abs(s[np.arange(len(x)), c]) < 1e-9):
                break
            qc = q[np.arange(len(x)), c]
            d = x - qc
            d /= np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
            x = qc + d * self.r[c][:, None]
        return x

    def turn_joined(self, c, c2):
        """The angle between the axes of capsules c and c2 (degrees) and whether they
        share an end."""
        turn = np.degrees(np.arccos(np.clip(abs(self.dir[c] @ self.dir[c2]), -1, 1)))
        joined = min(np.linalg.norm(x - y) for x in (self.a[c], self.b[c])
                     for y in (self.a[c2], self.b[c2])) < 1e-6
        return turn, joined

    def crease_pair(self, c, c2):
        """Whether capsules c and c2 meet in a crease (not two pieces of one bent vessel)."""
        turn, joined = self.turn_joined(c, c2)
        return turn > CROTCH_TURN_DEG or not joined

    def on_capsule(self, x, c):
        q, _ = self.axis_points(x[None])
        q = q[0, c]
        d = x - q
        return q + d / max(np.linalg.norm(d), 1e-12) * self.r[c]

    def nearest_on_crease(self, x, rounds=60):
        """The point of the crease line of the two capsules nearest `x` (alternating
        projection onto their surfaces), or None when `x`'s two nearest capsules do not
        form a crease or the point lies inside a third."""
        s = self.sdfs(x[None])[0][0]
        if len(s) < 2:
            return None
        c, c2 = np.argsort(s)[:2]
        if not self.crease_pair(c, c2):
            return None
        y = x.copy()
        for _ in range(rounds):
            y = self.on_capsule(self.on_capsule(y, c), c2)
        s = self.sdfs(y[None])[0][0]
        if abs(s[c]) > 1e-6 or abs(s[c2]) > 1e-6 or s.min() < -1e-6:
            return None
        return y


def triangles(pd):
    f = vtk.vtkTriangleFilter()
    f.SetInputData(pd)
    f.Update()
    t = f.GetOutput()
    return t, vtk_to_numpy(t.GetPoints().GetData()).astype(float), vtk_to_numpy(
        t.GetPolys().GetConnectivityArray()).reshape(-1, 3)


def report(title, pts, vals, caps, top):
    print(f"{title}: max {np.abs(vals).max():.3f} mean {np.abs(vals).mean():.3f} mm")
    seen = []
    for k in np.argsort(-np.abs(vals)):
        if all(np.linalg.norm(pts[k] - s) > 2.0 for s in seen):
            seen.append(pts[k])
            print(f"  {vals[k]:+.3f} at {np.round(pts[k], 2)}: {caps.where(pts[k])}")
        if len(seen) >= top:
            break


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("phantom")
    ap.add_argument("mesh")
    ap.add_argument("--oracle", action="store_true",
                    help="move vertices to the nearest point of the truth first")
    ap.add_argument("--near", type=float, default=None,
                    help="with --oracle: only vertices within this many mm of a second capsule's surface")
    ap.add_argument("--crease", type=float, default=None,
                    help="with --oracle: vertices within this many mm of a crease line go onto "
                    "it (a row of vertices on the crease, where the mesh has one near)")
    ap.add_argument("--write", help="write the (moved) mesh here")
    ap.add_argument("--top", type=int, default=5)
    a = ap.parse_args()
    caps = Capsules(a.phantom)
    pd = read(a.mesh)
    if a.oracle:
        p = vtk_to_numpy(pd.GetPoints().GetData()).astype(float)
        moved = caps.nearest_on_surface(p)
        if a.near is not None:
            s = np.sort(caps.sdfs(p)[0], axis=1)
            keep = ~(s[:, 1] < a.near) if s.shape[1] > 1 else np.ones(len(p), bool)
            moved[keep] = p[keep]
        if a.crease is not None:
            on = 0
            for k in range(len(p)):
                y = caps.nearest_on_crease(p[k])
                if y is not None and np.linalg.norm(y - p[k]) < a.crease:
                    moved[k] = y
                    on += 1
            print(f"oracle: {on} vertices onto a crease line")
        shift = np.linalg.norm(moved - p, axis=1)
        print(f"oracle: {int((shift > 0).sum())} of {len(p)} vertices moved, "
              f"by up to {shift.max():.3f} mm")
        pts = vtk.vtkPoints()
        pts.SetData(numpy_to_vtk(moved, deep=True))
        pd.SetPoints(pts)
    if a.write:
        w = vtk.vtkXMLPolyDataWriter()
        w.SetFileName(a.write)
        w.SetInputData(pd)
        w.Write()
    tri, P, F = triangles(pd)
    bary = [(i / 4, j / 4, 1 - i / 4 - j / 4) for i in range(5) for j in range(5 - i)]
    S = np.concatenate([P[F[:, 0]] * x + P[F[:, 1]] * y + P[F[:, 2]] * z for x, y, z in bary])
    report("mesh -> truth (signed distance of the mesh samples, + outside the truth)",
           S, caps.sdf(S), caps, a.top)
    T = caps.surface_samples()
    f = vtk.vtkImplicitPolyDataDistance()
    f.SetInput(tri)
    out = vtk.vtkDoubleArray()
    f.FunctionValue(numpy_to_vtk(np.ascontiguousarray(T), deep=True), out)
    report("truth -> mesh (+ = the mesh lies inside the truth there)",
           T, vtk_to_numpy(out), caps, a.top)


if __name__ == "__main__":
    main()
