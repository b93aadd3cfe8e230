//! Core volume types: [`Grid`] (the voxel lattice's geometry), [`Volume`] (samples on a grid)
//! and [`LabelMap`] (a `u16` volume with a label table).
//!
//! Contract:
//! - Index order is `(i, j, k)`; `k` is the slice (stacking) axis of the acquisition.
//! - Arrays are stored in **Fortran order** (i fastest), i.e. `data[[i, j, k]]` and the
//!   flat index is `i + nx * (j + ny * k)`. This matches NIfTI and DICOM on disk and keeps
//!   z-slabs contiguous for the slab-parallel extractors.
//! - The world frame is **LPS in millimetres** (as DICOM and ITK). NIfTI's RAS is converted
//!   on load; writers convert to RAS on request.
//! - [`Grid::to_world`] maps the *centre* of voxel `(i, j, k)` to world:
//!   `p = origin + direction * diag(spacing) * (i, j, k)` on a uniform grid.
//! - The k axis may be **rectilinear**: a DICOM series whose slices are not evenly spaced
//!   keeps its measured slice positions ([`SlicePositions`], `Grid::slice_positions`).
//!   Then `p = origin + i · sx · dir_i + j · sy · dir_j + t(k) · dir_k`, with `t` piecewise
//!   linear between the measured positions (and extrapolated with the end steps beyond
//!   them). Every stage maps through [`Grid::to_world`] / [`Grid::to_index`] and takes the
//!   local slice spacing from [`Grid::slice_spacing_at`]; the affine
//!   [`Grid::index_to_world`] and `spacing[2]` then describe the *mean* step only.

use glam::{DMat3, DMat4, DVec3};
use ndarray::{Array3, ShapeBuilder};
use std::collections::HashMap;
use std::hash::{Hash, Hasher};
use std::sync::{Mutex, OnceLock};

/// Errors raised when a grid's geometry cannot be trusted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridError {
    /// A dimension is zero.
    #[error("grid dimension {axis} is zero (dims {dims:?})")]
    ZeroDim {
        /// Axis index 0..3.
        axis: usize,
        /// The offending dims.
        dims: [usize; 3],
    },
    /// A spacing is zero, negative or not finite.
    #[error("spacing along axis {axis} is {value} mm; expected a finite value > 0")]
    BadSpacing {
        /// Axis index 0..3.
        axis: usize,
        /// The offending value.
        value: f64,
    },
    /// The direction matrix is singular or has non-finite entries.
    #[error("direction matrix is singular or not finite: {0:?}")]
    BadDirection([[f64; 3]; 3]),
    /// The origin has non-finite entries.
    #[error("origin is not finite: {0:?}")]
    BadOrigin([f64; 3]),
    /// A table of slice positions that cannot describe a k axis.
    #[error("slice positions: {0}")]
    BadSlicePositions(String),
    /// An affine whose linear part cannot map an index grid (a zero column, a singular
    /// or non-finite matrix).
    #[error("the affine is singular: {0}; expected an invertible matrix")]
    SingularAffine(String),
}

/// The measured positions of the slices of a rectilinear k axis: `offsets()[k]` is the
/// distance in mm from the grid's origin, along its k direction (`direction.z_axis`), of
/// slice k's plane. `offsets()[0] = 0`; strictly increasing; at least two slices.
///
/// Between slices the axis is piecewise linear ([`SlicePositions::offset_at`]); beyond the
/// first and last slice it continues with the first and last step, so index positions
/// `-0.5` and `n - 0.5` (the outer faces of the end voxels, and marching cubes' virtual
/// padding at `-1` and `n`) map as on a uniform grid of that step.
///
/// The table is stored once per distinct table for the life of the process (interned), so
/// a handle is one pointer and [`Grid`] stays `Copy`. The memory is not returned: 8 bytes
/// per slice per distinct table (a 400-slice series: 3.2 KB; ten thousand distinct
/// irregular series in one batch process: 32 MB).
#[derive(Clone, Copy)]
pub struct SlicePositions {
    offsets: &'static [f64],
}

impl SlicePositions {
    /// The table for `offsets` (mm along the k direction from slice 0): checks that there
    /// are at least two, that the first is 0 and that they are finite and strictly
    /// increasing.
    pub fn new(offsets: &[f64]) -> Result<Self, GridError> {
        let bad = |m: String| Err(GridError::BadSlicePositions(m));
        if offsets.len() < 2 {
            return bad(format!(
                "{} position(s): a rectilinear axis needs at least two",
                offsets.len()
            ));
        }
        if offsets[0] != 0.0 {
            return bad(format!("first offset is {} mm, expected 0", offsets[0]));
        }
        for (k, w) in offsets.windows(2).enumerate() {
            if !(w[1].is_finite() && w[1] > w[0]) {
                return bad(format!(
                    "offset {} of slice {} does not follow {} of slice {k}: expected finite and \
                     strictly increasing",
                    w[1],
                    k + 1,
                    w[0]
                ));
            }
        }
        Ok(SlicePositions {
            offsets: intern(offsets),
        })
    }

    /// The offsets in mm (one per slice, the first 0).
    pub fn offsets(&self) -> &'static [f64] {
        self.offsets
    }

    /// Number of slices.
    pub fn len(&self) -> usize {
        self.offsets.len()
    }

    /// Always false (a table holds at least two slices).
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Mean step between slices, mm.
    pub fn mean_step(&self) -> f64 {
        self.offsets[self.len() - 1] / (self.len() - 1) as f64
    }

    /// The cell `m` (slices `m`, `m + 1`) holding index position `k`, clamped to the
    /// first and last cell.
    fn cell(&self, k: f64) -> usize {
        let last = self.len() - 2;
        if k.is_nan() || k < 0.0 {
            0
        } else {
            (k.floor() as usize).min(last)
        }
    }

    /// Offset (mm along k) of the continuous index position `k`: piecewise linear between
    /// the slices, continued with the end steps beyond them.
    pub fn offset_at(&self, k: f64) -> f64 {
        let t = self.offsets;
        let m = self.cell(k);
        t[m] + (k - m as f64) * (t[m + 1] - t[m])
    }

    /// The index position whose offset is `t` (inverse of [`SlicePositions::offset_at`]).
    pub fn index_at(&self, t: f64) -> f64 {
        let o = self.offsets;
        let m = o
            .partition_point(|&x| x <= t)
            .saturating_sub(1)
            .min(self.len() - 2);
        m as f64 + (t - o[m]) / (o[m + 1] - o[m])
    }

    /// The local step (mm along k) at index position `k`: the steps of the cells
    /// (`t[m + 1] − t[m]`, taken at the cell centres `m + ½`) interpolated linearly, and
    /// constant beyond the first and last cell centre. At a cell centre it is that cell's
    /// step; on slice `m` the mean of its two cells' steps (the slice's thickness).
    pub fn step_at(&self, k: f64) -> f64 {
        let t = self.offsets;
        let n = self.len();
        let c = |m: usize| t[m + 1] - t[m];
        if n == 2 {
            return c(0);
        }
        let x = k - 0.5;
        if x.is_nan() || x <= 0.0 {
            return c(0);
        }
        if x >= (n - 2) as f64 {
            return c(n - 2);
        }
        let m = x.floor() as usize;
        let f = x - m as f64;
        c(m) + f * (c(m + 1) - c(m))
    }

    /// Thickness (mm along k) of slice `k`'s voxels: from the midpoint to the previous
    /// slice to the midpoint to the next (an end slice: its one step), i.e.
    /// `offset_at(k + ½) − offset_at(k − ½)`, the extent cuberille gives the voxel.
    pub fn thickness(&self, k: usize) -> f64 {
        let t = self.offsets;
        let n = self.len();
        match k {
            0 => t[1] - t[0],
            _ if k >= n - 1 => t[n - 1] - t[n - 2],
            _ => 0.5 * (t[k + 1] - t[k - 1]),
        }
    }

    /// Smallest and largest step between neighbouring slices, mm.
    pub fn step_range(&self) -> (f64, f64) {
        self.offsets
            .windows(2)
            .map(|w| w[1] - w[0])
            .fold((f64::INFINITY, 0.0), |(lo, hi), s| (lo.min(s), hi.max(s)))
    }
}

impl PartialEq for SlicePositions {
    fn eq(&self, other: &Self) -> bool {
        self.offsets == other.offsets
    }
}

impl std::fmt::Debug for SlicePositions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (lo, hi) = self.step_range();
        write!(
            f,
            "SlicePositions({} slices, steps {lo:.4}..{hi:.4} mm)",
            self.len()
        )
    }
}

/// The process-wide store of slice tables: each distinct table (by bits) is leaked once
/// and handed out as `&'static` (see [`SlicePositions`]).
fn intern(offsets: &[f64]) -> &'static [f64] {
    /// Tables by the hash of their bits (a bucket holds the tables sharing a hash).
    type Store = Mutex<HashMap<u64, Vec<&'static [f64]>>>;
    static STORE: OnceLock<Store> = OnceLock::new();
    let mut h = std::collections::hash_map::DefaultHasher::new();
    for x in offsets {
        x.to_bits().hash(&mut h);
    }
    let key = h.finish();
    let same = |a: &[f64]| {
        a.len() == offsets.len()
            && a.iter()
                .zip(offsets)
                .all(|(x, y)| x.to_bits() == y.to_bits())
    };
    let mut store = STORE
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let bucket = store.entry(key).or_default();
    if let Some(t) = bucket.iter().find(|t| same(t)) {
        return t;
    }
    let t: &'static [f64] = Box::leak(offsets.to_vec().into_boxed_slice());
    bucket.push(t);
    t
}

/// Geometry of a voxel lattice in the LPS world frame (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    /// Number of samples along i, j, k.
    pub dims: [usize; 3],
    /// Distance between sample centres along i, j, k, in mm (all > 0).
    pub spacing: [f64; 3],
    /// World position (LPS, mm) of the centre of voxel (0, 0, 0).
    pub origin: DVec3,
    /// Direction cosines: column `a` is the world (LPS) direction of index axis `a`.
    /// Unit columns, not necessarily orthogonal (a sheared affine is allowed), never singular.
    pub direction: DMat3,
    /// `None`: a uniform k axis (slice k at `k · spacing[2]`). `Some`: the measured slice
    /// positions of a rectilinear k axis (then `spacing[2]` is their mean step); set it
    /// with [`Grid::with_slice_positions`].
    pub slice_positions: Option<SlicePositions>,
}

impl Grid {
    /// An axis-aligned grid (identity direction).
    pub fn new(dims: [usize; 3], spacing: [f64; 3], origin: DVec3) -> Self {
        Grid {
            dims,
            spacing,
            origin,
            direction: DMat3::IDENTITY,
            slice_positions: None,
        }
    }

    /// The grid of an affine map from voxel index to LPS world: `p = origin + linear ·
    /// (i, j, k)`, `linear`'s columns being the world steps of the index axes. Spacing is
    /// the columns' lengths and the direction the columns normalised (a sheared affine
    /// stays sheared), as the NIfTI reader takes an sform. Errors when a column is zero or
    /// not finite, when the direction is singular, or when [`Grid::validate`] refuses it.
    pub fn from_linear(dims: [usize; 3], linear: DMat3, origin: DVec3) -> Result<Grid, GridError> {
        let cols = [linear.x_axis, linear.y_axis, linear.z_axis];
        let spacing = cols.map(|c| c.length());
        if spacing.iter().any(|&s| !(s > 0.0 && s.is_finite())) {
            return Err(GridError::SingularAffine(format!(
                "a column has length 0 or is not finite (column lengths {spacing:?})"
            )));
        }
        let direction = DMat3::from_cols(
            cols[0] / spacing[0],
            cols[1] / spacing[1],
            cols[2] / spacing[2],
        );
        let det = direction.determinant();
        if det.abs() < 1e-6 {
            return Err(GridError::SingularAffine(format!(
                "determinant of the normalized direction {det:e}"
            )));
        }
        let grid = Grid {
            dims,
            spacing,
            origin,
            direction,
            slice_positions: None,
        };
        grid.validate()?;
        Ok(grid)
    }

    /// This grid with a rectilinear k axis at `offsets` (mm along `direction.z_axis` from
    /// the origin; one per slice, the first 0, strictly increasing); `spacing[2]` becomes
    /// their mean step. Errors when the table does not fit the grid.
    pub fn with_slice_positions(self, offsets: &[f64]) -> Result<Grid, GridError> {
        if offsets.len() != self.dims[2] {
            return Err(GridError::BadSlicePositions(format!(
                "{} positions for {} slices",
                offsets.len(),
                self.dims[2]
            )));
        }
        let t = SlicePositions::new(offsets)?;
        let mut g = self;
        g.spacing[2] = t.mean_step();
        g.slice_positions = Some(t);
        Ok(g)
    }

    /// True when the k axis is uniform (no table of slice positions).
    pub fn is_uniform(&self) -> bool {
        self.slice_positions.is_none()
    }

    /// Checks the geometry: non-zero dims, finite positive spacing, finite non-singular
    /// direction, finite origin.
    pub fn validate(&self) -> Result<(), GridError> {
        for a in 0..3 {
            if self.dims[a] == 0 {
                return Err(GridError::ZeroDim {
                    axis: a,
                    dims: self.dims,
                });
            }
            let s = self.spacing[a];
            if !(s.is_finite() && s > 0.0) {
                return Err(GridError::BadSpacing { axis: a, value: s });
            }
        }
        let d = self.direction;
        let cols = d.to_cols_array_2d();
        let finite = cols.iter().flatten().all(|v| v.is_finite());
        if !finite || d.determinant().abs() < 1e-6 {
            return Err(GridError::BadDirection(cols));
        }
        if !self.origin.is_finite() {
            return Err(GridError::BadOrigin(self.origin.to_array()));
        }
        if let Some(t) = self.slice_positions {
            let mean = t.mean_step();
            if t.len() != self.dims[2] || (self.spacing[2] - mean).abs() > 1e-9 * mean {
                return Err(GridError::BadSlicePositions(format!(
                    "{} positions (mean step {mean} mm) for {} slices of spacing {} mm",
                    t.len(),
                    self.dims[2],
                    self.spacing[2]
                )));
            }
        }
        Ok(())
    }

    /// Total number of voxels (saturating).
    pub fn len(&self) -> usize {
        self.dims[0]
            .saturating_mul(self.dims[1])
            .saturating_mul(self.dims[2])
    }

    /// True when the grid holds no voxel.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Linear part of the index→world map: `direction * diag(spacing)` (on a rectilinear
    /// k axis, with the mean step: use [`Grid::to_world`] to map points).
    pub fn linear(&self) -> DMat3 {
        self.direction * DMat3::from_diagonal(DVec3::from_array(self.spacing))
    }

    /// Homogeneous index→world matrix (f64): voxel-centre index `(i, j, k)` → LPS mm. On a
    /// rectilinear k axis this is the mean-step affine, not the grid's map: code that maps
    /// points calls [`Grid::to_world`] / [`Grid::to_index`].
    pub fn index_to_world(&self) -> DMat4 {
        let l = self.linear();
        DMat4::from_cols(
            l.x_axis.extend(0.0),
            l.y_axis.extend(0.0),
            l.z_axis.extend(0.0),
            self.origin.extend(1.0),
        )
    }

    /// Inverse of [`Grid::index_to_world`].
    pub fn world_to_index(&self) -> DMat4 {
        self.index_to_world().inverse()
    }

    /// Maps a continuous index-space point to world (LPS mm): affine on a uniform grid,
    /// piecewise linear in k between the measured slice positions on a rectilinear one
    /// (see the module docs). The one index→world map every stage uses.
    pub fn to_world(&self, ijk: DVec3) -> DVec3 {
        match self.slice_positions {
            None => self.origin + self.linear() * ijk,
            Some(t) => {
                let l = self.linear();
                self.origin
                    + l.x_axis * ijk.x
                    + l.y_axis * ijk.y
                    + self.direction.z_axis * t.offset_at(ijk.z)
            }
        }
    }

    /// Maps a world point (LPS mm) to its continuous index-space position: the inverse of
    /// [`Grid::to_world`] (points beyond the end slices continue with the end steps).
    pub fn to_index(&self, p: DVec3) -> DVec3 {
        match self.slice_positions {
            None => self.linear().inverse() * (p - self.origin),
            Some(t) => {
                let l = self.linear();
                let m = DMat3::from_cols(l.x_axis, l.y_axis, self.direction.z_axis);
                let q = m.inverse() * (p - self.origin);
                DVec3::new(q.x, q.y, t.index_at(q.z))
            }
        }
    }

    /// Local distance between slices along the slice normal (mm) at index position `k`:
    /// [`Grid::slice_spacing`] on a uniform grid; on a rectilinear one the step of the cell
    /// holding `k`, interpolated between cell centres ([`SlicePositions::step_at`]: at
    /// `m + ½` the step from slice `m` to `m + 1`, on slice `m` the mean of its two steps).
    pub fn slice_spacing_at(&self, k: f64) -> f64 {
        match self.slice_positions {
            None => self.slice_spacing(),
            Some(t) => t.step_at(k) * self.direction.z_axis.dot(self.slice_normal()).abs(),
        }
    }

    /// Smallest distance between neighbouring slices along the normal, mm
    /// ([`Grid::slice_spacing`] on a uniform grid).
    pub fn min_slice_spacing(&self) -> f64 {
        match self.slice_positions {
            None => self.slice_spacing(),
            Some(t) => t.step_range().0 * self.direction.z_axis.dot(self.slice_normal()).abs(),
        }
    }

    /// Volume of one voxel in mm³ (|det| of the linear part; on a rectilinear k axis the
    /// mean voxel — [`Grid::voxel_volume_at`] gives slice k's).
    pub fn voxel_volume(&self) -> f64 {
        self.linear().determinant().abs()
    }

    /// Volume in mm³ of one voxel of slice `k`: [`Grid::voxel_volume`] on a uniform grid;
    /// on a rectilinear one the in-plane cell times the slice's thickness
    /// ([`SlicePositions::thickness`]).
    pub fn voxel_volume_at(&self, k: usize) -> f64 {
        match self.slice_positions {
            None => self.voxel_volume(),
            Some(t) => {
                let l = self.linear();
                DMat3::from_cols(l.x_axis, l.y_axis, self.direction.z_axis)
                    .determinant()
                    .abs()
                    * t.thickness(k)
            }
        }
    }

    /// Volume in mm³ of `per_slice[k]` voxels in each slice k (`count × voxel volume` on
    /// a uniform grid, summed slice by slice on a rectilinear one).
    pub fn volume_of_counts(&self, per_slice: &[usize]) -> f64 {
        match self.slice_positions {
            None => per_slice.iter().sum::<usize>() as f64 * self.voxel_volume(),
            Some(_) => per_slice
                .iter()
                .enumerate()
                .map(|(k, &c)| c as f64 * self.voxel_volume_at(k))
                .sum(),
        }
    }

    /// True when the index→world map reverses orientation (det < 0). Extractors flip
    /// their triangles' winding in that case so normals still point outward in world.
    pub fn is_left_handed(&self) -> bool {
        self.linear().determinant() < 0.0
    }

    /// Unit world direction of the slice normal: the stacking axis k as the acquisition
    /// sees it, i.e. `normalize(col_i × col_j)` oriented to agree with column k.
    pub fn slice_normal(&self) -> DVec3 {
        let n = self
            .direction
            .x_axis
            .cross(self.direction.y_axis)
            .normalize();
        if n.dot(self.direction.z_axis) < 0.0 {
            -n
        } else {
            n
        }
    }

    /// Distance between slices along the slice normal, in mm (on a rectilinear k axis the
    /// mean; [`Grid::slice_spacing_at`] gives the local one).
    pub fn slice_spacing(&self) -> f64 {
        (self.linear().z_axis.dot(self.slice_normal())).abs()
    }

    /// World position of the centre of the grid's index box (the mid-point between the
    /// first and last slice).
    pub fn centre(&self) -> DVec3 {
        let c = DVec3::new(
            (self.dims[0] as f64 - 1.0) * 0.5,
            (self.dims[1] as f64 - 1.0) * 0.5,
            (self.dims[2] as f64 - 1.0) * 0.5,
        );
        match self.slice_positions {
            None => self.to_world(c),
            Some(t) => {
                let mid = 0.5 * t.offsets()[t.len() - 1];
                self.to_world(DVec3::new(c.x, c.y, t.index_at(mid)))
            }
        }
    }
}

/// Samples of type `T` on a [`Grid`], stored in Fortran order (see the module docs).
#[derive(Debug, Clone)]
pub struct Volume<T> {
    /// The samples, shape `grid.dims`, Fortran (column-major) memory order.
    pub data: Array3<T>,
    /// The geometry.
    pub grid: Grid,
}

impl<T: Clone + Default> Volume<T> {
    /// A volume filled with `T::default()`.
    pub fn zeros(grid: Grid) -> Self {
        let data = Array3::from_elem(grid.dims.f(), T::default());
        Volume { data, grid }
    }
}

impl<T> Volume<T> {
    /// Wraps an existing Fortran-order flat buffer (`i` fastest). Panics (programmer error)
    /// if the length does not match the grid.
    pub fn from_fortran_vec(grid: Grid, values: Vec<T>) -> Self {
        assert_eq!(
            values.len(),
            grid.len(),
            "buffer length does not match grid dims"
        );
        let data = Array3::from_shape_vec(grid.dims.f(), values).expect("shape checked above");
        Volume { data, grid }
    }

    /// The samples as one flat slice in Fortran order (`i` fastest).
    ///
    /// Every volume built by medsurf is Fortran-ordered and contiguous; a volume built by
    /// hand in C order is reported as a programmer error.
    pub fn as_fortran_slice(&self) -> &[T] {
        assert!(
            is_fortran(&self.data),
            "Volume data must be contiguous in Fortran order"
        );
        self.data
            .as_slice_memory_order()
            .expect("Fortran-contiguous checked above")
    }

    /// Dims as `[nx, ny, nz]`.
    pub fn dims(&self) -> [usize; 3] {
        self.grid.dims
    }
}

impl<T: Sync> Volume<T> {
    /// Volume in mm³ of the voxels where `inside` holds, slice by slice
    /// ([`Grid::volume_of_counts`]: on a rectilinear k axis each slice's own voxel volume).
    pub fn volume_where(&self, inside: impl Fn(&T) -> bool + Sync) -> f64 {
        use rayon::prelude::*;
        let plane = self.grid.dims[0] * self.grid.dims[1];
        if plane == 0 {
            return 0.0;
        }
        let counts: Vec<usize> = self
            .as_fortran_slice()
            .par_chunks(plane)
            .map(|s| s.iter().filter(|v| inside(v)).count())
            .collect();
        self.grid.volume_of_counts(&counts)
    }
}

/// Largest voxel count [`Volume::resample_slices_linear`] and
/// [`Volume::resample_slices_nearest`] produce (as NIfTI's reader: 2³² voxels).
pub const MAX_RESAMPLED_VOXELS: u64 = 1 << 32;

impl Grid {
    /// The uniform grid with `step` mm between slices spanning the same first-to-last
    /// slice extent (origin, direction and in-plane geometry unchanged; the last slice at
    /// or before the old last one), and for each of its slices the continuous k index in
    /// `self` it samples.
    fn uniform_slices(&self, step: f64) -> Result<(Grid, Vec<f64>), GridError> {
        if !(step.is_finite() && step > 0.0) {
            return Err(GridError::BadSpacing {
                axis: 2,
                value: step,
            });
        }
        let extent = match self.slice_positions {
            None => (self.dims[2] - 1) as f64 * self.spacing[2],
            Some(t) => t.offsets()[t.len() - 1],
        };
        let n = (extent / step + 1e-9).floor() + 1.0;
        let voxels = n * (self.dims[0] * self.dims[1]) as f64;
        if voxels > MAX_RESAMPLED_VOXELS as f64 {
            return Err(GridError::BadSlicePositions(format!(
                "resampling {extent:.3} mm at {step} mm gives {n} slices ({voxels:.3e} voxels, \
                 more than {MAX_RESAMPLED_VOXELS})"
            )));
        }
        let n = n as usize;
        let mut g = *self;
        g.dims[2] = n;
        g.spacing[2] = step;
        g.slice_positions = None;
        let src = (0..n)
            .map(|k| {
                let t = k as f64 * step;
                match self.slice_positions {
                    None => t / self.spacing[2],
                    Some(p) => p.index_at(t).clamp(0.0, (self.dims[2] - 1) as f64),
                }
            })
            .collect();
        Ok((g, src))
    }
}

impl<T: Copy + Send + Sync> Volume<T> {
    /// This volume on a uniform k axis of `step` mm ([`Grid`]'s first-to-last slice
    /// extent), each new slice a copy of the nearest old slice (labels, masks). Errors for
    /// a step that is not > 0 or a result over [`MAX_RESAMPLED_VOXELS`].
    pub fn resample_slices_nearest(&self, step: f64) -> Result<Volume<T>, GridError> {
        let (g, src) = self.grid.uniform_slices(step)?;
        let plane = g.dims[0] * g.dims[1];
        let old = self.as_fortran_slice();
        let last = self.grid.dims[2] - 1;
        let mut data = Vec::with_capacity(g.len());
        for s in src {
            let k = (s.round() as usize).min(last);
            data.extend_from_slice(&old[k * plane..(k + 1) * plane]);
        }
        Ok(Volume::from_fortran_vec(g, data))
    }
}

impl Volume<f32> {
    /// This volume on a uniform k axis of `step` mm, linearly interpolated along k between
    /// the two old slices around each new one (intensities). Errors as
    /// [`Volume::resample_slices_nearest`].
    pub fn resample_slices_linear(&self, step: f64) -> Result<Volume<f32>, GridError> {
        use rayon::prelude::*;
        let (g, src) = self.grid.uniform_slices(step)?;
        let plane = g.dims[0] * g.dims[1];
        let old = self.as_fortran_slice();
        let last = self.grid.dims[2] - 1;
        let mut data = vec![0f32; g.len()];
        data.par_chunks_mut(plane)
            .zip(src.par_iter())
            .for_each(|(out, &s)| {
                let m = (s.floor() as usize).min(last.saturating_sub(1));
                let f = if last == 0 {
                    0.0
                } else {
                    (s - m as f64) as f32
                };
                let a = &old[m * plane..(m + 1) * plane];
                let b = &old[(m + 1).min(last) * plane..((m + 1).min(last) + 1) * plane];
                for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
                    *o = x + f * (y - x);
                }
            });
        Ok(Volume::from_fortran_vec(g, data))
    }
}

fn is_fortran<T>(a: &Array3<T>) -> bool {
    let s = a.strides();
    let d = a.shape();
    s[0] == 1 && s[1] as usize == d[0] && s[2] as usize == d[0] * d[1]
}

/// One entry of a label table.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LabelInfo {
    /// The voxel value.
    pub value: u16,
    /// Human-readable name (e.g. "liver").
    pub name: String,
    /// Display colour, RGB in [0, 1], when the source has one.
    pub color: Option<[f32; 3]>,
}

/// A label map: `u16` labels (0 = background) plus an optional table of names and colours.
#[derive(Debug, Clone)]
pub struct LabelMap {
    /// The labels.
    pub volume: Volume<u16>,
    /// Names and colours per label value, when known. Labels absent here are named `label_N`.
    pub table: Vec<LabelInfo>,
}

impl LabelMap {
    /// Wraps a label volume with an empty table.
    pub fn new(volume: Volume<u16>) -> Self {
        LabelMap {
            volume,
            table: Vec::new(),
        }
    }

    /// Sorted distinct non-zero labels with their voxel counts (parallel over blocks).
    pub fn label_counts(&self) -> Vec<(u16, usize)> {
        use rayon::prelude::*;
        let counts = self
            .volume
            .as_fortran_slice()
            .par_chunks(1 << 20)
            .fold(
                || vec![0usize; 65536],
                |mut c, block| {
                    for &v in block {
                        c[v as usize] += 1;
                    }
                    c
                },
            )
            .reduce(
                || vec![0usize; 65536],
                |mut a, b| {
                    a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                    a
                },
            );
        counts
            .iter()
            .enumerate()
            .skip(1)
            .filter(|(_, &c)| c > 0)
            .map(|(l, &c)| (l as u16, c))
            .collect()
    }

    /// Name of a label: from the table, else `label_N`.
    pub fn name_of(&self, label: u16) -> String {
        self.table
            .iter()
            .find(|e| e.value == label)
            .map(|e| e.name.clone())
            .unwrap_or_else(|| format!("label_{label}"))
    }

    /// Names labels (`value → name`), replacing the names the table has and adding the
    /// values it lacks (a batch case's label names file, the Python `names=`).
    pub fn set_names(&mut self, names: &std::collections::BTreeMap<u16, String>) {
        for (&value, name) in names {
            match self.table.iter_mut().find(|e| e.value == value) {
                Some(e) => e.name = name.clone(),
                None => self.table.push(LabelInfo {
                    value,
                    name: name.clone(),
                    color: None,
                }),
            }
        }
    }

    /// A binary mask (1 where the label equals `label`) on the same grid.
    pub fn mask_of(&self, label: u16) -> Volume<u8> {
        let mut m = Volume::from_fortran_vec(self.volume.grid, vec![0u8; self.volume.grid.len()]);
        self.mask_into(label, &mut m);
        m
    }

    /// Fills `mask` (same grid) with 1 where the label equals `label`, else 0: reusing one
    /// buffer across the labels of a big case saves an allocation and its page faults per
    /// label.
    pub fn mask_into(&self, label: u16, mask: &mut Volume<u8>) {
        use rayon::prelude::*;
        assert_eq!(mask.grid.dims, self.volume.grid.dims, "mask grid differs");
        let src = self.volume.as_fortran_slice();
        let dst = mask
            .data
            .as_slice_memory_order_mut()
            .expect("contiguous mask");
        dst.par_chunks_mut(1 << 20)
            .zip(src.par_chunks(1 << 20))
            .for_each(|(d, s)| {
                for (d, &v) in d.iter_mut().zip(s) {
                    *d = (v == label) as u8;
                }
            });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_to_world_maps_centres() {
        let mut g = Grid::new([4, 5, 6], [0.5, 2.0, 3.0], DVec3::new(10.0, -20.0, 5.0));
        g.direction = DMat3::from_cols(DVec3::Y, -DVec3::X, DVec3::Z);
        let p = g.to_world(DVec3::new(1.0, 1.0, 1.0));
        assert!((p - DVec3::new(10.0 - 2.0, -20.0 + 0.5, 8.0)).length() < 1e-12);
        let m = g.index_to_world();
        let q = m.transform_point3(DVec3::new(1.0, 1.0, 1.0));
        assert!((p - q).length() < 1e-12);
        assert!((g.voxel_volume() - 3.0).abs() < 1e-12);
        assert!((g.slice_spacing() - 3.0).abs() < 1e-12);
    }

    #[test]
    fn validate_rejects_bad_geometry() {
        let mut g = Grid::new([2, 2, 2], [1.0, 1.0, 1.0], DVec3::ZERO);
        assert!(g.validate().is_ok());
        g.spacing[1] = f64::NAN;
        assert!(matches!(
            g.validate(),
            Err(GridError::BadSpacing { axis: 1, .. })
        ));
        g.spacing[1] = 1.0;
        g.direction = DMat3::from_cols(DVec3::X, DVec3::X, DVec3::Z);
        assert!(matches!(g.validate(), Err(GridError::BadDirection(_))));
    }

    /// Slices at 0, 1, 2, 4, 7, 8 mm along an oblique k direction.
    fn rectilinear() -> Grid {
        let mut g = Grid::new([3, 2, 6], [0.5, 0.8, 1.0], DVec3::new(5.0, -3.0, 10.0));
        g.direction = DMat3::from_axis_angle(DVec3::new(1.0, 2.0, 2.0).normalize(), 0.5);
        g.with_slice_positions(&[0.0, 1.0, 2.0, 4.0, 7.0, 8.0])
            .unwrap()
    }

    #[test]
    fn rectilinear_axis_maps_slices_to_their_positions_and_back() {
        let g = rectilinear();
        g.validate().unwrap();
        assert!((g.spacing[2] - 1.6).abs() < 1e-12);
        let dz = g.direction.z_axis;
        for (k, t) in [0.0, 1.0, 2.0, 4.0, 7.0, 8.0].iter().enumerate() {
            let p = g.to_world(DVec3::new(1.0, 1.0, k as f64));
            let want = g.origin + g.linear().x_axis + g.linear().y_axis + dz * *t;
            assert!((p - want).length() < 1e-12, "slice {k}");
        }
        // Between slices 3 (4 mm) and 4 (7 mm): linear; beyond the ends: the end steps.
        let mid = g.to_world(DVec3::new(0.0, 0.0, 3.5));
        assert!((mid - (g.origin + dz * 5.5)).length() < 1e-12);
        assert!((g.to_world(DVec3::new(0.0, 0.0, -0.5)) - (g.origin - dz * 0.5)).length() < 1e-12);
        assert!((g.to_world(DVec3::new(0.0, 0.0, 6.0)) - (g.origin + dz * 9.0)).length() < 1e-12);
        for ijk in [
            DVec3::new(0.3, 1.7, 2.9),
            DVec3::new(-1.0, 0.0, -1.0),
            DVec3::new(2.0, 1.0, 5.5),
            DVec3::new(1.0, 1.0, 6.0),
        ] {
            let back = g.to_index(g.to_world(ijk));
            assert!((back - ijk).length() < 1e-9, "{ijk} -> {back}");
        }
        // Local spacing: at a cell centre its step, on a slice the mean of its two steps.
        let along = dz.dot(g.slice_normal()).abs();
        assert!((g.slice_spacing_at(3.5) - 3.0 * along).abs() < 1e-12);
        assert!((g.slice_spacing_at(3.0) - 2.5 * along).abs() < 1e-12);
        assert!((g.slice_spacing_at(-4.0) - along).abs() < 1e-12);
        assert!((g.min_slice_spacing() - along).abs() < 1e-12);
        // Voxel volumes: thickness 1, 1, 1.5, 2.5, 2, 1 mm; they add up to the cuberille
        // extent (from -0.5 to 8.5 mm).
        let cell = g.voxel_volume_at(0);
        let total = g.volume_of_counts(&[1; 6]);
        assert!(
            (total - 9.0 * cell).abs() < 1e-9,
            "{total} vs {}",
            9.0 * cell
        );
        assert!((g.voxel_volume_at(3) - 2.5 * cell).abs() < 1e-12);
    }

    #[test]
    fn uniform_grid_maps_as_the_affine_matrix() {
        let mut g = Grid::new([4, 5, 6], [0.5, 2.0, 3.0], DVec3::new(10.0, -20.0, 5.0));
        g.direction = DMat3::from_axis_angle(DVec3::new(3.0, 1.0, 2.0).normalize(), 0.7);
        let m = g.index_to_world();
        let ijk = DVec3::new(1.25, -0.5, 4.5);
        // Bit for bit the expression the extractors always used.
        assert_eq!(g.to_world(ijk), g.origin + g.linear() * ijk);
        assert!((m.transform_point3(ijk) - g.to_world(ijk)).length() < 1e-12);
        assert!((g.to_index(g.to_world(ijk)) - ijk).length() < 1e-12);
        assert_eq!(g.slice_spacing_at(2.3), g.slice_spacing());
        assert_eq!(g.volume_of_counts(&[2, 3]), 5.0 * g.voxel_volume());
    }

    #[test]
    fn slice_tables_are_checked_and_shared() {
        let g = Grid::new([2, 2, 3], [1.0; 3], DVec3::ZERO);
        assert!(g.with_slice_positions(&[0.0, 1.0]).is_err());
        assert!(g.with_slice_positions(&[0.0, 2.0, 2.0]).is_err());
        assert!(g.with_slice_positions(&[0.5, 1.0, 2.0]).is_err());
        assert!(g.with_slice_positions(&[0.0, f64::NAN, 2.0]).is_err());
        let a = g.with_slice_positions(&[0.0, 1.0, 3.0]).unwrap();
        let b = g.with_slice_positions(&[0.0, 1.0, 3.0]).unwrap();
        let (ta, tb) = (a.slice_positions.unwrap(), b.slice_positions.unwrap());
        assert!(std::ptr::eq(ta.offsets(), tb.offsets()), "interned once");
        assert_eq!(a, b);
        let mut c = a;
        c.spacing[2] = 1.0;
        assert!(matches!(c.validate(), Err(GridError::BadSlicePositions(_))));
    }

    #[test]
    fn resampling_a_rectilinear_axis() {
        let g = rectilinear();
        let plane = 6;
        // Value = the slice's offset in mm: linear resampling reproduces the offset.
        let t = [0.0f32, 1.0, 2.0, 4.0, 7.0, 8.0];
        let v: Vec<f32> = t.iter().flat_map(|&x| [x; 6]).collect();
        let vol = Volume::from_fortran_vec(g, v);
        let r = vol.resample_slices_linear(0.5).unwrap();
        assert!(r.grid.is_uniform());
        assert_eq!(r.grid.dims[2], 17);
        for k in 0..17 {
            let x = r.as_fortran_slice()[k * plane];
            assert!((x - 0.5 * k as f32).abs() < 1e-5, "slice {k}: {x}");
            let w = r.grid.to_world(DVec3::new(0.0, 0.0, k as f64));
            let back = g.to_index(w);
            assert!((g.to_world(back) - w).length() < 1e-9);
        }
        let n = vol.resample_slices_nearest(3.0).unwrap();
        let firsts: Vec<f32> = (0..n.grid.dims[2])
            .map(|k| n.as_fortran_slice()[k * plane])
            .collect();
        // New slices at 0, 3 and 6 mm: 3 mm is as far from 2 as from 4 (index 2.5, rounded up).
        assert_eq!(firsts, vec![0.0, 4.0, 7.0]);
        assert!(vol.resample_slices_linear(0.0).is_err());
        assert!(vol.resample_slices_linear(1e-9).is_err());
    }

    #[test]
    fn fortran_order_layout() {
        let g = Grid::new([2, 3, 4], [1.0; 3], DVec3::ZERO);
        let v = Volume::from_fortran_vec(g, (0..24u16).collect());
        assert_eq!(v.data[[1, 0, 0]], 1);
        assert_eq!(v.data[[0, 1, 0]], 2);
        assert_eq!(v.data[[0, 0, 1]], 6);
        assert_eq!(v.as_fortran_slice()[7], 7);
    }
}
