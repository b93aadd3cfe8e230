"""pytest fixtures of the Python package's tests (run by ./test.sh after the Rust tests).

`MEDSURF_BIN` names the CLI binary to compare against (./test.sh sets it to the one
`cargo test` built); without it the tests build it with cargo.
"""
import json
import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def medsurf_bin() -> str:
    exe = os.environ.get("MEDSURF_BIN")
    if exe and Path(exe).is_file():
        return exe
    subprocess.run(["cargo", "build", "--quiet", "--bin", "medsurf"], cwd=ROOT, check=True)
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    return str(target / "debug" / "medsurf")


@pytest.fixture(scope="session")
def cli(medsurf_bin):
    """Runs the CLI; returns the CompletedProcess (raises on a non-zero exit unless
    check=False)."""

    def run(*args, check=True, env=None):
        p = subprocess.run(
            [medsurf_bin, *map(str, args)],
            capture_output=True,
            text=True,
            env=None if env is None else {**os.environ, **env},
        )
        if check and p.returncode != 0:
            raise AssertionError(f"medsurf {' '.join(map(str, args))} exited {p.returncode}: {p.stderr}")
        return p

    return run


def read_json(path) -> dict:
    return json.loads(Path(path).read_text())
