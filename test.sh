#!/usr/bin/env bash
# Runs the whole medsurf test suite on a fresh machine: installs what the tests need
# (a Python venv with VTK, pyvista, nibabel, scikit-image, pytest and Dask, used to read
# our files back and to test the Python package), checks formatting, runs every Rust test
# (unit, integration, property tests and the real-client tests that call Python VTK),
# builds and installs the Python package (`pip install .`, maturin) and runs its pytest
# suite against the CLI, then the lints, then builds the library without the default
# `cli` feature.
set -euo pipefail
cd "$(dirname "$0")"

# /dev/null must be the null device. On the machines here it has been found replaced by
# a regular file (created before the session started): every `Stdio::null()` writer
# (build-script probes, our tests' children) then appends text to it, and cargo's rustc
# probe (`rustc - --print=cfg …`, whose stdin is /dev/null) compiles that text and fails
# with "failed to run `rustc` to learn about target-specific information"; cargo caches
# that failure in target/.rustc_info.json. `null_device` restores the device when it can
# (root with CAP_MKNOD, as here) and otherwise empties the file before each cargo step.
null_device() {
    [ -c /dev/null ] && return 0
    echo "== /dev/null is not a character device (found: $(stat -c %F /dev/null 2>&1)): restoring it"
    rm -f target/.rustc_info.json
    if mknod -m 666 /dev/.null.medsurf.$$ c 1 3 2>/dev/null && mv -f /dev/.null.medsurf.$$ /dev/null; then
        return 0
    fi
    rm -f /dev/.null.medsurf.$$
    echo "== WARNING: cannot recreate /dev/null (no mknod); emptying the file before each step instead"
    : >/dev/null
}
null_device
# No test reads a terminal: stdin is /dev/null for every step (also when CI starts us
# with stdin closed, so no pipe or file a tool opens can land on descriptor 0).
exec </dev/null

if [ ! -x .venv/bin/python ] || ! .venv/bin/python -c "import vtk, pyvista, nibabel, pydicom, skimage, pytest, distributed, SimpleITK" 2>/dev/null; then
    echo "== setting up .venv (Python VTK, pyvista, nibabel, scikit-image, pytest, Dask)"
    python3 -m venv .venv
    .venv/bin/pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt
fi
export MEDSURF_PYTHON="$PWD/.venv/bin/python"

# ParaView's pvpython (Debian's python3-paraview, with ParaView itself; about 2 minutes on
# a fresh machine) for the test that opens every remeshed vessel in ParaView
# (tests/remesh_vessels.rs). Only where apt-get can install as root; elsewhere that test
# skips with a note (and fails under CI=true).
if [ -z "${MEDSURF_PVPYTHON:-}" ] && ! command -v pvpython >/dev/null 2>&1 \
    && command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    echo "== installing ParaView's pvpython (Debian's python3-paraview)"
    apt_log=$(mktemp)
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
        --no-install-recommends python3-paraview; } >"$apt_log" 2>&1 \
        || { echo "== WARNING: python3-paraview not installed:"; tail -5 "$apt_log"; }
    rm -f "$apt_log"
fi

if ! cargo clippy --version >/dev/null 2>&1; then rustup component add clippy rustfmt; fi

echo "== cargo fmt --check"
cargo fmt --all -- --check
cargo fmt --manifest-path python/Cargo.toml -- --check
# `step LOG CMD…` runs CMD with its output in LOG, after checking /dev/null.
step() {
    local log=$1
    shift
    null_device
    "$@" 2>&1 | tee "$log"
}

echo "== cargo test"
mkdir -p target
status=0
step target/test-output.log cargo test --quiet "$@" || status=$?
# One closing line over every test binary (doc tests included), so the total is plain.
awk '/^test result:/ { for (i = 1; i <= NF; i++) { if ($(i+1) ~ /^passed/) p += $i; if ($(i+1) ~ /^failed/) f += $i; if ($(i+1) ~ /^ignored/) s += $i } }
     END { printf "tests: %d passed, %d failed, %d skipped\n", p, f, s }' target/test-output.log
if [ "$status" -ne 0 ]; then exit "$status"; fi
# The Python package (python/, PyO3 + maturin), built and installed as a user would, then
# its tests against the CLI binary `cargo test` just built.
echo "== pip install . (the Python package) and pytest"
step target/pip-output.log .venv/bin/pip install --quiet --disable-pip-version-check .
MEDSURF_BIN="${CARGO_TARGET_DIR:-$PWD/target}/debug/medsurf" \
    step target/pytest-output.log .venv/bin/python -m pytest -q -p no:cacheprovider tests/python
echo "== cargo clippy"
step target/clippy-output.log cargo clippy --all-targets --quiet -- -D warnings
step target/clippy-python-output.log cargo clippy --manifest-path python/Cargo.toml --quiet -- -D warnings
# The library without the CLI's crates (clap, indicatif, ctrlc): the `cli` feature is
# the only place they may be used.
echo "== cargo build --no-default-features --lib"
step target/lib-build-output.log cargo build --no-default-features --lib --quiet
