"""`medsurf.batch` on a Dask LocalCluster against `medsurf batch` (issue 21): the same
outputs and summary, resume, a failing case recorded, and a worker killed mid-run."""
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest
import pyvista as pv

import medsurf

from conftest import read_json

distributed = pytest.importorskip("distributed")

GOOD = [
    "sphere",
    "sphere-aniso",
    "sphere-oblique",
    "torus",
    "two-spheres",
    "three-labels",
    "islands",
    "vessel-y",
]


@pytest.fixture(scope="module")
def case_set(tmp_path_factory, cli):
    """8 phantoms written as NIfTI plus 2 bad cases (a truncated .nii.gz, a non-image)."""
    d = tmp_path_factory.mktemp("set")
    for n in GOOD:
        cli("phantom", n, "-o", d / f"{n}.nii.gz")
    gz = (d / "sphere.nii.gz").read_bytes()
    (d / "truncated.nii.gz").write_bytes(gz[: len(gz) // 2])
    (d / "notes.nii").write_bytes(b"these are not voxels\n")
    return d


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    cluster = LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def rows(summary, out):
    """The summary's cases without what may differ between two runs (times, folders)."""
    keep = []
    for c in summary["cases"]:
        surfaces = [{**s, "file": (s["file"] or "").replace(str(out), "OUT")} for s in c["surfaces"]]
        keep.append(
            (c["index"], c["id"], c["status"], c["error"], json.dumps(surfaces, sort_keys=True))
        )
    return keep


def csv_rows(out):
    """summary.csv without the timing columns, folders replaced."""
    import csv

    with open(Path(out) / "summary.csv", newline="") as f:
        table = list(csv.DictReader(f))
    return [
        {k: v.replace(str(out), "OUT") for k, v in r.items() if k != "seconds" and not k.startswith("t_")}
        for r in table
    ]


def models(out):
    """Every model file under `out` (relative path -> bytes)."""
    return {
        str(p.relative_to(out)): p.read_bytes()
        for p in sorted(Path(out).rglob("*"))
        if p.suffix in (".vtm", ".vtp")
    }


def assert_whole(out):
    """No temporary file is left and every model reads back."""
    temps = [p for p in Path(out).rglob("*") if ".tmp-" in p.name]
    assert not temps, temps
    for p in Path(out).rglob("*.vtp"):
        assert pv.read(p).n_cells > 0, p


def test_dask_equals_cli_batch_and_rerun_skips(case_set, client, cli, tmp_path):
    cli_out = tmp_path / "cli"
    p = cli("batch", case_set, "-o", cli_out, "--jobs", "2", "-q", check=False)
    assert p.returncode == 1, p.stdout + p.stderr  # the two bad cases
    expected = read_json(cli_out / "summary.json")

    out = tmp_path / "dask"
    got = medsurf.batch(case_set, out, client=client)
    assert got["counts"] == expected["counts"] == {
        "total": 10,
        "done": 8,
        "skipped": 0,
        "failed": 2,
        "left": 0,
    }
    assert rows(got, out) == rows(expected, cli_out)
    assert read_json(out / "summary.json") == got
    assert csv_rows(out) == csv_rows(cli_out)
    # The same model files, byte for byte.
    assert models(out) == models(cli_out)
    assert_whole(out)

    # A rerun recomputes nothing: every good case skipped, its files untouched.
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*.vtp")}
    again = medsurf.batch(case_set, out, client=client)
    assert again["counts"]["skipped"] == 8 and again["counts"]["done"] == 0
    assert again["counts"]["failed"] == 2
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.vtp")} == before

    # The local runner (no client) is `medsurf batch` itself.
    local = medsurf.batch(case_set, tmp_path / "local", jobs=2)
    assert rows(local, tmp_path / "local") == rows(expected, cli_out)


def test_killed_worker_then_rerun_completes(case_set, client, tmp_path):
    out = tmp_path / "killed"
    pids = client.run(os.getpid)
    result = {}

    def go():
        result["summary"] = medsurf.batch(
            case_set, out, client=client, preset="surgical-planning", measure_truth=True
        )

    t = threading.Thread(target=go)
    t.start()
    # Kill one worker as soon as the first case is under way.
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not any(out.glob("*/")):
        time.sleep(0.01)
    os.kill(next(iter(pids.values())), signal.SIGKILL)
    t.join(timeout=300)
    assert not t.is_alive()
    first = result["summary"]
    assert first["counts"]["total"] == 10
    # Whatever the kill hit is recorded, never half-written under a final name.
    assert_whole(out)
    client.wait_for_workers(2, timeout=60)
    second = medsurf.batch(case_set, out, client=client)
    c = second["counts"]
    assert c["done"] + c["skipped"] == 8 and c["failed"] == 2, c
    assert_whole(out)
    for case in second["cases"]:
        if case["status"] != "failed":
            for s in case["surfaces"]:
                assert s["closed"] and s["manifold"], (case["id"], s)


def test_list_of_cases_and_bad_options(case_set, client, tmp_path):
    cases = [case_set / "sphere.nii.gz", {"id": "t", "input": case_set / "torus.nii.gz", "options": {"smooth": "none"}}]
    got = medsurf.batch(cases, tmp_path / "list", client=client)
    assert [c["id"] for c in got["cases"]] == ["sphere", "t"]
    assert all(c["status"] == "done" for c in got["cases"])
    rep = read_json(tmp_path / "list" / "t" / "report.json")
    assert rep["config"]["smooth"] == "none" and rep["config"]["volume_correction"] is False
    with pytest.raises(medsurf.OptionError):
        medsurf.batch(case_set, tmp_path / "bad", client=client, smoothing="none")
    with pytest.raises(medsurf.OptionError):
        medsurf.batch(cases, tmp_path / "bad2", client=client, jobs=2)
