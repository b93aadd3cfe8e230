"""medsurf: medical segmentations to accurate, verified surface models.

The Rust library ``medsurf`` in-process: numpy arrays, nibabel images and ITK /
SimpleITK images in; surfaces as numpy arrays (and pyvista meshes) out; whole sets
locally or on a Dask cluster. See docs/python.md for the contract.

Frames. The library works in LPS millimetres (DICOM / ITK). The geometry you pass is
read in ``space``: ``"ras"`` (NIfTI / nibabel, the default with an affine or a nibabel
image) or ``"lps"`` (ITK / SimpleITK, the default with spacing / origin / direction or an
ITK image); the surfaces come back in the same frame, the one their ``space`` attribute
and pyvista's ``SPACE`` field name (as the .vtp writer records it for 3D Slicer).

Options have the names of the presets' keys (docs/cli.md), which are the CLI's flags with
``_`` for ``-`` (``pass_band=0.01`` is ``--pass-band 0.01``; ``max_error=0.1`` is
``--max-error 0.1``); they override the preset by the CLI's rules.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Sequence, Union

import numpy as np

from . import _medsurf
from ._medsurf import InputError, OptionError, __version__

__all__ = [
    "InputError",
    "OptionError",
    "Surface",
    "DEFAULT_PRESET",
    "PRESETS",
    "batch",
    "extract",
    "options",
    "phantom",
    "phantoms",
    "read",
    "run",
    "to_multiblock",
    "__version__",
]

PRESETS: tuple = tuple(_medsurf.presets()[0])
"""The built-in presets, as ``medsurf run --preset`` knows them."""

DEFAULT_PRESET: str = _medsurf.presets()[1]
"""The preset a run uses when none is given (``surgical-planning``)."""

# numpy (kind, itemsize) -> the NIfTI datatype name the library converts from.
_DTYPES = {
    ("b", 1): "uint8",
    ("u", 1): "uint8",
    ("i", 1): "int8",
    ("u", 2): "uint16",
    ("i", 2): "int16",
    ("u", 4): "uint32",
    ("i", 4): "int32",
    ("u", 8): "uint64",
    ("i", 8): "int64",
    ("f", 4): "float32",
    ("f", 8): "float64",
}

PathLike = Union[str, "os.PathLike[str]"]


def _option_value(key: str, value: Any) -> Any:
    """An option as the library's JSON form takes it (the preset syntax)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if key in ("connectivity", "keep") and isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    if key == "distance_aware" and isinstance(value, bool):
        # As the flag: `--distance-aware` alone is a 1 mm margin.
        return 1.0 if value else None
    if key == "threshold" and value is not None and not isinstance(value, Mapping):
        if isinstance(value, (int, float)):
            return {"lo": float(value), "hi": None}
        if isinstance(value, str):
            lo, _, hi = value.partition(":")
            try:
                return {"lo": float(lo), "hi": float(hi) if hi else None}
            except ValueError:
                raise OptionError(
                    f"threshold = {value!r}: expected LO or LO:HI with numbers, e.g. '226:3071'"
                ) from None
        lo, hi = value
        return {"lo": float(lo), "hi": None if hi is None else float(hi)}
    if key == "labels" and value is not None and not isinstance(value, str):
        return [int(v) for v in value]
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, float) and not math.isfinite(value):
        raise OptionError(f"option `{key}` = {value}: expected a finite number")
    return value


def _overrides(options: Mapping[str, Any]) -> str:
    try:
        return json.dumps({k: _option_value(k, v) for k, v in options.items()}, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise OptionError(f"options: {e}") from None


def options(preset: str = DEFAULT_PRESET, **options: Any) -> dict:
    """The effective options of a run (a report's ``config``): ``preset`` with ``options``
    over it, checked. Raises :class:`OptionError` for an unknown option or a bad value."""
    return json.loads(_medsurf.options(os.fspath(preset), _overrides(options)))


def phantoms() -> list:
    """The built-in phantoms: ``[(name, description)]``."""
    return [tuple(p) for p in _medsurf.phantoms()]


class Surface:
    """One label's surface.

    ``points``: float32 (N, 3), mm, in ``space``. ``faces``: int32 (M, 3) triangles,
    counter-clockwise seen from outside (``None`` for a remeshed quad-dominant surface;
    ``offsets`` / ``connectivity`` hold every polygon in VTK's layout either way).
    ``report``: the report's entry for this surface (volume, area, topology, what each
    stage measured). ``point_data`` / ``cell_data``: named arrays, as written to VTK.
    """

    __slots__ = (
        "label",
        "name",
        "points",
        "faces",
        "offsets",
        "connectivity",
        "point_data",
        "cell_data",
        "report",
        "space",
    )

    def __init__(self, d: dict, report: dict, space: str):
        self.label: int = d["label"]
        self.name: str = d["name"]
        self.points: np.ndarray = d["points"]
        self.faces: Optional[np.ndarray] = d["faces"]
        self.offsets: np.ndarray = d["offsets"]
        self.connectivity: np.ndarray = d["connectivity"]
        self.point_data: dict = d["point_data"]
        self.cell_data: dict = d["cell_data"]
        self.report: dict = report
        self.space: str = space

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.offsets.shape[0])

    def __repr__(self) -> str:
        kind = "triangles" if self.faces is not None else "polygons"
        return (
            f"Surface(label={self.label}, name={self.name!r}, {self.n_points} points, "
            f"{self.n_faces} {kind}, space={self.space!r})"
        )

    def to_pyvista(self):
        """A ``pyvista.PolyData`` of this surface: the same points and polygons, the
        ``label`` cell array and the frame as a ``SPACE`` field-data string, as the .vtp
        writer gives them. pyvista is imported here, not with medsurf."""
        import pyvista as pv
        from vtkmodules.util.numpy_support import numpy_to_vtkIdTypeArray
        from vtkmodules.vtkCommonDataModel import vtkCellArray

        mesh = pv.PolyData()
        mesh.points = self.points
        cells = vtkCellArray()
        offsets = np.concatenate([[0], self.offsets]).astype(np.int64)
        cells.SetData(
            numpy_to_vtkIdTypeArray(offsets, deep=True),
            numpy_to_vtkIdTypeArray(self.connectivity.astype(np.int64), deep=True),
        )
        mesh.SetPolys(cells)
        for name, a in self.point_data.items():
            mesh.point_data[name] = a
        for name, a in self.cell_data.items():
            mesh.cell_data[name] = a
        if "label" not in self.cell_data:
            mesh.cell_data["label"] = np.full(self.n_faces, self.label, dtype=np.int32)
        mesh.field_data["SPACE"] = [self.space.upper()]
        return mesh


def to_multiblock(surfaces: Iterable[Surface]):
    """A ``pyvista.MultiBlock`` with one block per surface, named after the label (as the
    .vtm writer names its blocks)."""
    import pyvista as pv

    mb = pv.MultiBlock()
    for s in surfaces:
        mb.append(s.to_pyvista(), s.name)
    return mb


def _volume_and_geometry(volume, affine, spacing, origin, direction):
    """The array and the geometry of ``volume`` (numpy array, nibabel image, ITK or
    SimpleITK image), with the frame its geometry is in by that library's convention."""
    itk_style = spacing is not None or origin is not None or direction is not None
    if hasattr(volume, "affine") and hasattr(volume, "dataobj"):  # nibabel
        if affine is not None or itk_style:
            raise OptionError("a nibabel image carries its affine: give no affine, spacing, origin or direction")
        return np.asanyarray(volume.dataobj), np.asarray(volume.affine, dtype=np.float64), None, None, None, "ras"
    if hasattr(volume, "GetSpacing") and hasattr(volume, "GetDirection"):  # ITK, SimpleITK
        if affine is not None or itk_style:
            raise OptionError("an ITK image carries its geometry: give no affine, spacing, origin or direction")
        module = type(volume).__module__
        if module.startswith("SimpleITK"):
            import SimpleITK as sitk

            if volume.GetNumberOfComponentsPerPixel() != 1:
                raise InputError(
                    f"volume: a SimpleITK image of {volume.GetNumberOfComponentsPerPixel()} components per "
                    "pixel; expected a scalar image"
                )
            array = sitk.GetArrayViewFromImage(volume).T  # (z, y, x) C order -> (i, j, k)
            d = np.asarray(volume.GetDirection(), dtype=np.float64)
        else:
            import itk

            array = itk.array_view_from_image(volume).T
            d = np.asarray(itk.array_from_matrix(volume.GetDirection()), dtype=np.float64)
        dim = len(volume.GetSpacing())
        if dim != 3:
            raise InputError(f"volume: a {dim}-D ITK image; expected 3-D")
        return (
            array,
            None,
            [float(v) for v in volume.GetSpacing()],
            [float(v) for v in volume.GetOrigin()],
            d.reshape(3, 3).tolist(),
            "lps",
        )
    array = np.asanyarray(volume)
    if affine is not None and itk_style:
        raise OptionError("give either affine or spacing/origin/direction, not both")
    frame = "lps" if itk_style else "ras"
    return array, affine, spacing, origin, direction, frame


def _as_3d(array: np.ndarray) -> np.ndarray:
    if not isinstance(array, np.ndarray):
        raise InputError(f"volume: a {type(array).__name__}; expected a numpy array or an image")
    shape = array.shape
    # A 3-D volume stored with trailing axes of length 1 (as NIfTI allows) is that volume.
    while array.ndim > 3 and array.shape[-1] == 1:
        array = array[..., 0]
    if array.ndim != 3:
        raise InputError(f"volume: an array of shape {shape}; expected a 3-D volume (i, j, k)")
    return array


def _matrix(name: str, value, shape) -> Optional[list]:
    if value is None:
        return None
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise InputError(f"{name}: {e}") from None
    if m.shape != shape:
        raise InputError(f"{name}: shape {m.shape}; expected {shape}")
    return m.tolist()


def extract(
    volume,
    affine=None,
    *,
    spacing: Optional[Sequence[float]] = None,
    origin: Optional[Sequence[float]] = None,
    direction=None,
    space: Optional[str] = None,
    labels: Union[None, str, Iterable[int]] = None,
    names: Optional[Mapping[int, str]] = None,
    slice_positions: Optional[Sequence[float]] = None,
    preset: str = DEFAULT_PRESET,
    **options: Any,
) -> list:
    """Surfaces of a segmentation held in memory: one :class:`Surface` per label.

    ``volume``: a 3-D numpy array indexed ``[i, j, k]`` (k the slice axis; integer, bool
    or float samples: whole numbers 0..65535 are labels, anything else an intensity
    volume that needs ``iso`` or ``threshold``), a nibabel image, or an ITK / SimpleITK
    image. Its geometry: ``affine`` (4 × 4, voxel index to world mm, as nibabel's), or
    ``spacing`` / ``origin`` / ``direction`` (ITK's: ``direction[:, c]`` is index axis c),
    in ``space`` (default ``"ras"`` with an affine, ``"lps"`` with spacing/origin/direction;
    with neither, a 1 mm grid at the origin). ``slice_positions``: the k axis's measured
    offsets in mm when it is not uniform. ``labels``: the labels to extract (default all);
    ``names``: ``{label: name}``. ``preset`` and ``options`` as for ``medsurf run``.

    The array is converted to the library's grid once, by the NIfTI reader's rule, so an
    array and a NIfTI file of the same samples and affine give the same surfaces, bit for
    bit. The GIL is released while the stages run; Ctrl-C interrupts.
    """
    array, affine, spacing, origin, direction, frame = _volume_and_geometry(
        volume, affine, spacing, origin, direction
    )
    frame = frame if space is None else space
    if frame not in ("ras", "lps"):
        raise OptionError(f"space = {frame!r}: expected 'ras' or 'lps'")
    array = _as_3d(array)
    key = (array.dtype.kind, array.dtype.itemsize)
    if key not in _DTYPES:
        raise InputError(
            f"volume: dtype {array.dtype} is not supported; expected bool, (u)int8/16/32/64, "
            "float32 or float64"
        )
    big = array.dtype.byteorder == ">" or (array.dtype.byteorder == "=" and sys.byteorder == "big")
    data = np.asfortranarray(array).reshape(-1, order="F").view(np.uint8)
    if labels is not None:
        options["labels"] = labels
    options["space"] = frame
    details = {
        "kind": "array",
        "dtype": str(array.dtype),
        "frame": frame.upper(),
        "geometry": "affine" if affine is not None else "spacing/origin/direction",
    }
    surfaces, report = _medsurf.extract_array(
        data,
        _DTYPES[key],
        big,
        tuple(int(n) for n in array.shape),
        _matrix("affine", affine, (4, 4)),
        _matrix("spacing", spacing, (3,)),
        _matrix("origin", origin, (3,)),
        _matrix("direction", direction, (3, 3)),
        frame,
        None if slice_positions is None else [float(t) for t in slice_positions],
        None if names is None else {int(k): str(v) for k, v in names.items()},
        os.fspath(preset),
        _overrides(options),
        json.dumps(details),
    )
    report = json.loads(report)
    return [Surface(d, r, frame) for d, r in zip(surfaces, report["surfaces"])]


def run(
    input_path: PathLike,
    output_path: Optional[PathLike] = None,
    *,
    report_path: Optional[PathLike] = None,
    preset: str = DEFAULT_PRESET,
    **options: Any,
) -> dict:
    """``medsurf run INPUT -o OUTPUT [--report REPORT]``: the report as a dict, exactly the
    CLI's JSON. ``input_path``: a NIfTI file, a DICOM file or folder, or ``phantom:NAME``."""
    text = _medsurf.run(
        os.fspath(input_path),
        None if output_path is None else os.fspath(output_path),
        None if report_path is None else os.fspath(report_path),
        os.fspath(preset),
        _overrides(options),
    )
    return json.loads(text)


def read(path: PathLike, *, space: str = "ras", **options: Any):
    """An input as the pipeline loads it: ``(array, affine, info)``.

    ``array`` is indexed ``[i, j, k]`` (uint16 for masks and label maps, float32 for
    intensities); ``affine`` maps voxel index to world mm in ``space``; ``info`` holds the
    loader's details, the grid, ``labels`` ({value: name}) and ``slice_positions_mm``
    (the k offsets when the slices are unevenly spaced; pass them to :func:`extract` as
    ``slice_positions``). DICOM options (``series``, ``volume``, ``allow_tilt``,
    ``allow_gaps``, ``resample_slices``) apply."""
    if space not in ("ras", "lps"):
        raise OptionError(f"space = {space!r}: expected 'ras' or 'lps'")
    flat, dims, affine, slices, labels, details = _medsurf.read(
        os.fspath(path), DEFAULT_PRESET, _overrides(options)
    )
    array = flat.reshape(tuple(dims), order="F")
    affine = np.asarray(affine, dtype=np.float64)
    if space == "ras":
        affine[:2, :] *= -1.0
    info = json.loads(details)
    info["labels"] = {int(v): n for v, n in labels}
    info["slice_positions_mm"] = slices
    info["space"] = space
    return array, affine, info


def phantom(name: str, *, space: str = "ras"):
    """A built-in phantom (or a phantom .toml file) voxelised: ``(array, affine, info)`` as
    :func:`read` gives them. :func:`phantoms` lists the names."""
    return read(f"phantom:{name}", space=space)


# ---------------------------------------------------------------------------------------
# Batch
# ---------------------------------------------------------------------------------------


def _toml_value(v) -> str:
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items() if x is not None) + " }"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(v, allow_nan=False)  # strings, numbers, booleans: the same syntax


def _manifest(cases: Sequence, outdir: Path) -> Path:
    """A TOML manifest for a list of cases (paths, or dicts of ``id``, ``input``, ``names``
    (a label names file), ``preset``, ``options``), written atomically into ``outdir``."""
    lines = []
    for i, c in enumerate(cases):
        if isinstance(c, (str, os.PathLike)):
            c = {"input": os.fspath(c)}
        if not isinstance(c, Mapping) or "input" not in c:
            raise OptionError(f"cases[{i}]: expected a path or a dict with 'input'")
        unknown = set(c) - {"id", "input", "names", "preset", "options"}
        if unknown:
            raise OptionError(
                f"cases[{i}]: unknown key(s) {sorted(unknown)}; expected id, input, names, preset, options"
            )
        inp = os.fspath(c["input"])
        if not inp.startswith("phantom:"):
            inp = os.path.abspath(inp)
        cid = c.get("id") or Path(inp.split(":", 1)[-1]).name.replace(".nii.gz", "").replace(".nii", "")
        lines.append("[[case]]")
        lines.append(f"id = {_toml_value(str(cid))}")
        lines.append(f"input = {_toml_value(inp)}")
        if c.get("names") is not None:
            lines.append(f"labels = {_toml_value(os.path.abspath(os.fspath(c['names'])))}")
        if c.get("preset") is not None:
            p = os.fspath(c["preset"])
            lines.append(f"preset = {_toml_value(os.path.abspath(p) if p.endswith('.toml') else p)}")
        if c.get("options"):
            ov = {k: _option_value(k, v) for k, v in c["options"].items()}
            lines.append(f"overrides = {_toml_value(ov)}")
        lines.append("")
    outdir.mkdir(parents=True, exist_ok=True)
    path = outdir / "cases.toml"
    tmp = outdir / f".cases.toml.tmp-{os.getpid()}"
    tmp.write_text("\n".join(lines))
    os.replace(tmp, path)
    return path


def _batch_task(payload: str, threads: int) -> str:
    """One case on a worker (a Dask task): the summary as JSON."""
    return _medsurf.batch_case(payload, threads)


def batch(
    cases,
    outdir: PathLike,
    *,
    client=None,
    preset: str = DEFAULT_PRESET,
    format: str = "vtm",
    jobs: Optional[int] = None,
    force: bool = False,
    shard: Optional[str] = None,
    max_memory: Optional[str] = None,
    threads_per_case: Optional[int] = None,
    **options: Any,
) -> dict:
    """A whole set, as ``medsurf batch``: ``OUTDIR/ID/ID.FORMAT`` and ``report.json`` per
    case, ``OUTDIR/summary.json`` / ``summary.csv``; returns the summary.

    ``cases``: a set folder or a .csv / .toml manifest (as the CLI takes), or a list of
    input paths or dicts (``id``, ``input``, ``names``, ``preset``, ``options``), written
    as ``OUTDIR/cases.toml``. Without ``client`` the set runs here (``jobs`` cases at once).
    With a ``dask.distributed.Client`` each case is one task on the cluster (the workers
    must see the same files): the same per-case function, resume rule, fingerprint and
    atomic outputs as ``medsurf batch``; a failing case, or a case whose worker died, is
    recorded and the rest go on; a rerun skips what is done. ``shard`` as ``--shard``
    (``"K/N"``, ``"auto"``, ``"auto/N"``)."""
    outdir = Path(outdir)
    if isinstance(cases, (str, os.PathLike)):
        set_path = os.fspath(cases)
    else:
        set_path = os.fspath(_manifest(list(cases), outdir))
    ov = _overrides(options)
    if client is None:
        text = _medsurf.batch_run(
            set_path, os.fspath(outdir), os.fspath(preset), ov, format, jobs, force, shard, max_memory
        )
        return json.loads(text)
    if jobs is not None or max_memory is not None:
        raise OptionError("jobs and max_memory are the local runner's; a Dask cluster sizes itself")
    from distributed import as_completed

    plan = _medsurf.batch_plan(set_path, os.fspath(outdir), os.fspath(preset), ov, format, force, shard)
    tasks = plan.tasks()
    if threads_per_case is None:
        slots = max(1, sum(client.nthreads().values()))
        threads_per_case = max(1, (os.cpu_count() or 1) // slots)
    futures = client.map(
        _batch_task, [p for _, _, p in tasks], threads=threads_per_case, pure=False
    )
    which = {f.key: j for f, (j, _, _) in zip(futures, tasks)}
    results = []
    try:
        for f in as_completed(futures):
            j = which[f.key]
            try:
                results.append((j, f.result()))
            except Exception as e:  # the worker died, or the task could not run
                results.append((j, plan.failed(j, f"{type(e).__name__}: {e}")))
    except KeyboardInterrupt:
        client.cancel(futures)
        json.loads(plan.finish(results, True))
        raise
    return json.loads(plan.finish(results, False))
