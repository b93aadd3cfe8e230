//! The command-line interface: the only place that parses arguments, prints, handles
//! signals and sets exit codes (0 ok, 1 some cases failed, 2 bad usage or input). Built
//! with the default `cli` feature (clap, indicatif, ctrlc); the library needs none of it.

use crate::error::{Error, Result};
use crate::io::{self, Image, Space};
use crate::metrics;
use crate::phantom;
use crate::pipeline::{self, LabelSelection, Method, RunOptions, Timings};
use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

mod progress;

/// medsurf: medical segmentations to accurate, verified surface models.
#[derive(Debug, Parser)]
#[command(name = "medsurf", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Extract surfaces from a segmentation and write them (VTK, STL) with a report.
    Run(Box<RunArgs>),
    /// Write a built-in phantom as NIfTI, or list the phantoms.
    Phantom(PhantomArgs),
    /// Describe an input: grid, frame, labels, voxel counts.
    Info(InfoArgs),
    /// Compare two surfaces (files, or `phantom:NAME` for the analytic truth).
    Compare(CompareArgs),
    /// Convert a whole set (a folder or a CSV/TOML manifest), one output folder per case;
    /// exit 1 when a case failed.
    Batch(BatchArgs),
}

#[derive(Debug, Args)]
struct BatchArgs {
    /// The set: a folder (each .nii/.nii.gz, each DICOM series folder, each SEG file is a
    /// case) or a manifest (.csv or .toml: id, input, labels, preset, overrides).
    #[arg(required_unless_present = "merge_summaries")]
    set: Option<PathBuf>,
    /// Output folder: OUTDIR/ID/ID.FORMAT + OUTDIR/ID/report.json per case, and
    /// OUTDIR/summary.json + summary.csv.
    #[arg(short, long, required_unless_present = "merge_summaries")]
    output: Option<PathBuf>,
    /// Preset for cases without their own (built-in name or .toml file).
    #[arg(long, default_value = pipeline::DEFAULT_PRESET)]
    preset: String,
    /// Model format.
    #[arg(long, value_parser = ["vtm", "vtp", "vtk", "stl"], default_value = "vtm")]
    format: String,
    /// Cases at once (default: the number of cores), fewer when their estimated memory
    /// does not fit.
    #[arg(long)]
    jobs: Option<usize>,
    /// Memory for the running cases, e.g. 8G (default: 80 % of the available memory).
    #[arg(long)]
    max_memory: Option<String>,
    /// Redo cases that are already done.
    #[arg(long)]
    force: bool,
    /// Process every N-th case starting at K (0-based), e.g. 0/4; writes
    /// summary.shard-K-of-N.json/.csv. `auto` takes K and N from a Slurm job array
    /// (SLURM_ARRAY_TASK_ID, …_COUNT); `auto/N` takes K from a Kubernetes Indexed Job
    /// (JOB_COMPLETION_INDEX) or Slurm, with N shards (docs/batch.md).
    #[arg(long)]
    shard: Option<String>,
    /// Combine the shard summaries in OUTDIR into OUTDIR/summary.json + .csv, and exit.
    #[arg(long, value_name = "OUTDIR", conflicts_with_all = ["set", "output", "shard"])]
    merge_summaries: Option<PathBuf>,
    /// No progress output.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum MethodArg {
    Cuberille,
    Mc,
    Pmc,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum SmoothArg {
    None,
    Laplace,
    Taubin,
    Hc,
    Sinc,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum MultiLabelArg {
    Auto,
    Shared,
    Separate,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum SharedSurfaceArg {
    Hybrid,
    DualCells,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum RemeshArg {
    None,
    Tubes,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum DecimatorArg {
    Qem,
    Schroeder,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum QemDriverArg {
    Heap,
    Passes,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum SpaceArg {
    Lps,
    Ras,
}

#[derive(Debug, Args)]
struct RunArgs {
    /// Input: a .nii / .nii.gz file, a DICOM file (SEG) or folder of slices, or
    /// phantom:NAME (see `medsurf phantom --list`).
    input: String,
    /// DICOM SeriesInstanceUID to use when the folder holds several series.
    #[arg(long)]
    series: Option<String>,
    /// Accept a gantry-tilted DICOM series: build the exact sheared grid (k along the
    /// slice-position step) instead of refusing it.
    #[arg(long)]
    allow_tilt: bool,
    /// DICOM: the volume to read (1-based, as `medsurf info` lists them) of a series whose
    /// images share slice positions (echoes, temporal positions, acquisitions).
    #[arg(long, value_name = "N")]
    volume: Option<usize>,
    /// DICOM: accept gaps in the slice positions (missing slices): keep every slice at its
    /// measured position instead of refusing the series.
    #[arg(long)]
    allow_gaps: bool,
    /// DICOM: resample the slice axis to this uniform step in mm after reading (linear for
    /// intensities, nearest slice for labels); needed by --remesh tubes on unevenly spaced
    /// slices.
    #[arg(long, value_name = "MM")]
    resample_slices: Option<f64>,
    /// Output file: .vtp (XML PolyData), .vtk (legacy 4.2 binary), .stl (binary) or .vtm
    /// (one .vtp block per label in a folder beside it).
    #[arg(short, long)]
    output: PathBuf,
    /// Named stage list (raw, surgical-planning, preview, vessels) or a preset .toml
    /// file; flags override it.
    #[arg(long, default_value = pipeline::DEFAULT_PRESET)]
    preset: String,
    /// Extractor [preset default: mc].
    #[arg(long, value_enum)]
    method: Option<MethodArg>,
    /// Isovalue for intensity input: extract the surface where the samples cross VALUE.
    #[arg(long, allow_hyphen_values = true)]
    iso: Option<f32>,
    /// Make a mask from an intensity volume: LO (≥ LO) or LO:HI (LO ≤ v ≤ HI), e.g. 226:3071.
    #[arg(long, allow_hyphen_values = true)]
    threshold: Option<String>,
    /// Labels to extract: all, or a comma list such as 1,3,7 [preset default: all].
    #[arg(long)]
    labels: Option<String>,
    /// Connected components to keep per label: all, largest, N (the N largest) or
    /// min=MM3 (those of at least MM3 mm³) [preset default: all].
    #[arg(long)]
    keep: Option<String>,
    /// Voxel connectivity of --keep: 6, 18 or 26 [preset default: 6].
    #[arg(long)]
    connectivity: Option<String>,
    /// Several labels: `shared` extracts one separating surface whose interfaces both
    /// touching labels share (no gaps or overlaps, smoothed and decimated once);
    /// `separate` extracts each label on its own; `auto` is shared when the method is mc
    /// and two labels touch [preset default: auto; raw: separate].
    #[arg(long, value_enum)]
    multilabel: Option<MultiLabelArg>,
    /// With shared interfaces and a .vtm output: also write the interface mesh (every
    /// shared face once, cell arrays label_inside / label_outside) as block `interfaces`.
    #[arg(long)]
    interfaces: bool,
    /// Construction of the shared surface: `hybrid` (marching tetrahedra at midpoints,
    /// 3× the faces of marching cubes, flat interfaces planar) or `dual-cells`
    /// (Nielson–Franke dual cells, exact voxel volume, ~15× the faces) [default: hybrid].
    #[arg(long, value_enum)]
    shared_surface: Option<SharedSurfaceArg>,
    /// Base smoother: none, laplace, taubin, hc or sinc [preset default].
    #[arg(long, value_enum)]
    smooth: Option<SmoothArg>,
    /// Smoothing iterations (Chebyshev terms for sinc).
    #[arg(long)]
    iterations: Option<usize>,
    /// Pass band of taubin / sinc.
    #[arg(long)]
    pass_band: Option<f64>,
    /// Restore each label's voxel volume after smoothing.
    #[arg(long, overrides_with = "no_volume_correction")]
    volume_correction: bool,
    /// Do not correct the volume after smoothing.
    #[arg(long)]
    no_volume_correction: bool,
    /// Keep distances to neighbouring labels: smoothing weight 0 within MARGIN mm, and no
    /// vertex ends closer to a neighbour than its neighbourhood was (`--distance-rings`)
    /// nor than MARGIN above the closest approach (default margin 1 mm).
    #[arg(long, num_args = 0..=1, default_missing_value = "1.0", require_equals = true)]
    distance_aware: Option<f64>,
    /// Turn the distance-aware constraint off.
    #[arg(long)]
    no_distance_aware: bool,
    /// Distance-aware: a vertex may come as close to a neighbour as the closest vertex
    /// within N mesh rings of it was (a voxel staircase's steps are a voxel apart); 0 =
    /// only as close as it was itself. The closest approach never shrinks [default: 2]
    #[arg(long, value_name = "N")]
    distance_rings: Option<usize>,
    /// Staircase-aware smoothing along the slice normal (default: on for thick slices).
    #[arg(long, overrides_with = "no_staircase_aware")]
    staircase_aware: bool,
    /// Turn the staircase-aware constraint off.
    #[arg(long)]
    no_staircase_aware: bool,
    /// Voxel-consistency constraint (default on): every vertex stays between the voxel
    /// centres around it, so the surface keeps every centre on the side the mask puts it.
    #[arg(long, overrides_with = "no_voxel_consistency")]
    voxel_consistency: bool,
    /// Turn the voxel-consistency constraint off.
    #[arg(long)]
    no_voxel_consistency: bool,
    /// Shape-bias removal after the windowed sinc filter (default on; off on thick-slice
    /// grids and for the other smoothers): the filter's low-frequency normal displacement
    /// (a thin vessel's shrinkage, a filled crotch) is taken back, concave creases are not
    /// filled.
    #[arg(long, overrides_with = "no_shape_bias")]
    shape_bias: bool,
    /// Turn the shape-bias removal off.
    #[arg(long)]
    no_shape_bias: bool,
    /// Where volume correction moves the surface: `uniform` (one offset everywhere,
    /// default) or `displacement` (where smoothing moved it).
    #[arg(long, value_parser = ["displacement", "uniform"])]
    volume_correction_weights: Option<String>,
    /// Decimate: remove this fraction of the faces (e.g. 0.9).
    #[arg(long)]
    decimate: Option<f64>,
    /// Decimate to this many faces per label.
    #[arg(long)]
    target_faces: Option<usize>,
    /// Decimation stops before its error would exceed this (mm).
    #[arg(long)]
    max_error: Option<f64>,
    /// No decimation and no coarsening of the shared multi-label surface (drops the
    /// preset's `decimate`, `target_faces`, `max_error_mm`, `shared_max_error_mm`).
    #[arg(long, conflicts_with_all = ["decimate", "target_faces", "max_error"])]
    no_decimate: bool,
    /// Remesh after smoothing/decimation: `tubes` gives vessel trees a quad-dominant
    /// tube/junction mesh (triangle fallback, with the reason in the report, for shapes
    /// that are not trees of tubes) [preset default: none].
    #[arg(long, value_enum)]
    remesh: Option<RemeshArg>,
    /// Precise marching cubes (--method pmc): largest distance, in voxels, of any point of
    /// the surface to the trilinear isosurface [default: 0.01].
    #[arg(long, allow_hyphen_values = true)]
    pmc_epsilon: Option<f64>,
    /// Precise marching cubes on masks and labels: σ in mm of the Gaussian pre-filter that
    /// makes the smooth field [default: the finest voxel spacing].
    #[arg(long, allow_hyphen_values = true)]
    pmc_sigma: Option<f64>,
    /// Remeshing: target edge length in mm [default: 2π·(smallest branch radius)/8].
    #[arg(long)]
    remesh_edge: Option<f64>,
    /// Remeshing: tangential relaxation passes of junction and cap vertices
    /// [default: the remesher's, see docs/remesh.md].
    #[arg(long)]
    remesh_relax: Option<usize>,
    /// Decimator: qem (quadric edge collapse) or schroeder (vertex decimation)
    /// [preset default: qem].
    #[arg(long, value_enum)]
    decimator: Option<DecimatorArg>,
    /// QEM on large surfaces: faces per region of the region-parallel driver (surfaces of
    /// more than twice this are split into regions decimated in parallel, then finished
    /// by one global run); 0 = always one global run [default: 32768].
    #[arg(long)]
    qem_region_faces: Option<usize>,
    /// QEM collapse order: heap (strict cost order, region-parallel on large surfaces) or
    /// passes (batched passes over the whole surface in one run: on large raw surfaces
    /// closer to the input at about the same time; see docs/decimate.md) [default: heap].
    #[arg(long, value_enum)]
    qem_driver: Option<QemDriverArg>,
    /// QEM: chord balancing of the decimated surface against its input, true or false
    /// (vertices half a chord sag outside convex parts) [default: true when the surface
    /// was smoothed, false on a raw extraction].
    #[arg(long)]
    qem_balance: Option<bool>,
    /// Frame of the written coordinates [preset default: lps].
    #[arg(long, value_enum)]
    space: Option<SpaceArg>,
    /// Write the case report (JSON) here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// No progress bar and no per-surface summary on stderr (warnings and errors are
    /// still printed).
    #[arg(long, short)]
    quiet: bool,
    /// Write uncompressed .vtp arrays.
    #[arg(long)]
    no_compress: bool,
    /// Skip the analytic-truth measurements on phantom input.
    #[arg(long)]
    no_truth: bool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PhantomFormat {
    Nifti,
    Dicom,
}

#[derive(Debug, Args)]
struct PhantomArgs {
    /// Phantom name (or a phantom .toml file).
    name: Option<String>,
    /// Output: a NIfTI file (.nii or .nii.gz), or a folder for --format dicom.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// nifti (one file) or dicom (a folder: `series/` with one CT slice per file, plus
    /// `seg.dcm`, a DICOM SEG of the labels, in the same frame of reference).
    #[arg(long, value_enum, default_value = "nifti")]
    format: PhantomFormat,
    /// List the built-in phantoms.
    #[arg(long)]
    list: bool,
    /// Write the partial-volume intensity image of this label instead of the label map.
    #[arg(long)]
    intensity: Option<u16>,
}

#[derive(Debug, Args)]
struct InfoArgs {
    /// Input: a .nii / .nii.gz file, a DICOM file or folder, or phantom:NAME.
    input: String,
    /// DICOM SeriesInstanceUID to use when the folder holds several series.
    #[arg(long)]
    series: Option<String>,
    /// Accept a gantry-tilted DICOM series (sheared grid) instead of refusing it.
    #[arg(long)]
    allow_tilt: bool,
    /// DICOM: the volume to read (1-based, as `medsurf info` lists them) of a series whose
    /// images share slice positions (echoes, temporal positions, acquisitions).
    #[arg(long, value_name = "N")]
    volume: Option<usize>,
    /// DICOM: accept gaps in the slice positions (missing slices): keep every slice at its
    /// measured position instead of refusing the series.
    #[arg(long)]
    allow_gaps: bool,
    /// DICOM: resample the slice axis to this uniform step in mm after reading (linear for
    /// intensities, nearest slice for labels); needed by --remesh tubes on unevenly spaced
    /// slices.
    #[arg(long, value_name = "MM")]
    resample_slices: Option<f64>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
struct CompareArgs {
    /// First surface (.vtp, .vtk, .stl).
    a: String,
    /// Second surface, or phantom:NAME[#LABEL] for the analytic truth.
    b: String,
    /// Also classify the voxel centres of a mask with surface A: INPUT[#LABEL] (a NIfTI
    /// or DICOM label map, or phantom:NAME voxelised; LABEL may be left out when the
    /// input has one label). Prints the share of boundary centres on the mask's side,
    /// Dice, sensitivity and precision at the centres (`metrics::voxel`).
    #[arg(long, value_name = "INPUT[#LABEL]")]
    voxels: Option<String>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Entry point of the binary.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    let res = match cli.command {
        Command::Run(a) => cmd_run(*a),
        Command::Phantom(a) => cmd_phantom(a),
        Command::Info(a) => cmd_info(a),
        Command::Compare(a) => cmd_compare(a),
        Command::Batch(a) => return cmd_batch(a),
    };
    match res {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("medsurf: error: {e}");
            ExitCode::from(2)
        }
    }
}

/// `batch`: exit 0 when every case is done or skipped, 1 when one failed or was left by
/// an interruption, 2 on bad usage (the set, the preset, the options).
fn cmd_batch(a: BatchArgs) -> ExitCode {
    use crate::batch;
    let res = (|| -> Result<bool> {
        if let Some(dir) = &a.merge_summaries {
            let s = batch::summary::merge_summaries(dir)?;
            println!(
                "merged {} cases: {} done, {} skipped, {} failed, {} left → {}",
                s.counts.total,
                s.counts.done,
                s.counts.skipped,
                s.counts.failed,
                s.counts.left,
                dir.join("summary.json").display()
            );
            return Ok(s.counts.failed == 0 && s.counts.left == 0);
        }
        let (Some(set), Some(out)) = (&a.set, &a.output) else {
            return Err(Error::Usage("batch: SET and -o OUTDIR are required".into()));
        };
        let opts = batch::BatchOptions {
            run: pipeline::load_preset(&a.preset)?,
            format: a.format.clone(),
            jobs: a.jobs,
            force: a.force,
            shard: a
                .shard
                .as_deref()
                .map(|s| batch::Shard::parse_with_env(s, |v| std::env::var(v).ok()))
                .transpose()
                .map_err(Error::Usage)?,
            max_memory: a
                .max_memory
                .as_deref()
                .map(batch::memory::parse_size)
                .transpose()
                .map_err(Error::Usage)?,
        };
        progress::install_signal_handler();
        let bars = std::sync::Arc::new(progress::BatchBars::new(a.quiet));
        let r = batch::run_batch_with(set, out, &opts, bars)?;
        let c = r.summary.counts;
        println!(
            "{} cases: {} done, {} skipped, {} failed, {} left → {}",
            c.total,
            c.done,
            c.skipped,
            c.failed,
            c.left,
            r.summary_json.display()
        );
        for k in &r.summary.cases {
            if let Some(e) = &k.error {
                println!("failed {}: {e}", k.id);
            }
        }
        if r.summary.interrupted {
            println!("interrupted: {} cases left", c.left);
        }
        Ok(r.all_ok())
    })();
    match res {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("medsurf: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn parse_threshold(s: &str) -> Result<(f32, Option<f32>)> {
    let bad = || {
        Error::Usage(format!(
            "--threshold {s}: expected LO or LO:HI with numbers, e.g. 226:3071"
        ))
    };
    let mut it = s.splitn(2, ':');
    let lo: f32 = it
        .next()
        .ok_or_else(bad)?
        .trim()
        .parse()
        .map_err(|_| bad())?;
    let hi = match it.next() {
        Some(h) => Some(h.trim().parse::<f32>().map_err(|_| bad())?),
        None => None,
    };
    Ok((lo, hi))
}

fn parse_labels(s: &str) -> Result<LabelSelection> {
    if s.eq_ignore_ascii_case("all") {
        return Ok(LabelSelection::All);
    }
    let ls: std::result::Result<Vec<u16>, _> =
        s.split(',').map(|x| x.trim().parse::<u16>()).collect();
    match ls {
        Ok(v) if !v.is_empty() && v.iter().all(|&l| l > 0) => Ok(LabelSelection::List(v)),
        _ => Err(Error::Usage(format!(
            "--labels {s}: expected `all` or a comma list of labels 1..65535"
        ))),
    }
}

/// `run`: the preset, then the flags over it, checked by [`RunOptions::validate`] inside
/// [`pipeline::run_with`]; on a terminal a progress bar per stage (unless `--quiet`),
/// then one line per surface on stderr.
fn cmd_run(a: RunArgs) -> Result<()> {
    let opts = run_options(&a)?;
    let bar = std::sync::Arc::new(progress::RunBar::new(
        &format!("{} → {}", a.input, a.output.display()),
        a.quiet,
    ));
    let report = pipeline::run_with(
        &a.input,
        Some(&a.output),
        a.report.as_deref(),
        &opts,
        Timings::with_progress(bar.clone()),
    );
    bar.finish();
    let report = report?;
    print_warnings(&report);
    if a.quiet {
        return Ok(());
    }
    for s in &report.surfaces {
        eprintln!("{}", surface_line(s));
    }
    let total: f64 = report.timings_s.values().filter_map(|v| v.as_f64()).sum();
    eprintln!("wrote {} in {:.2} s", a.output.display(), total);
    Ok(())
}

/// The loader's warnings and notes (`input_details`), then the stages' (`warnings`), one
/// line each on stderr: the library records them, the CLI prints them.
fn print_warnings(report: &pipeline::Report) {
    let d = &report.input_details;
    for w in d["warnings"].as_array().into_iter().flatten() {
        eprintln!("warning: {}", w.as_str().unwrap_or(""));
    }
    for n in d["notes"].as_array().into_iter().flatten() {
        eprintln!("note: {}", n.as_str().unwrap_or(""));
    }
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
}

/// The run's options: the preset, then every flag given, in the stage order.
fn run_options(a: &RunArgs) -> Result<RunOptions> {
    let mut opts = pipeline::load_preset(&a.preset)?;
    apply_input_flags(a, &mut opts)?;
    apply_extraction_flags(a, &mut opts)?;
    apply_smoothing_flags(a, &mut opts);
    apply_decimation_flags(a, &mut opts);
    apply_remesh_flags(a, &mut opts);
    apply_output_flags(a, &mut opts);
    Ok(opts)
}

/// `--series`, `--allow-tilt`, `--volume`, `--allow-gaps`, `--resample-slices`, `--iso`,
/// `--threshold`, `--labels`.
fn apply_input_flags(a: &RunArgs, opts: &mut RunOptions) -> Result<()> {
    if a.series.is_some() {
        opts.series_uid = a.series.clone();
    }
    if a.allow_tilt {
        opts.allow_tilt = true;
    }
    if a.volume.is_some() {
        opts.volume = a.volume;
    }
    if a.allow_gaps {
        opts.allow_gaps = true;
    }
    if a.resample_slices.is_some() {
        opts.resample_slices_mm = a.resample_slices;
    }
    if a.iso.is_some() {
        opts.iso = a.iso;
    }
    if let Some(t) = a.threshold.as_deref() {
        let (lo, hi) = parse_threshold(t)?;
        opts.threshold = Some(pipeline::Threshold { lo, hi });
    }
    if let Some(l) = a.labels.as_deref() {
        opts.labels = parse_labels(l)?;
    }
    Ok(())
}

/// `--method`, `--pmc-*`, `--keep`, `--connectivity`, `--multilabel`, `--interfaces`,
/// `--shared-surface`.
fn apply_extraction_flags(a: &RunArgs, opts: &mut RunOptions) -> Result<()> {
    if let Some(m) = a.method {
        opts.method = match m {
            MethodArg::Cuberille => Method::Cuberille,
            MethodArg::Mc => Method::Mc,
            MethodArg::Pmc => Method::Pmc,
        };
    }
    if let Some(e) = a.pmc_epsilon {
        opts.pmc_epsilon = e;
    }
    if a.pmc_sigma.is_some() {
        opts.pmc_sigma_mm = a.pmc_sigma;
    }
    if let Some(k) = a.keep.as_deref() {
        opts.keep = k
            .parse()
            .map_err(|e: crate::components::ParseKeepError| Error::Usage(e.0))?;
    }
    if let Some(c) = a.connectivity.as_deref() {
        opts.connectivity = c
            .parse()
            .map_err(|e: crate::components::ParseKeepError| Error::Usage(e.0))?;
    }
    if let Some(m) = a.multilabel {
        use pipeline::MultiLabel as L;
        opts.multilabel = match m {
            MultiLabelArg::Auto => L::Auto,
            MultiLabelArg::Shared => L::Shared,
            MultiLabelArg::Separate => L::Separate,
        };
    }
    if a.interfaces {
        opts.interfaces = true;
    }
    if let Some(m) = a.shared_surface {
        use crate::extract::multilabel::MultilabelMethod as M;
        opts.shared_surface = match m {
            SharedSurfaceArg::Hybrid => M::Hybrid,
            SharedSurfaceArg::DualCells => M::DualCells,
        };
    }
    Ok(())
}

/// `--smooth`, `--iterations`, `--pass-band`, `--[no-]volume-correction`,
/// `--[no-]distance-aware`, `--[no-]staircase-aware`.
fn apply_smoothing_flags(a: &RunArgs, opts: &mut RunOptions) {
    if let Some(sm) = a.smooth {
        use pipeline::SmoothChoice as C;
        // The preset's shared-surface tuning belongs to the preset's smoother.
        opts.shared_iterations = None;
        opts.shared_pass_band = None;
        opts.smooth = match sm {
            SmoothArg::None => C::None,
            SmoothArg::Laplace => C::Laplace,
            SmoothArg::Taubin => C::Taubin,
            SmoothArg::Hc => C::Hc,
            SmoothArg::Sinc => C::Sinc,
        };
        if sm as u8 == SmoothArg::None as u8 {
            opts.volume_correction = false;
        }
    }
    // An explicit --iterations / --pass-band applies to every route, the shared
    // multi-label surface included (it replaces the preset's shared_* values).
    if a.iterations.is_some() {
        opts.iterations = a.iterations;
        opts.shared_iterations = None;
    }
    if a.pass_band.is_some() {
        opts.pass_band = a.pass_band;
        opts.shared_pass_band = None;
    }
    if a.volume_correction {
        opts.volume_correction = true;
    }
    if a.no_volume_correction {
        opts.volume_correction = false;
    }
    if a.distance_aware.is_some() {
        opts.distance_aware = a.distance_aware;
    }
    if a.no_distance_aware {
        opts.distance_aware = None;
    }
    if let Some(r) = a.distance_rings {
        opts.distance_rings = r;
    }
    if a.staircase_aware {
        opts.staircase_aware = Some(true);
    }
    if a.no_staircase_aware {
        opts.staircase_aware = Some(false);
    }
    if a.voxel_consistency {
        opts.voxel_consistency = true;
    }
    if a.no_voxel_consistency {
        opts.voxel_consistency = false;
    }
    if a.shape_bias {
        opts.shape_bias = true;
    }
    if a.no_shape_bias {
        opts.shape_bias = false;
    }
    if let Some(w) = a.volume_correction_weights.as_deref() {
        opts.volume_correction_weights = match w {
            "displacement" => crate::smooth::CorrectionWeights::Displacement,
            _ => crate::smooth::CorrectionWeights::Uniform,
        };
    }
}

/// `--decimate`, `--target-faces`, `--max-error`, `--decimator`, `--qem-*`.
fn apply_decimation_flags(a: &RunArgs, opts: &mut RunOptions) {
    // A decimation asked for replaces the preset's coarsening of the shared surface.
    if a.decimate.is_some() || a.target_faces.is_some() || a.max_error.is_some() || a.no_decimate {
        opts.shared_max_error_mm = None;
    }
    if a.no_decimate {
        opts.decimate = None;
        opts.target_faces = None;
        opts.max_error_mm = None;
    }
    if a.decimate.is_some() {
        opts.decimate = a.decimate;
    }
    if a.target_faces.is_some() {
        opts.target_faces = a.target_faces;
    }
    if a.max_error.is_some() {
        opts.max_error_mm = a.max_error;
    }
    if let Some(d) = a.decimator {
        opts.decimator = match d {
            DecimatorArg::Qem => pipeline::Decimator::Qem,
            DecimatorArg::Schroeder => pipeline::Decimator::Schroeder,
        };
    }
    if a.qem_region_faces.is_some() {
        opts.qem_region_faces = a.qem_region_faces;
    }
    if let Some(d) = a.qem_driver {
        opts.qem_driver = match d {
            QemDriverArg::Heap => crate::decimate::QemDriver::Heap,
            QemDriverArg::Passes => crate::decimate::QemDriver::Passes,
        };
    }
    if a.qem_balance.is_some() {
        opts.qem_balance = a.qem_balance;
    }
}

/// `--remesh`, `--remesh-edge`, `--remesh-relax`.
fn apply_remesh_flags(a: &RunArgs, opts: &mut RunOptions) {
    if let Some(r) = a.remesh {
        opts.remesh = match r {
            RemeshArg::None => pipeline::Remesh::None,
            RemeshArg::Tubes => pipeline::Remesh::Tubes,
        };
    }
    if a.remesh_edge.is_some() {
        opts.remesh_edge_mm = a.remesh_edge;
    }
    if a.remesh_relax.is_some() {
        opts.remesh_relax_iterations = a.remesh_relax;
    }
}

/// `--space`, `--no-compress`, `--no-truth`.
fn apply_output_flags(a: &RunArgs, opts: &mut RunOptions) {
    if let Some(sp) = a.space {
        opts.space = match sp {
            SpaceArg::Lps => Space::Lps,
            SpaceArg::Ras => Space::Ras,
        };
    }
    if a.no_compress {
        opts.compress = false;
    }
    if a.no_truth {
        opts.measure_truth = false;
    }
}

/// The line `run` prints for a surface: counts, volume, topology, then what the stages
/// measured (components, displacement, truth, remeshing).
fn surface_line(s: &pipeline::SurfaceReport) -> String {
    let mut line = format!(
        "label {:>3} {:<16} {:>8} faces  volume {:>12.2} mm³ (voxels {:>12.2})  {}{}",
        s.label,
        s.name,
        s.faces,
        s.volume_mm3,
        s.voxel_volume_mm3,
        if s.closed { "closed" } else { "OPEN" },
        if s.manifold {
            " manifold"
        } else {
            " NON-MANIFOLD"
        },
    );
    if let Some(c) = &s.components {
        line += &format!(
            "  | components: kept {}, dropped {} ({:.1} mm³)",
            c.kept.len(),
            c.dropped.len(),
            c.dropped_volume_mm3
        );
    }
    if let Some(h) = s.hausdorff_to_extracted_mm {
        line += &format!("  | moved ≤ {h:.3} mm from extraction");
    }
    if let Some(t) = &s.truth {
        line += &format!(
            "  | truth: volume {:+.3} %, Hausdorff {:.3} mm, mean {:.3} mm",
            100.0 * t.volume_rel_error,
            t.hausdorff_mm,
            t.mesh_to_truth_mm.mean
        );
    }
    if let Some(r) = &s.remesh {
        line += &remesh_words(r);
    }
    line
}

/// The remeshing part of a surface line.
fn remesh_words(r: &pipeline::RemeshReport) -> String {
    let mut line = match &r.fallback {
        None => format!(
            "  | remesh: {} faces, {:.1} % quads, {}",
            r.faces,
            100.0 * r.quad_share,
            if r.closed && r.manifold && r.oriented {
                "closed manifold oriented"
            } else {
                "NOT closed/manifold/oriented"
            }
        ),
        Some(why) => format!("  | remesh: kept triangles ({why})"),
    };
    for why in r.component_fallbacks.iter().chain(&r.junction_fallbacks) {
        line += &format!("; {why}");
    }
    if let Some(h) = r.hausdorff_to_truth_mm {
        line += &format!(", Hausdorff to truth {h:.3} mm");
    }
    line
}

fn cmd_phantom(a: PhantomArgs) -> Result<()> {
    if a.list {
        for (name, desc) in phantom::list() {
            println!("{name:<16} {desc}");
        }
        return Ok(());
    }
    let name = a
        .name
        .ok_or_else(|| Error::Usage("phantom: give a NAME (or --list)".into()))?;
    let out = a
        .output
        .ok_or_else(|| Error::Usage("phantom: give -o FILE.nii.gz".into()))?;
    if matches!(a.format, PhantomFormat::Nifti) != io::is_nifti_name(&out) {
        return Err(Error::Usage(format!(
            "{}: with --format nifti the output must be .nii or .nii.gz; with --format dicom, a folder",
            out.display()
        )));
    }
    let name = name.strip_prefix("phantom:").unwrap_or(&name);
    let ph = phantom::load(name)?;
    io::create_parent_dir(&out)?;
    if let Some(l) = a.intensity {
        if !ph.labels().contains(&l) {
            return Err(Error::Usage(format!(
                "phantom {}: has no label {l}",
                ph.name
            )));
        }
    }
    match (a.format, a.intensity) {
        (PhantomFormat::Nifti, Some(l)) => io::nifti::write_scalar(&out, &ph.intensity(l))?,
        (PhantomFormat::Nifti, None) => io::nifti::write_labels(&out, &ph.voxelise().volume)?,
        (PhantomFormat::Dicom, intensity) => {
            use io::dicom::{
                new_uid, write_seg, write_series, SegWriteOptions, SeriesWriteOptions,
            };
            let (study, frame) = (new_uid(), new_uid());
            let series = match intensity {
                Some(l) => ph.intensity(l),
                None => {
                    let lm = ph.voxelise();
                    let vals = lm
                        .volume
                        .as_fortran_slice()
                        .iter()
                        .map(|&v| v as f32)
                        .collect();
                    crate::volume::Volume::from_fortran_vec(lm.volume.grid, vals)
                }
            };
            let sopts = SeriesWriteOptions {
                study_uid: Some(study.clone()),
                frame_of_reference_uid: Some(frame.clone()),
                description: format!("medsurf phantom {}", ph.name),
                ..Default::default()
            };
            let sdir = out.join("series");
            std::fs::create_dir_all(&sdir).map_err(|e| Error::io(&sdir, e))?;
            write_series(&sdir, &series, &sopts)?;
            if intensity.is_none() {
                let segopts = SegWriteOptions {
                    study_uid: Some(study),
                    frame_of_reference_uid: Some(frame),
                    description: format!("medsurf phantom {} labels", ph.name),
                    ..Default::default()
                };
                write_seg(&out.join("seg.dcm"), &ph.voxelise(), &segopts)?;
            }
        }
    }
    eprintln!("wrote phantom {} to {}", ph.name, out.display());
    Ok(())
}

/// `medsurf info` on DICOM: what the folder holds (series, volumes, geometry, what is left
/// out), and whether one volume is picked (by the flags, or because it is the only one)
/// so that its grid and labels can follow.
fn dicom_survey(
    input: &str,
    dopts: &io::dicom::DicomReadOptions,
) -> Result<Option<(io::dicom::DicomSurvey, bool)>> {
    if !pipeline::is_dicom_source(input) {
        return Ok(None);
    }
    let sv = io::dicom::survey(Path::new(input), dopts)?;
    let usable: Vec<&io::dicom::SeriesSurvey> =
        sv.series.iter().filter(|s| s.no_stack.is_none()).collect();
    let picked = match &dopts.series_uid {
        Some(uid) => sv.series.iter().find(|s| s.series_uid == uid.trim()),
        None if usable.len() == 1 => Some(usable[0]),
        None => None,
    };
    let one = match picked {
        // An unknown --series UID: the load names it.
        None => dopts.series_uid.is_some(),
        Some(s) => s.volumes.len() <= 1 || dopts.volume.is_some(),
    };
    Ok(Some((sv, one)))
}

fn print_survey(sv: &io::dicom::DicomSurvey) {
    for s in &sv.series {
        println!(
            "series     {} ({} \"{}\", {}, {} file{})",
            s.series_uid,
            s.modality,
            s.series_description,
            s.kind,
            s.files,
            if s.files == 1 { "" } else { "s" }
        );
        if let Some(why) = &s.no_stack {
            println!("  no volume: {why}");
        }
        if let Some(why) = &s.problem {
            println!("  refused: {why}");
        }
        for v in &s.volumes {
            let key = if v.key.is_empty() {
                String::new()
            } else {
                format!(" ({})", v.key)
            };
            match (&v.geometry, &v.problem) {
                (Some(g), _) => {
                    let [lo, med, hi] = g.slice_steps_mm;
                    println!(
                        "  volume {}{key}: {} slices, {} slice axis, step {:.4} mm (steps {lo:.4} / \
                         {med:.4} / {hi:.4} min/median/max), largest position deviation {:.4} mm",
                        v.volume,
                        v.slices,
                        g.slice_axis,
                        g.slice_step,
                        g.slice_position_max_deviation_mm
                    );
                    for w in &g.warnings {
                        println!("    warning: {w}");
                    }
                    for n in &g.notes {
                        println!("    note: {n}");
                    }
                }
                (None, p) => println!(
                    "  volume {}{key}: {} slices, refused: {}",
                    v.volume,
                    v.slices,
                    p.as_deref().unwrap_or("")
                ),
            }
        }
        for l in &s.left_out {
            println!(
                "  left out {} file{}: {}: {}",
                l.files.len(),
                if l.files.len() == 1 { "" } else { "s" },
                l.reason,
                l.files.join(", ")
            );
        }
    }
}

fn cmd_info(a: InfoArgs) -> Result<()> {
    let dopts = io::dicom::DicomReadOptions {
        series_uid: a.series.clone(),
        volume: a.volume,
        allow_tilt: a.allow_tilt,
        allow_gaps: a.allow_gaps,
        resample_slices_mm: a.resample_slices,
        ..Default::default()
    };
    let survey = dicom_survey(&a.input, &dopts)?;
    if let Some((sv, one)) = &survey {
        if !a.json {
            print_survey(sv);
        }
        if !one {
            if a.json {
                let j = serde_json::json!({"input": a.input, "dicom": sv});
                println!("{}", serde_json::to_string_pretty(&j).expect("json"));
            } else {
                println!("pick one volume (--series UID, --volume N) for its grid and labels");
            }
            return Ok(());
        }
    }
    let input = pipeline::load_input_with(&a.input, &dopts)?;
    let grid = pipeline::grid_json(input.image.grid());
    let vv = input.image.grid().voxel_volume();
    let (kind, labels) = match (&input.image, &input.masks) {
        // Overlapping SEG segments: count each segment's own mask.
        (_, Some(masks)) => (
            "masks",
            masks
                .iter()
                .map(|m| {
                    let c = m
                        .mask
                        .as_fortran_slice()
                        .iter()
                        .filter(|&&v| v != 0)
                        .count();
                    serde_json::json!({"label": m.info.number, "name": m.info.label, "voxels": c,
                        "volume_mm3": c as f64 * vv})
                })
                .collect::<Vec<_>>(),
        ),
        (Image::Labels(l), None) => (
            "labels",
            l.label_counts()
                .into_iter()
                .map(|(v, c)| {
                    serde_json::json!({"label": v, "name": l.name_of(v), "voxels": c,
                        "volume_mm3": c as f64 * input.image.grid().voxel_volume()})
                })
                .collect::<Vec<_>>(),
        ),
        (Image::Scalar(_), None) => ("intensity", vec![]),
    };
    let mut j = serde_json::json!({
        "input": a.input, "details": input.details, "grid": grid, "kind": kind, "labels": labels,
    });
    if let Some((sv, _)) = &survey {
        j["dicom"] = serde_json::to_value(sv).expect("json");
    }
    if let Image::Scalar(v) = &input.image {
        let s = v.as_fortran_slice();
        let (mut lo, mut hi, mut nan) = (f32::INFINITY, f32::NEG_INFINITY, 0usize);
        for &x in s {
            if x.is_nan() {
                nan += 1;
            } else {
                lo = lo.min(x);
                hi = hi.max(x);
            }
        }
        j["range"] = serde_json::json!({"min": lo, "max": hi, "nan_count": nan});
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&j).expect("json"));
        return Ok(());
    }
    let g = input.image.grid();
    if survey.is_some() {
        let d = &input.details;
        let picked = d["volumes"].as_u64().unwrap_or(1) > 1;
        println!(
            "read       series {}{}",
            d["series_uid"].as_str().unwrap_or(""),
            if picked {
                format!(", volume {}", d["volume"])
            } else {
                String::new()
            }
        );
        // The geometry's warnings and notes were listed with the volume above.
        let listed: Vec<&String> = survey
            .iter()
            .flat_map(|(sv, _)| &sv.series)
            .flat_map(|s| &s.volumes)
            .flat_map(|v| &v.geometry)
            .flat_map(|g| g.warnings.iter().chain(&g.notes))
            .collect();
        let new = |v: &serde_json::Value| !listed.iter().any(|l| Some(l.as_str()) == v.as_str());
        for w in d["warnings"]
            .as_array()
            .into_iter()
            .flatten()
            .filter(|v| new(v))
        {
            println!("warning    {}", w.as_str().unwrap_or(""));
        }
        for n in d["notes"]
            .as_array()
            .into_iter()
            .flatten()
            .filter(|v| new(v))
        {
            println!("note       {}", n.as_str().unwrap_or(""));
        }
    }
    println!("input      {}", a.input);
    println!("kind       {kind}");
    println!("dims       {} x {} x {}", g.dims[0], g.dims[1], g.dims[2]);
    println!(
        "spacing    {:.4} x {:.4} x {:.4} mm",
        g.spacing[0], g.spacing[1], g.spacing[2]
    );
    println!(
        "origin     ({:.3}, {:.3}, {:.3}) mm, LPS",
        g.origin.x, g.origin.y, g.origin.z
    );
    for (n, c) in ["i", "j", "k"].iter().zip(g.direction.to_cols_array_2d()) {
        println!("axis {n}     ({:+.5}, {:+.5}, {:+.5})", c[0], c[1], c[2]);
    }
    let n = g.slice_normal();
    println!(
        "slice      normal ({:+.5}, {:+.5}, {:+.5}), spacing {:.4} mm{}",
        n.x,
        n.y,
        n.z,
        g.slice_spacing(),
        match g.slice_positions {
            Some(t) => {
                let (lo, hi) = t.step_range();
                format!(" (mean: slices at their measured positions, steps {lo:.4}..{hi:.4} mm)")
            }
            None => String::new(),
        }
    );
    if let Some(r) = j.get("range") {
        println!(
            "range      {} .. {} (NaN: {})",
            r["min"], r["max"], r["nan_count"]
        );
    }
    for l in &labels {
        println!(
            "label {:>5}  {:<20} {:>10} voxels {:>14.2} mm³",
            l["label"],
            l["name"].as_str().unwrap_or(""),
            l["voxels"],
            l["volume_mm3"].as_f64().unwrap_or(0.0)
        );
    }
    Ok(())
}

fn cmd_compare(a: CompareArgs) -> Result<()> {
    let ma = read_surface(&a.a)?;
    let va = metrics::enclosed_volume(&ma);
    let (vb, ab, ba) = if let Some(spec) = a.b.strip_prefix("phantom:") {
        let (name, label) = match spec.split_once('#') {
            Some((n, l)) => (
                n,
                Some(
                    l.parse::<u16>()
                        .map_err(|_| Error::Usage(format!("{}: bad label after #", a.b)))?,
                ),
            ),
            None => (spec, None),
        };
        let ph = phantom::load(name)?;
        let labels = ph.labels();
        let label = match label {
            Some(l) if labels.contains(&l) => l,
            Some(l) => return Err(Error::Usage(format!("phantom {name}: has no label {l}"))),
            None if labels.len() == 1 => labels[0],
            None => {
                return Err(Error::Usage(format!(
                    "phantom {name} has several labels; write phantom:{name}#LABEL"
                )))
            }
        };
        let (ab, ba) = metrics::truth_distances(&ph, label, &ma);
        (ph.exact_volume(label), ab, ba)
    } else {
        let mb = read_surface(&a.b)?;
        let (ab, ba) = metrics::hausdorff(&ma, &mb);
        (metrics::enclosed_volume(&mb), ab, ba)
    };
    let voxels = a
        .voxels
        .as_deref()
        .map(|v| voxel_agreement_of(&ma, v))
        .transpose()?;
    let mut j = serde_json::json!({
        "a": a.a, "b": a.b, "volume_a_mm3": va, "volume_b_mm3": vb,
        "volume_rel_diff": (va - vb) / vb,
        "a_to_b_mm": ab, "b_to_a_mm": ba, "hausdorff_mm": ab.max.max(ba.max),
    });
    if let Some(v) = &voxels {
        j["voxels"] = serde_json::to_value(v).expect("json");
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&j).expect("json"));
    } else {
        println!("volume A   {va:.3} mm³");
        println!(
            "volume B   {vb:.3} mm³  (A−B)/B = {:+.4} %",
            100.0 * (va - vb) / vb
        );
        println!(
            "A → B      mean {:.4}  p95 {:.4}  max {:.4} mm",
            ab.mean, ab.p95, ab.max
        );
        println!(
            "B → A      mean {:.4}  p95 {:.4}  max {:.4} mm",
            ba.mean, ba.p95, ba.max
        );
        println!("Hausdorff  {:.4} mm", ab.max.max(ba.max));
        if let Some(v) = &voxels {
            println!(
                "voxels     boundary centres on their side {:.4} % ({} of {} wrong), Dice {:.5}, \
                 sensitivity {:.5}, precision {:.5}",
                100.0 * v.share,
                v.boundary_wrong,
                v.boundary_centres,
                v.dice,
                v.sensitivity,
                v.precision
            );
        }
    }
    Ok(())
}

/// How `mesh` classifies the voxel centres of the mask `spec` = `INPUT[#LABEL]`.
fn voxel_agreement_of(
    mesh: &crate::mesh::Mesh,
    spec: &str,
) -> Result<metrics::voxel::VoxelAgreement> {
    let (source, label) = match spec.rsplit_once('#') {
        Some((s, l)) => (
            s,
            Some(l.parse::<u16>().map_err(|_| {
                Error::Usage(format!(
                    "--voxels {spec}: expected INPUT#LABEL with a label 1..65535"
                ))
            })?),
        ),
        None => (spec, None),
    };
    let input = pipeline::load_input(source, None)?;
    let Image::Labels(lm) = &input.image else {
        return Err(Error::Usage(format!(
            "--voxels {spec}: {source} is an intensity image; expected a mask or label map"
        )));
    };
    let present: Vec<u16> = lm.label_counts().iter().map(|&(l, _)| l).collect();
    let label = match label {
        Some(l) if present.contains(&l) => l,
        Some(l) => {
            return Err(Error::Usage(format!(
                "--voxels {spec}: label {l} is not present (labels present: {present:?})"
            )))
        }
        None if present.len() == 1 => present[0],
        None => {
            return Err(Error::Usage(format!(
                "--voxels {spec}: {source} holds labels {present:?}; write {source}#LABEL"
            )))
        }
    };
    let grid = &lm.volume.grid;
    let data = lm.volume.as_fortran_slice();
    let [nx, ny, _] = grid.dims;
    let (mut lo, mut hi) = (grid.dims, [0usize; 3]);
    for (n, &v) in data.iter().enumerate() {
        if v == label {
            let ijk = [n % nx, (n / nx) % ny, n / (nx * ny)];
            for a in 0..3 {
                lo[a] = lo[a].min(ijk[a]);
                hi[a] = hi[a].max(ijk[a]);
            }
        }
    }
    let inside = |n: usize| data[n] == label;
    Ok(metrics::voxel::voxel_agreement(
        mesh,
        grid,
        &inside,
        (lo, hi),
    ))
}

fn read_surface(s: &str) -> Result<crate::mesh::Mesh> {
    let m = io::read_mesh(Path::new(s))?;
    if m.num_faces() == 0 {
        return Err(Error::Empty(format!("{s}: holds no triangle")));
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The options `medsurf run` builds from flags over a preset.
    fn from_flags(preset: &str, flags: &[&str]) -> RunOptions {
        let mut argv = vec![
            "medsurf", "run", "in.nii", "-o", "x.vtp", "--preset", preset,
        ];
        argv.extend_from_slice(flags);
        match Cli::try_parse_from(argv).expect("flags parse").command {
            Command::Run(a) => run_options(&a).expect("options"),
            _ => unreachable!(),
        }
    }

    /// [`RunOptions::with_overrides`] (the Python package's and the batch manifests'
    /// route) gives what the flags give, the CLI's coupling rules included; a failure
    /// here means the two routes drifted.
    #[test]
    fn overrides_agree_with_the_flags() {
        let cases: &[(&str, &[&str], serde_json::Value)] = &[
            ("surgical-planning", &[], serde_json::json!({})),
            (
                "surgical-planning",
                &["--smooth", "taubin"],
                serde_json::json!({"smooth": "taubin"}),
            ),
            (
                "surgical-planning",
                &["--smooth", "none"],
                serde_json::json!({"smooth": "none"}),
            ),
            (
                "surgical-planning",
                &["--decimate", "0.5"],
                serde_json::json!({"decimate": 0.5}),
            ),
            (
                "surgical-planning",
                &["--max-error", "0.1"],
                serde_json::json!({"max_error": 0.1}),
            ),
            (
                "surgical-planning",
                &["--no-decimate"],
                serde_json::json!({"shared_max_error_mm": null}),
            ),
            (
                "surgical-planning",
                &["--qem-driver", "passes"],
                serde_json::json!({"qem_driver": "passes"}),
            ),
            (
                "surgical-planning",
                &["--iterations", "12", "--pass-band", "0.05"],
                serde_json::json!({"iterations": 12, "pass_band": 0.05}),
            ),
            (
                "raw",
                &[
                    "--smooth",
                    "sinc",
                    "--volume-correction",
                    "--distance-aware=0.5",
                    "--distance-rings",
                    "0",
                ],
                serde_json::json!({"smooth": "sinc", "volume_correction": true, "distance_aware": 0.5,
                                   "distance_rings": 0}),
            ),
            (
                "preview",
                &[
                    "--max-error",
                    "0.2",
                    "--pmc-sigma",
                    "0.4",
                    "--remesh-edge",
                    "1.5",
                ],
                serde_json::json!({"max_error": 0.2, "pmc_sigma_mm": 0.4, "remesh_edge": 1.5}),
            ),
            (
                "vessels",
                &[
                    "--keep",
                    "2",
                    "--connectivity",
                    "26",
                    "--labels",
                    "1,3",
                    "--space",
                    "ras",
                ],
                serde_json::json!({"keep": "2", "connectivity": "26", "labels": [1, 3], "space": "ras"}),
            ),
            (
                "surgical-planning",
                &[
                    "--no-distance-aware",
                    "--no-voxel-consistency",
                    "--no-shape-bias",
                    "--no-compress",
                    "--no-truth",
                ],
                serde_json::json!({"distance_aware": null, "voxel_consistency": false,
                                   "shape_bias": false,
                                   "compress": false, "measure_truth": false}),
            ),
        ];
        for (preset, flags, overrides) in cases {
            let want = from_flags(preset, flags);
            let got = pipeline::load_preset(preset)
                .unwrap()
                .with_overrides(overrides.as_object().unwrap())
                .unwrap();
            assert_eq!(
                serde_json::to_value(&got).unwrap(),
                serde_json::to_value(&want).unwrap(),
                "{preset} {flags:?}"
            );
        }
        // Unknown keys and a key given under both names are refused, naming them.
        let base = RunOptions::default();
        let e = base
            .with_overrides(
                serde_json::json!({"smoothing": "sinc"})
                    .as_object()
                    .unwrap(),
            )
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("unknown option `smoothing`") && e.contains("smooth,"),
            "{e}"
        );
        let e = base
            .with_overrides(
                serde_json::json!({"max_error": 0.1, "max_error_mm": 0.2})
                    .as_object()
                    .unwrap(),
            )
            .unwrap_err()
            .to_string();
        assert!(e.contains("max_error_mm"), "{e}");
        let e = base
            .with_overrides(
                serde_json::json!({"iterations": "many"})
                    .as_object()
                    .unwrap(),
            )
            .unwrap_err()
            .to_string();
        assert!(e.contains("option `iterations`"), "{e}");
        let e = base
            .with_overrides(
                serde_json::json!({"qem_driver": "fastest"})
                    .as_object()
                    .unwrap(),
            )
            .unwrap_err()
            .to_string();
        assert!(e.contains("option `qem_driver`"), "{e}");
    }
}
