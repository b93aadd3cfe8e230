"""The Python package against the CLI: same surfaces bit for bit, same report numbers,
frames, errors, pyvista meshes, GIL and Ctrl-C (issue 21)."""
import os
import signal
import threading
import time

import nibabel as nib
import numpy as np
import pytest
import pyvista as pv

import medsurf

from conftest import read_json

FLIP = np.diag([-1.0, -1.0, 1.0])

# Report fields that name files or time stages: the only ones allowed to differ.
SKIP_SURFACE_KEYS = {"file"}


def ball(shape, centre_ijk, radius_vox):
    i, j, k = np.indices(shape, dtype=np.float64)
    c = centre_ijk
    r2 = (i - c[0]) ** 2 + ((j - c[1]) * 1.1) ** 2 + ((k - c[2]) * 0.9) ** 2
    return (r2 <= radius_vox**2).astype(np.uint8)


def cli_surfaces(cli, tmp_path, nifti, space, *extra):
    out = tmp_path / f"cli-{space}.vtp"
    rep = tmp_path / f"cli-{space}.json"
    cli("run", nifti, "-o", out, "--report", rep, "--space", space, *extra)
    mesh = pv.read(out)
    return mesh, read_json(rep)


def ours_as_one(surfaces):
    """All surfaces in one points/faces pair, in label order, as the .vtp writer
    concatenates them."""
    pts, faces, base = [], [], 0
    for s in surfaces:
        pts.append(s.points)
        faces.append(s.faces + base)
        base += s.n_points
    return np.concatenate(pts), np.concatenate(faces)


def assert_same_as_cli(surfaces, mesh, report):
    pts, faces = ours_as_one(surfaces)
    assert pts.dtype == np.float32 and faces.dtype == np.int32
    assert pts.shape == mesh.points.shape
    # Bit for bit: the same float32 coordinates and the same triangles in the same order.
    assert np.array_equal(pts, np.asarray(mesh.points, dtype=np.float32))
    assert np.array_equal(faces, mesh.regular_faces)
    assert len(surfaces) == len(report["surfaces"])
    for s, r in zip(surfaces, report["surfaces"]):
        ours = {k: v for k, v in s.report.items() if k not in SKIP_SURFACE_KEYS}
        theirs = {k: v for k, v in r.items() if k not in SKIP_SURFACE_KEYS}
        assert ours == theirs, f"label {s.label}: report numbers differ"


def test_numpy_sphere_equals_cli(cli, tmp_path):
    # Spacing and origin exactly representable in float32, so the NIfTI file holds the
    # same affine as the array's.
    affine = np.array(
        [[0.75, 0, 0, -12.5], [0, 0.875, 0, 30.25], [0, 0, 1.25, -7.0], [0, 0, 0, 1]]
    )
    vol = ball((40, 36, 30), (19.5, 17.0, 14.2), 11.0)
    path = tmp_path / "sphere.nii.gz"
    nib.save(nib.Nifti1Image(vol, affine), path)
    surfaces = medsurf.extract(vol, affine)
    assert [s.space for s in surfaces] == ["ras"]
    mesh, report = cli_surfaces(cli, tmp_path, path, "ras")
    assert_same_as_cli(surfaces, mesh, report)
    assert report["config"] == medsurf.options(space="ras")


def test_nibabel_oblique_phantom_equals_cli(cli, tmp_path):
    path = tmp_path / "oblique.nii.gz"
    cli("phantom", "sphere-oblique", "-o", path)
    img = nib.load(path)
    assert not np.allclose(img.affine[:3, :3], np.diag(np.diag(img.affine[:3, :3])))
    surfaces = medsurf.extract(img)
    mesh, report = cli_surfaces(cli, tmp_path, path, "ras")
    assert_same_as_cli(surfaces, mesh, report)


def test_multilabel_with_options_equals_cli(cli, tmp_path):
    path = tmp_path / "three.nii.gz"
    cli("phantom", "three-labels", "-o", path)
    img = nib.load(path)
    surfaces = medsurf.extract(img, smooth="taubin", iterations=12, decimate=0.5)
    assert [s.label for s in surfaces] == [1, 2, 3]
    mesh, report = cli_surfaces(
        cli, tmp_path, path, "ras", "--smooth", "taubin", "--iterations", "12", "--decimate", "0.5"
    )
    assert_same_as_cli(surfaces, mesh, report)


def test_itk_style_geometry_equals_cli(cli, tmp_path):
    # An ITK image's geometry (LPS): index axis i along +y, j along +x, k along -z.
    spacing = [0.75, 1.25, 2.0]
    origin = [10.5, -20.25, 5.0]
    direction = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    vol = ball((36, 30, 20), (18.0, 14.5, 9.5), 9.0)
    lps = np.eye(4)
    lps[:3, :3] = direction @ np.diag(spacing)
    lps[:3, 3] = origin
    ras = np.diag([-1.0, -1.0, 1.0, 1.0]) @ lps
    path = tmp_path / "itk.nii.gz"
    nib.save(nib.Nifti1Image(vol, ras), path)
    surfaces = medsurf.extract(vol, spacing=spacing, origin=origin, direction=direction)
    assert surfaces[0].space == "lps"
    mesh, report = cli_surfaces(cli, tmp_path, path, "lps")
    assert_same_as_cli(surfaces, mesh, report)


def test_simpleitk_image_equals_cli(cli, tmp_path):
    import SimpleITK as sitk

    spacing = [0.75, 1.25, 2.0]
    origin = [10.5, -20.25, 5.0]
    direction = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    vol = ball((36, 30, 20), (17.0, 14.5, 9.5), 9.0)
    img = sitk.GetImageFromArray(np.ascontiguousarray(vol.T))  # SimpleITK's arrays are (k, j, i)
    img.SetSpacing(spacing)
    img.SetOrigin(origin)
    img.SetDirection(direction.ravel().tolist())
    assert img.GetSize() == vol.shape
    lps = np.eye(4)
    lps[:3, :3] = direction @ np.diag(spacing)
    lps[:3, 3] = origin
    path = tmp_path / "sitk.nii.gz"
    nib.save(nib.Nifti1Image(vol, np.diag([-1.0, -1.0, 1.0, 1.0]) @ lps), path)
    surfaces = medsurf.extract(img)
    assert surfaces[0].space == "lps"
    mesh, report = cli_surfaces(cli, tmp_path, path, "lps")
    assert_same_as_cli(surfaces, mesh, report)
    with pytest.raises(medsurf.OptionError):
        medsurf.extract(img, np.eye(4))


def test_frames_by_centroid(cli, tmp_path):
    # A ball whose centre is at RAS (20, -30, 15) mm.
    vol = ball((30, 30, 30), (14.5, 14.5, 14.5), 8.0)
    c_ras = np.array([20.0, -30.0, 15.0])
    affine = np.eye(4)
    affine[:3, 3] = c_ras - 14.5
    ras = medsurf.extract(vol, affine)[0]
    assert np.allclose(ras.points.mean(axis=0), c_ras, atol=0.05)
    # The same geometry given the ITK way (LPS): points in LPS, the centre with x, y negated.
    lps = medsurf.extract(
        vol, spacing=[1, 1, 1], origin=FLIP @ (c_ras - 14.5), direction=FLIP
    )[0]
    assert lps.space == "lps"
    assert np.allclose(lps.points.mean(axis=0), FLIP @ c_ras, atol=0.05)
    assert np.array_equal(lps.points, ras.points * np.array([-1, -1, 1], dtype=np.float32))
    # Asking for the other frame on output.
    as_lps = medsurf.extract(vol, affine, space="lps")[0]
    assert np.allclose(as_lps.points.mean(axis=0), c_ras, atol=0.05), "space names the input's frame too"
    # The CLI's LPS file of the NIfTI puts the centre at LPS.
    path = tmp_path / "c.nii.gz"
    nib.save(nib.Nifti1Image(vol, affine), path)
    mesh, _ = cli_surfaces(cli, tmp_path, path, "lps")
    assert np.allclose(np.asarray(mesh.points).mean(axis=0), FLIP @ c_ras, atol=0.05)
    assert mesh.field_data["SPACE"][0] == "LPS"


def test_run_returns_the_cli_report(cli, tmp_path):
    path = tmp_path / "two.nii.gz"
    cli("phantom", "two-spheres", "-o", path)
    rp = tmp_path / "py.json"
    got = medsurf.run(path, tmp_path / "py.vtm", report_path=rp, keep="largest", decimate=0.5)
    assert got == read_json(rp), "the dict is the report file"
    cli("run", path, "-o", tmp_path / "cli.vtm", "--report", tmp_path / "cli.json", "--keep", "largest", "--decimate", "0.5")
    want = read_json(tmp_path / "cli.json")
    for r in (got, want):
        del r["timings_s"], r["output"]
        for s in r["surfaces"]:
            s["file"] = os.path.basename(s["file"] or "")
    assert got == want


def test_read_and_phantom_round_trip(cli, tmp_path):
    path = tmp_path / "torus.nii.gz"
    cli("phantom", "torus", "-o", path)
    arr, affine, info = medsurf.read(path)
    img = nib.load(path)
    assert arr.shape == img.shape and arr.dtype == np.uint16
    assert np.array_equal(arr, np.asanyarray(img.dataobj))
    assert np.allclose(affine, img.affine, atol=1e-6)
    assert info["space"] == "ras" and info["slice_positions_mm"] is None
    arr2, affine2, info2 = medsurf.phantom("torus")
    assert np.array_equal(arr2, arr) and np.allclose(affine2, affine, atol=1e-5)
    _, lps, _ = medsurf.read(path, space="lps")
    assert np.allclose(lps, np.diag([-1.0, -1.0, 1.0, 1.0]) @ affine)


@pytest.mark.parametrize(
    "call, exc, words",
    [
        (lambda v, a: medsurf.extract(v.astype(np.complex64), a), medsurf.InputError, ["dtype complex64"]),
        (lambda v, a: medsurf.extract(v.astype(np.float16), a), medsurf.InputError, ["dtype float16"]),
        (lambda v, a: medsurf.extract(v[:, :, 0], a), medsurf.InputError, ["shape (20, 20)", "3-D"]),
        (lambda v, a: medsurf.extract(v[:, :, :, None, None][..., [0, 0]], a), medsurf.InputError, ["3-D"]),
        (lambda v, a: medsurf.extract(v, np.diag([1.0, 0.0, 1.0, 1.0])), medsurf.InputError, ["affine", "singular"]),
        (lambda v, a: medsurf.extract(v, np.full((4, 4), np.nan)), medsurf.InputError, ["affine", "finite"]),
        (lambda v, a: medsurf.extract(v, np.eye(3)), medsurf.InputError, ["affine", "(4, 4)"]),
        (lambda v, a: medsurf.extract(v, spacing=[1.0, float("nan"), 1.0]), medsurf.InputError, ["spacing", "NaN"]),
        (lambda v, a: medsurf.extract(v, spacing=[1.0, 0.0, 1.0]), medsurf.InputError, ["spacing", "0"]),
        (lambda v, a: medsurf.extract(v, direction=np.eye(3) * 2), medsurf.InputError, ["direction", "unit"]),
        (lambda v, a: medsurf.extract(v, a, smoothing="sinc"), medsurf.OptionError, ["unknown option `smoothing`"]),
        (lambda v, a: medsurf.extract(v, a, pass_band=3.0), medsurf.OptionError, ["--pass-band 3", "pass_band"]),
        (lambda v, a: medsurf.extract(v, a, smooth="bilateral"), medsurf.OptionError, ["smooth", "bilateral"]),
        (lambda v, a: medsurf.extract(v, a, preset="nope"), medsurf.OptionError, ["nope", "unknown preset"]),
        (lambda v, a: medsurf.extract(v, a, spacing=[1, 1, 1]), medsurf.OptionError, ["affine", "not both"]),
        (lambda v, a: medsurf.extract(v, a, space="mni"), medsurf.OptionError, ["space", "mni"]),
        (lambda v, a: medsurf.extract(np.zeros((4, 4, 4), np.uint8), a), medsurf.InputError, []),
        (lambda v, a: medsurf.extract(v, a, labels=[7]), medsurf.OptionError, ["label 7 is not present"]),
        (lambda v, a: medsurf.read("/nonexistent/x.nii.gz"), FileNotFoundError, ["/nonexistent/x.nii.gz"]),
    ],
)
def test_bad_input_raises_documented_exception(call, exc, words):
    vol = ball((20, 20, 20), (9.5, 9.5, 9.5), 6.0)
    with pytest.raises(exc) as e:
        call(vol, np.eye(4))
    for w in words:
        assert w in str(e.value), f"{w!r} not in {e.value}"


def test_errors_carry_the_library_message(cli, tmp_path):
    # The same bad option through a batch manifest's overrides and through Python: the
    # library's message, word for word.
    with pytest.raises(medsurf.OptionError) as e:
        medsurf.options(pass_band=3.0)
    p = cli("run", "phantom:sphere", "-o", tmp_path / "x.vtp", "--pass-band", "3", check=False)
    assert p.returncode == 2
    assert str(e.value) in p.stderr
    bad = tmp_path / "bad.nii"
    bad.write_bytes(b"not a nifti file at all" * 20)
    with pytest.raises(medsurf.InputError) as e:
        medsurf.run(bad, tmp_path / "y.vtp")
    p = cli("run", bad, "-o", tmp_path / "y.vtp", check=False)
    assert p.returncode == 2 and str(e.value) in p.stderr
    assert "sizeof_hdr" in str(e.value)


def test_to_pyvista_matches_ours(tmp_path):
    arr, affine, info = medsurf.phantom("three-labels")
    surfaces = medsurf.extract(arr, affine, names=info["labels"])
    assert [s.name for s in surfaces] == [info["labels"][s.label] for s in surfaces]
    for s in surfaces:
        m = s.to_pyvista()
        assert m.n_points == s.n_points and m.n_cells == s.n_faces
        assert m.is_all_triangles
        assert abs(m.volume - s.report["volume_mm3"]) <= 1e-6 * s.report["volume_mm3"]
        assert set(np.unique(m.cell_data["label"])) == {s.label}
        assert m.field_data["SPACE"][0] == "RAS"
    mb = medsurf.to_multiblock(surfaces)
    assert mb.n_blocks == 3 and list(mb.keys()) == [s.name for s in surfaces]
    # Written and read back by VTK: the same mesh.
    f = tmp_path / "s.vtp"
    surfaces[0].to_pyvista().save(f)
    back = pv.read(f)
    assert np.array_equal(np.asarray(back.points), surfaces[0].points)


def test_remeshed_surface_is_polygons():
    arr, affine, _ = medsurf.phantom("vessel-y")
    s = medsurf.extract(arr, affine, preset="vessels", remesh="tubes", measure_truth=False)[0]
    assert s.faces is None, "a quad-dominant surface has no (M, 3) faces"
    sizes = np.diff(np.concatenate([[0], s.offsets]))
    assert (sizes == 4).mean() > 0.9
    m = s.to_pyvista()
    assert m.n_cells == s.n_faces and m.n_points == s.n_points


def test_gil_released_and_ctrl_c_interrupts(tmp_path):
    # A run of several seconds (its measurement against the analytic truth is slow).
    ticks = []
    stop = threading.Event()

    def count():
        while not stop.is_set():
            ticks.append(time.monotonic())
            time.sleep(0.005)

    t = threading.Thread(target=count)
    t.start()
    t0 = time.monotonic()
    medsurf.run("phantom:vessel-tree", tmp_path / "a.vtp")
    t1 = time.monotonic()
    stop.set()
    t.join()
    inside = [x for x in ticks if t0 + 0.1 < x < t1 - 0.1]
    # With the GIL held the counting thread could not run during the call at all.
    assert len(inside) >= 10, (len(inside), t1 - t0)

    # Ctrl-C half a second in: KeyboardInterrupt long before the run would end, and the
    # output is absent or whole, never partial.
    out = tmp_path / "b.vtp"
    # Python's own Ctrl-C handler, as an interactive session has it: a process started in
    # the background (CI runners, `nohup … &`) inherits SIGINT ignored, and Python then
    # leaves it ignored, so the signal below would never reach the interpreter.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(0.5, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    s0 = time.monotonic()
    try:
        with pytest.raises(KeyboardInterrupt):
            medsurf.run("phantom:vessel-tree", out)
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    waited = time.monotonic() - s0
    assert waited < 0.5 + 0.5 * (t1 - t0), (waited, t1 - t0)
    time.sleep(t1 - t0)
    if out.exists():
        assert pv.read(out).n_cells > 0
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]
    # The next call runs normally.
    assert medsurf.run("phantom:sphere", None)["surfaces"][0]["closed"]
