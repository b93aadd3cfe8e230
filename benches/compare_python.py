#!/usr/bin/env python3
"""The Python package against the CLI (issue 21), in one run on the same inputs.

1. Overhead of the Python call: `medsurf run CASE -o x.vtp --report r.json` (the CLI, a
   process) against `medsurf.extract(nibabel.load(CASE))` and `medsurf.run(CASE, x.vtp)`
   in this process. For each: wall time, and wall time minus the stages the report
   times (`timings_s`), i.e. what the call adds around the library.
2. Batch throughput: the 20-case set of docs/batch.md (sphere, torus, two-spheres,
   sphere-aniso, three-labels, each ×4, written as NIfTI), `medsurf batch --jobs J`
   against `medsurf.batch(set, out, client=Client(LocalCluster(n_workers=J,
   threads_per_worker=1)))`, J = 1, 2; the cluster's start is timed apart.

Medians of --repeat runs (default 5 for 1, 3 for 2). Usage:
    .venv/bin/python benches/compare_python.py --medsurf target/release/medsurf [--repeat N]
(the installed package should be built from the same tree: `pip install .`).
"""
import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import nibabel as nib

import medsurf

SET = ["sphere", "torus", "two-spheres", "sphere-aniso", "three-labels"]


def median_time(fn, n):
    ts, out = [], None
    for _ in range(n):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def staged(report):
    return sum(v for v in report["timings_s"].values())


def overhead(exe, work, cases, n):
    rows = []
    for case in cases:
        path = work / f"{case}.nii.gz"
        subprocess.run([exe, "phantom", case, "-o", path], check=True, capture_output=True)
        rep = work / "r.json"

        def cli():
            subprocess.run(
                [exe, "run", path, "-o", work / "cli.vtp", "--report", rep], check=True, capture_output=True
            )
            return json.loads(rep.read_text())

        def py_extract():
            s = medsurf.extract(nib.load(path))
            return s

        def py_run():
            return medsurf.run(path, work / "py.vtp")

        t_cli, r_cli = median_time(cli, n)
        t_ex, surfaces = median_time(py_extract, n)
        t_run, r_run = median_time(py_run, n)
        # extract's report is in each surface's entry; its timings are the run's.
        r_ex = medsurf.run(path, None)
        rows.append(
            {
                "case": case,
                "cli_wall_s": t_cli,
                "cli_outside_stages_s": t_cli - staged(r_cli),
                "py_extract_wall_s": t_ex,
                "py_extract_outside_stages_s": t_ex - staged(r_ex),
                "py_run_wall_s": t_run,
                "py_run_outside_stages_s": t_run - staged(r_run),
                "stages_s": {k: round(v, 4) for k, v in r_cli["timings_s"].items()},
            }
        )
    return rows


def throughput(exe, work, n):
    from distributed import Client, LocalCluster

    sdir = work / "set"
    sdir.mkdir()
    for name in SET:
        subprocess.run([exe, "phantom", name, "-o", sdir / f"{name}.nii.gz"], check=True, capture_output=True)
        for i in range(1, 4):
            shutil.copy(sdir / f"{name}.nii.gz", sdir / f"{name}-{i}.nii.gz")
    ncases = len(list(sdir.glob("*.nii.gz")))
    rows = []
    for jobs in (1, 2):
        def cli():
            out = work / f"cli-{jobs}"
            shutil.rmtree(out, ignore_errors=True)
            subprocess.run([exe, "batch", sdir, "-o", out, "--jobs", str(jobs), "-q"], check=True)

        t_cli, _ = median_time(cli, n)
        t0 = time.perf_counter()
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
        t_start = time.perf_counter() - t0

        def dask():
            out = work / f"dask-{jobs}"
            shutil.rmtree(out, ignore_errors=True)
            s = medsurf.batch(sdir, out, client=client)
            assert s["counts"]["done"] == ncases, s["counts"]

        t_dask, _ = median_time(dask, n)
        client.close()
        cluster.close()
        rows.append(
            {
                "jobs_or_workers": jobs,
                "cases": ncases,
                "cli_batch_wall_s": t_cli,
                "cli_cases_per_min": ncases * 60 / t_cli,
                "dask_wall_s": t_dask,
                "dask_cases_per_min": ncases * 60 / t_dask,
                "dask_cluster_start_s": t_start,
            }
        )
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--medsurf", required=True, help="the CLI binary (release)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--cases", default="sphere,three-labels,vessel-tree")
    ap.add_argument("--skip-batch", action="store_true")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        work = Path(d)
        out = {"overhead": overhead(a.medsurf, work, a.cases.split(","), a.repeat)}
        if not a.skip_batch:
            out["throughput"] = throughput(a.medsurf, work, max(3, a.repeat // 2))
    json.dump(out, sys.stdout, indent=2)
    print()


if __name__ == "__main__":
    main()
