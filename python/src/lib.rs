//! `medsurf._medsurf`: the extension module under the Python package `medsurf`
//! (`python/medsurf/__init__.py` is the public API; this module is its engine).
//!
//! Contract:
//! - Every function that runs a stage releases the GIL; the work runs on a thread of its
//!   own while the calling thread waits in slices of [`POLL`], checking the interpreter's
//!   signals between them. Ctrl-C raises `KeyboardInterrupt` at once and asks the run to
//!   stop ([`medsurf::pipeline::Progress::cancelled`]): it stops at the next stage
//!   boundary and writes nothing more (every file it did write is whole: they go through a
//!   temporary name and a rename).
//! - Errors: [`medsurf::error::Error::Usage`] (options) → `OptionError`; missing files →
//!   `FileNotFoundError`, other OS errors → `OSError`; cancellation → `KeyboardInterrupt`;
//!   every other library error (bad input, header, grid, phantom, empty) → `InputError`.
//!   Both are `ValueError`s and carry the library's message unchanged.
//! - Options and reports cross as JSON text (the report is exactly the CLI's `--report`
//!   file); arrays cross as numpy arrays built from the library's vectors without a copy.
//! - Frames: the library works in LPS mm; the caller names the frame of the geometry it
//!   passes (`ras`: x and y negated) and gets points back in the run's `space`.

use glam::{DMat3, DVec3};
use medsurf::batch;
use medsurf::error::Error;
use medsurf::io::{self, Image, Space};
use medsurf::mesh::Attribute;
use medsurf::pipeline::{self, Input, Progress, RunOptions, Timings};
use medsurf::volume::Grid;
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1};
use pyo3::create_exception;
use pyo3::exceptions::{
    PyFileNotFoundError, PyKeyboardInterrupt, PyOSError, PyRuntimeError, PyValueError,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

create_exception!(
    medsurf,
    InputError,
    PyValueError,
    "The input cannot be used: a bad file, header, array, grid or affine (the message names which)."
);
create_exception!(
    medsurf,
    OptionError,
    PyValueError,
    "An option, preset or argument is invalid (the message names it and what was expected)."
);

/// How long the calling thread waits for the worker before it checks for signals.
const POLL: Duration = Duration::from_millis(50);

fn to_py(e: Error) -> PyErr {
    let msg = e.to_string();
    match e {
        Error::Usage(_) => OptionError::new_err(msg),
        Error::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(msg)
        }
        Error::Io { .. } => PyOSError::new_err(msg),
        Error::Interrupted => PyKeyboardInterrupt::new_err(msg),
        _ => InputError::new_err(msg),
    }
}

fn input_err(msg: impl Into<String>) -> PyErr {
    InputError::new_err(msg.into())
}

fn option_err(msg: impl Into<String>) -> PyErr {
    OptionError::new_err(msg.into())
}

/// Tells the pipeline to stop when the flag is set (Ctrl-C on the calling thread).
struct Cancel(Arc<AtomicBool>);

impl Progress for Cancel {
    fn stage_finished(&self, _stage: &str) {}
    fn cancelled(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

fn panic_text(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "panic with a non-text payload".into())
}

/// Runs `work` on a thread of its own with the GIL released, waking every [`POLL`] to
/// let the interpreter handle signals. On `KeyboardInterrupt` (or any exception a signal
/// handler raises) the cancel flag is set, `on_interrupt` runs, and the exception is
/// raised at once when `wait_after_interrupt` is false; when it is true the call waits
/// for `work` to return (a batch whose running cases finish and whose summary lists the
/// cases left) and then raises it.
fn interruptible<T: Send + 'static>(
    py: Python<'_>,
    wait_after_interrupt: bool,
    on_interrupt: impl Fn(),
    work: impl FnOnce(Timings) -> medsurf::error::Result<T> + Send + 'static,
) -> PyResult<T> {
    let flag = Arc::new(AtomicBool::new(false));
    let timings = Timings::with_progress(Arc::new(Cancel(flag.clone())));
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("medsurf-run".into())
        .spawn(move || {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| work(timings)));
            let _ = tx.send(r);
        })
        .map_err(|e| PyRuntimeError::new_err(format!("medsurf: cannot start a thread: {e}")))?;
    let mut pending_signal: Option<PyErr> = None;
    let mut rx = rx;
    loop {
        let (back, got) = py.detach(move || {
            let got = rx.recv_timeout(POLL);
            (rx, got)
        });
        rx = back;
        match got {
            Ok(Ok(r)) => {
                return match pending_signal {
                    Some(e) => Err(e),
                    None => r.map_err(to_py),
                }
            }
            Ok(Err(p)) => {
                return Err(PyRuntimeError::new_err(format!(
                    "medsurf: internal error (panic): {}",
                    panic_text(p.as_ref())
                )))
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                if pending_signal.is_some() {
                    continue;
                }
                if let Err(e) = py.check_signals() {
                    flag.store(true, Ordering::SeqCst);
                    on_interrupt();
                    if !wait_after_interrupt {
                        return Err(e);
                    }
                    pending_signal = Some(e);
                }
            }
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                return Err(PyRuntimeError::new_err(
                    "medsurf: the worker thread ended without a result",
                ))
            }
        }
    }
}

/// The effective options: `preset` (built-in name or .toml path) with `overrides` (a JSON
/// object, [`RunOptions::with_overrides`]), validated.
fn effective_options(preset: &str, overrides: &str) -> PyResult<RunOptions> {
    let map: serde_json::Map<String, serde_json::Value> = serde_json::from_str(overrides)
        .map_err(|e| option_err(format!("options: not a JSON object of options ({e})")))?;
    let opts = pipeline::load_preset(preset)
        .and_then(|p| p.with_overrides(&map))
        .map_err(to_py)?;
    opts.validate().map_err(to_py)?;
    Ok(opts)
}

/// `options(preset, overrides_json)` → the effective options as JSON (what a report's
/// `config` would hold).
#[pyfunction]
fn options(preset: &str, overrides: &str) -> PyResult<String> {
    let opts = effective_options(preset, overrides)?;
    Ok(serde_json::to_string(&opts).expect("options serialise"))
}

/// Built-in presets, in the CLI's order, and the default one.
#[pyfunction]
fn presets() -> (Vec<&'static str>, &'static str) {
    (
        pipeline::PRESETS.iter().map(|(n, _)| *n).collect(),
        pipeline::DEFAULT_PRESET,
    )
}

/// Built-in phantoms: `(name, description)`.
#[pyfunction]
fn phantoms() -> Vec<(String, String)> {
    medsurf::phantom::list()
}

fn space_of(space: &str) -> PyResult<Space> {
    match space {
        "lps" => Ok(Space::Lps),
        "ras" => Ok(Space::Ras),
        _ => Err(option_err(format!(
            "space = {space:?}: expected \"ras\" or \"lps\""
        ))),
    }
}

/// Negates x and y (RAS ↔ LPS) of a point or of every column of a matrix.
fn flip_xy() -> DMat3 {
    DMat3::from_diagonal(DVec3::new(-1.0, -1.0, 1.0))
}

/// The grid of an array of `dims` from the geometry the caller gave, in `frame`.
#[allow(clippy::too_many_arguments)]
fn make_grid(
    dims: [usize; 3],
    affine: Option<[[f64; 4]; 4]>,
    spacing: Option<[f64; 3]>,
    origin: Option<[f64; 3]>,
    direction: Option<[[f64; 3]; 3]>,
    frame: Space,
    slice_positions: Option<Vec<f64>>,
) -> PyResult<Grid> {
    let to_lps = |m: DMat3| {
        if frame == Space::Ras {
            flip_xy() * m
        } else {
            m
        }
    };
    let grid = match (affine, spacing, origin, direction) {
        (Some(a), None, None, None) => {
            if let Some((r, row)) = a
                .iter()
                .enumerate()
                .find(|(_, row)| row.iter().any(|v| !v.is_finite()))
            {
                return Err(input_err(format!(
                    "affine: row {r} is {row:?}; expected finite numbers"
                )));
            }
            if a[3] != [0.0, 0.0, 0.0, 1.0] {
                return Err(input_err(format!(
                    "affine: the last row is {:?}; expected [0, 0, 0, 1] (a 4 × 4 affine from \
                     voxel index to world mm)",
                    a[3]
                )));
            }
            let col = |c: usize| DVec3::new(a[0][c], a[1][c], a[2][c]);
            let linear = to_lps(DMat3::from_cols(col(0), col(1), col(2)));
            let t = to_lps(DMat3::IDENTITY) * col(3);
            Grid::from_linear(dims, linear, t).map_err(|e| input_err(format!("affine: {e}")))?
        }
        (None, s, o, d) => {
            let spacing = s.unwrap_or([1.0; 3]);
            let origin = DVec3::from_array(o.unwrap_or([0.0; 3]));
            let d = d.unwrap_or([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
            // Row-major, as numpy and ITK's GetDirection: column c is index axis c.
            let m = DMat3::from_cols(
                DVec3::new(d[0][0], d[1][0], d[2][0]),
                DVec3::new(d[0][1], d[1][1], d[2][1]),
                DVec3::new(d[0][2], d[1][2], d[2][2]),
            );
            for (c, col) in [m.x_axis, m.y_axis, m.z_axis].iter().enumerate() {
                let len = col.length();
                if !(len - 1.0).abs().le(&1e-6) {
                    return Err(input_err(format!(
                        "direction: column {c} is {:?} of length {len}; expected unit direction \
                         cosines (column c is the world direction of index axis c)",
                        col.to_array()
                    )));
                }
            }
            let g = Grid {
                dims,
                spacing,
                origin: to_lps(DMat3::IDENTITY) * origin,
                direction: to_lps(m),
                slice_positions: None,
            };
            g.validate().map_err(|e| input_err(format!("grid: {e}")))?;
            g
        }
        _ => {
            return Err(option_err(
                "give either affine or spacing/origin/direction, not both",
            ))
        }
    };
    match slice_positions {
        Some(t) => grid
            .with_slice_positions(&t)
            .map_err(|e| input_err(format!("slice_positions: {e}"))),
        None => Ok(grid),
    }
}

/// One surface of a run, borrowed from the library's mesh (triangles) or remeshed
/// polygons.
struct SurfaceView<'a> {
    label: u16,
    name: &'a str,
    positions: &'a [glam::Vec3],
    faces: Faces<'a>,
    point_data: &'a [(String, Attribute)],
    cell_data: &'a [(String, Attribute)],
}

/// A surface of the run in the caller's frame, as a dict of numpy arrays.
fn surface_dict<'py>(
    py: Python<'py>,
    v: SurfaceView<'_>,
    space: Space,
) -> PyResult<Bound<'py, PyDict>> {
    let SurfaceView {
        label,
        name,
        positions,
        faces,
        point_data,
        cell_data,
    } = v;
    let d = PyDict::new(py);
    d.set_item("label", label)?;
    d.set_item("name", name)?;
    let n = positions.len();
    let pts: Vec<f32> = positions
        .iter()
        .flat_map(|&p| space.from_lps(p).to_array())
        .collect();
    d.set_item("points", PyArray1::from_vec(py, pts).reshape([n, 3])?)?;
    match faces {
        Faces::Triangles(t) => {
            let m = t.len();
            let f: Vec<i32> = t.iter().flatten().map(|&v| v as i32).collect();
            d.set_item("faces", PyArray1::from_vec(py, f).reshape([m, 3])?)?;
            let off: Vec<i64> = (1..=m as i64).map(|i| 3 * i).collect();
            d.set_item("offsets", PyArray1::from_vec(py, off))?;
            d.set_item(
                "connectivity",
                d.get_item("faces")?.unwrap().call_method0("ravel")?,
            )?;
        }
        Faces::Polygons {
            connectivity,
            offsets,
        } => {
            d.set_item("faces", py.None())?;
            let off: Vec<i64> = offsets.iter().map(|&o| o as i64).collect();
            let con: Vec<i32> = connectivity.iter().map(|&v| v as i32).collect();
            d.set_item("offsets", PyArray1::from_vec(py, off))?;
            d.set_item("connectivity", PyArray1::from_vec(py, con))?;
        }
    }
    d.set_item("point_data", attributes(py, point_data, space)?)?;
    d.set_item("cell_data", attributes(py, cell_data, space)?)?;
    Ok(d)
}

enum Faces<'a> {
    Triangles(&'a [[u32; 3]]),
    Polygons {
        connectivity: &'a [u32],
        offsets: &'a [u32],
    },
}

/// Named arrays; vectors are world vectors, converted to the frame like the points (as
/// the VTK writers do).
fn attributes<'py>(
    py: Python<'py>,
    attrs: &[(String, Attribute)],
    space: Space,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (name, a) in attrs {
        match a {
            Attribute::F32(v) => d.set_item(name, PyArray1::from_vec(py, v.clone()))?,
            Attribute::I32(v) => d.set_item(name, PyArray1::from_vec(py, v.clone()))?,
            Attribute::Vec3(v) => {
                let n = v.len();
                let flat: Vec<f32> = v
                    .iter()
                    .flat_map(|&x| space.from_lps(glam::Vec3::from_array(x)).to_array())
                    .collect();
                d.set_item(name, PyArray1::from_vec(py, flat).reshape([n, 3])?)?
            }
        }
    }
    Ok(d)
}

/// `extract_array(volume_bytes, dtype, big_endian, dims, affine, spacing, origin,
/// direction, frame, slice_positions, names, preset, overrides_json, details_json)` →
/// `(surfaces, report_json)`.
///
/// `volume_bytes` is the array's samples in Fortran order as bytes, `dtype` a NIfTI
/// datatype name: the array becomes an image by the NIfTI reader's rule
/// ([`io::nifti::image_from_samples`]), so an array and the file of the same samples and
/// affine give the same surfaces.
#[pyfunction]
#[pyo3(signature = (volume, dtype, big_endian, dims, affine, spacing, origin, direction, frame, slice_positions, names, preset, overrides, details))]
#[allow(clippy::too_many_arguments)]
fn extract_array<'py>(
    py: Python<'py>,
    volume: PyReadonlyArray1<'py, u8>,
    dtype: &str,
    big_endian: bool,
    dims: [usize; 3],
    affine: Option<[[f64; 4]; 4]>,
    spacing: Option<[f64; 3]>,
    origin: Option<[f64; 3]>,
    direction: Option<[[f64; 3]; 3]>,
    frame: &str,
    slice_positions: Option<Vec<f64>>,
    names: Option<BTreeMap<u16, String>>,
    preset: &str,
    overrides: &str,
    details: &str,
) -> PyResult<(Bound<'py, PyList>, String)> {
    let frame = space_of(frame)?;
    let opts = effective_options(preset, overrides)?;
    let grid = make_grid(
        dims,
        affine,
        spacing,
        origin,
        direction,
        frame,
        slice_positions,
    )?;
    let raw = volume
        .as_slice()
        .map_err(|e| input_err(format!("volume: {e}")))?;
    let t = Instant::now();
    let image = py
        .detach(|| io::nifti::image_from_samples("volume", raw, dtype, big_endian, grid))
        .map_err(|e| input_err(e.to_string()))?;
    let mut image = image;
    if let (Some(names), Image::Labels(lm)) = (&names, &mut image) {
        lm.set_names(names);
    }
    let details: serde_json::Value = serde_json::from_str(details)
        .map_err(|e| PyRuntimeError::new_err(format!("details: {e}")))?;
    let input = Input {
        image,
        source: "<array>".into(),
        phantom: None,
        details,
        masks: None,
    };
    let out = interruptible(
        py,
        false,
        || {},
        move |mut timings| {
            timings.add("load", t);
            pipeline::run_loaded_surfaces(&input, None, None, &opts, timings)
        },
    )?;
    let space = out.report.config.space;
    let list = PyList::empty(py);
    match &out.remeshed {
        None => {
            for s in &out.surfaces {
                let v = SurfaceView {
                    label: s.label,
                    name: &s.name,
                    positions: &s.mesh.positions,
                    faces: Faces::Triangles(&s.mesh.triangles),
                    point_data: &s.mesh.point_data,
                    cell_data: &s.mesh.cell_data,
                };
                list.append(surface_dict(py, v, space)?)?;
            }
        }
        Some(r) => {
            for (s, (pm, _)) in out.surfaces.iter().zip(r) {
                let v = SurfaceView {
                    label: s.label,
                    name: &s.name,
                    positions: &pm.positions,
                    faces: Faces::Polygons {
                        connectivity: &pm.connectivity,
                        offsets: &pm.offsets,
                    },
                    point_data: &[],
                    cell_data: &pm.cell_data,
                };
                list.append(surface_dict(py, v, space)?)?;
            }
        }
    }
    let report = serde_json::to_string(&out.report).expect("report serialises");
    Ok((list, report))
}

/// `run(input, output, report_path, preset, overrides_json)` → the report as JSON: what
/// `medsurf run INPUT -o OUTPUT --report REPORT` writes.
#[pyfunction]
#[pyo3(signature = (input, output, report_path, preset, overrides))]
fn run(
    py: Python<'_>,
    input: String,
    output: Option<String>,
    report_path: Option<String>,
    preset: &str,
    overrides: &str,
) -> PyResult<String> {
    let opts = effective_options(preset, overrides)?;
    let report = interruptible(
        py,
        false,
        || {},
        move |timings| {
            pipeline::run_with(
                &input,
                output.as_deref().map(Path::new),
                report_path.as_deref().map(Path::new),
                &opts,
                timings,
            )
        },
    )?;
    Ok(serde_json::to_string(&report).expect("report serialises"))
}

/// `read(source, preset, overrides_json)` → `(samples, dims, affine_lps, slice_positions,
/// labels, details_json)`: an input as the pipeline loads it (NIfTI, DICOM, `phantom:NAME`).
/// `samples` is a flat numpy array (uint16 for labels, float32 otherwise) in Fortran
/// order; `affine_lps` maps voxel index to LPS mm (the mean step on a rectilinear axis,
/// whose offsets are then `slice_positions`); `labels` is `[(value, name)]`.
#[pyfunction]
#[allow(clippy::type_complexity)]
fn read<'py>(
    py: Python<'py>,
    source: String,
    preset: &str,
    overrides: &str,
) -> PyResult<(
    Bound<'py, PyAny>,
    [usize; 3],
    [[f64; 4]; 4],
    Option<Vec<f64>>,
    Vec<(u16, String)>,
    String,
)> {
    let opts = effective_options(preset, overrides)?;
    let input = interruptible(
        py,
        false,
        || {},
        move |_| pipeline::load_input_with(&source, &opts.dicom_read_options()),
    )?;
    let grid = *input.image.grid();
    let m = grid.index_to_world();
    let affine: [[f64; 4]; 4] = {
        let c = m.to_cols_array_2d();
        let mut r = [[0.0; 4]; 4];
        for (i, row) in r.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = c[j][i];
            }
        }
        r
    };
    let slices = grid.slice_positions.map(|t| t.offsets().to_vec());
    let details = serde_json::to_string(&serde_json::json!({
        "details": input.details,
        "grid": pipeline::grid_json(&grid),
        "segments_overlap": input.masks.is_some(),
    }))
    .expect("details serialise");
    let (samples, labels): (Bound<'py, PyAny>, Vec<(u16, String)>) = match input.image {
        Image::Labels(lm) => {
            let labels = lm
                .label_counts()
                .iter()
                .map(|&(v, _)| (v, lm.name_of(v)))
                .collect();
            let (v, _) = lm.volume.data.into_raw_vec_and_offset();
            (PyArray1::from_vec(py, v).into_any(), labels)
        }
        Image::Scalar(s) => {
            let (v, _) = s.data.into_raw_vec_and_offset();
            (PyArray1::from_vec(py, v).into_any(), Vec::new())
        }
    };
    Ok((samples, grid.dims, affine, slices, labels, details))
}

/// A planned batch ([`batch::plan`]): the client side of `medsurf.batch(..., client=)`.
#[pyclass(module = "medsurf._medsurf")]
struct BatchPlan {
    plan: batch::Plan,
    base: RunOptions,
}

#[pymethods]
impl BatchPlan {
    /// Number of cases of this shard.
    fn __len__(&self) -> usize {
        self.plan.cases.len()
    }

    /// One JSON payload per case to run (for [`batch_case`], on any worker that sees
    /// the same files): `[(j, case_id, payload)]`.
    fn tasks(&self) -> Vec<(usize, String, String)> {
        self.plan
            .pending()
            .into_iter()
            .map(|j| {
                let (index, case) = &self.plan.cases[j];
                let payload = serde_json::json!({
                    "index": index,
                    "case": case,
                    "options": self.base,
                    "format": self.plan.format,
                    "out_dir": self.plan.out_dir,
                });
                (j, case.id.clone(), payload.to_string())
            })
            .collect()
    }

    /// Writes the summary from `results` (`[(j, summary_json)]` of the cases that ran;
    /// `None` for a case that did not) → the summary as JSON.
    fn finish(&self, results: Vec<(usize, Option<String>)>, interrupted: bool) -> PyResult<String> {
        let mut all: Vec<Option<batch::summary::CaseSummary>> = vec![None; self.plan.cases.len()];
        for (j, r) in results {
            if j >= all.len() {
                return Err(PyValueError::new_err(format!(
                    "case {j} is not in the plan"
                )));
            }
            if let Some(text) = r {
                all[j] = Some(serde_json::from_str(&text).map_err(|e| {
                    PyValueError::new_err(format!("case {j}: not a case summary ({e})"))
                })?);
            }
        }
        let r = batch::finish(&self.plan, all, interrupted).map_err(to_py)?;
        Ok(serde_json::to_string(&r.summary).expect("summary serialises"))
    }

    /// Marks case `j` failed with `error` (its worker died): the summary it would have
    /// returned, as JSON.
    fn failed(&self, j: usize, error: String) -> PyResult<String> {
        let (index, case) = self
            .plan
            .cases
            .get(j)
            .ok_or_else(|| PyValueError::new_err(format!("case {j} is not in the plan")))?;
        let s = batch::summary::CaseSummary {
            index: *index,
            id: case.id.clone(),
            input: case.input.clone(),
            status: batch::summary::Status::Failed,
            error: Some(error),
            seconds: None,
            timings_s: Default::default(),
            report: None,
            surfaces: Vec::new(),
        };
        Ok(serde_json::to_string(&s).expect("summary serialises"))
    }
}

fn batch_options(
    preset: &str,
    overrides: &str,
    format: &str,
    jobs: Option<usize>,
    force: bool,
    shard: Option<&str>,
    max_memory: Option<&str>,
) -> PyResult<batch::BatchOptions> {
    let run = effective_options(preset, overrides)?;
    let shard = shard
        .map(|s| batch::Shard::parse_with_env(s, |v| std::env::var(v).ok()))
        .transpose()
        .map_err(option_err)?;
    let max_memory = max_memory
        .map(batch::memory::parse_size)
        .transpose()
        .map_err(option_err)?;
    Ok(batch::BatchOptions {
        run,
        format: format.to_string(),
        jobs,
        force,
        shard,
        max_memory,
    })
}

/// `batch_plan(set, out_dir, preset, overrides_json, format, force, shard)` → a
/// [`BatchPlan`]: the cases, their configurations and those already done.
#[pyfunction]
#[pyo3(signature = (set, out_dir, preset, overrides, format, force, shard))]
#[allow(clippy::too_many_arguments)]
fn batch_plan(
    py: Python<'_>,
    set: String,
    out_dir: String,
    preset: &str,
    overrides: &str,
    format: &str,
    force: bool,
    shard: Option<&str>,
) -> PyResult<BatchPlan> {
    let opts = batch_options(preset, overrides, format, None, force, shard, None)?;
    let base = opts.run.clone();
    let plan = py
        .detach(|| batch::plan(Path::new(&set), Path::new(&out_dir), &opts))
        .map_err(to_py)?;
    Ok(BatchPlan { plan, base })
}

/// `batch_case(payload_json, threads)` → the case's summary as JSON: one case of a
/// planned batch run by [`batch::run_case_in`] (its configuration rebuilt from the
/// payload), on `threads` threads (0: all cores). Never raises for the case's own
/// failure (it is in the summary).
#[pyfunction]
fn batch_case(py: Python<'_>, payload: String, threads: usize) -> PyResult<String> {
    let v: serde_json::Value = serde_json::from_str(&payload)
        .map_err(|e| PyValueError::new_err(format!("batch payload: {e}")))?;
    let case: batch::case::Case = serde_json::from_value(v["case"].clone())
        .map_err(|e| PyValueError::new_err(format!("batch payload: case: {e}")))?;
    let base: RunOptions = serde_json::from_value(v["options"].clone())
        .map_err(|e| PyValueError::new_err(format!("batch payload: options: {e}")))?;
    let index = v["index"]
        .as_u64()
        .ok_or_else(|| PyValueError::new_err("batch payload: index"))? as usize;
    let format = v["format"].as_str().unwrap_or("vtm").to_string();
    let out_dir = v["out_dir"]
        .as_str()
        .ok_or_else(|| PyValueError::new_err("batch payload: out_dir"))?
        .to_string();
    let summary = interruptible(
        py,
        true,
        || {},
        move |_| {
            let config =
                batch::runner::case_config(&case, &base, &format).map_err(|e| e.to_string());
            Ok(batch::run_case_in(
                index,
                &case,
                &config,
                Path::new(&out_dir),
                &format,
                threads,
            ))
        },
    )?;
    Ok(serde_json::to_string(&summary).expect("summary serialises"))
}

/// `batch_run(set, out_dir, preset, overrides_json, format, jobs, force, shard,
/// max_memory)` → the summary as JSON: exactly `medsurf batch`. Ctrl-C asks the batch to
/// stop (no new case starts, the running ones finish, the summary lists the cases left),
/// then raises `KeyboardInterrupt`.
#[pyfunction]
#[pyo3(signature = (set, out_dir, preset, overrides, format, jobs, force, shard, max_memory))]
#[allow(clippy::too_many_arguments)]
fn batch_run(
    py: Python<'_>,
    set: String,
    out_dir: String,
    preset: &str,
    overrides: &str,
    format: &str,
    jobs: Option<usize>,
    force: bool,
    shard: Option<&str>,
    max_memory: Option<&str>,
) -> PyResult<String> {
    let opts = batch_options(preset, overrides, format, jobs, force, shard, max_memory)?;
    batch::clear_stop_request();
    let r = interruptible(py, true, batch::request_stop, move |_| {
        batch::run_batch(Path::new(&set), Path::new(&out_dir), &opts)
    })?;
    Ok(serde_json::to_string(&r.summary).expect("summary serialises"))
}

/// The extension module.
#[pymodule]
fn _medsurf(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("InputError", m.py().get_type::<InputError>())?;
    m.add("OptionError", m.py().get_type::<OptionError>())?;
    m.add_class::<BatchPlan>()?;
    for f in [
        wrap_pyfunction!(options, m)?,
        wrap_pyfunction!(presets, m)?,
        wrap_pyfunction!(phantoms, m)?,
        wrap_pyfunction!(extract_array, m)?,
        wrap_pyfunction!(run, m)?,
        wrap_pyfunction!(read, m)?,
        wrap_pyfunction!(batch_plan, m)?,
        wrap_pyfunction!(batch_case, m)?,
        wrap_pyfunction!(batch_run, m)?,
    ] {
        m.add_function(f)?;
    }
    Ok(())
}
