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
//! - `index_to_world` maps the *centre* of voxel `(i, j, k)` to world:
//!   `p = origin + direction * diag(spacing) * (i, j, k)`.

use glam::{DMat3, DMat4, DVec3};
use ndarray::{Array3, ShapeBuilder};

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
}

impl Grid {
    /// An axis-aligned grid (identity direction).
    pub fn new(dims: [usize; 3], spacing: [f64; 3], origin: DVec3) -> Self {
        Grid {
            dims,
            spacing,
            origin,
            direction: DMat3::IDENTITY,
        }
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

    /// Linear part of the index→world map: `direction * diag(spacing)`.
    pub fn linear(&self) -> DMat3 {
        self.direction * DMat3::from_diagonal(DVec3::from_array(self.spacing))
    }

    /// Homogeneous index→world matrix (f64): voxel-centre index `(i, j, k)` → LPS mm.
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

    /// Maps a continuous index to world (LPS mm).
    pub fn to_world(&self, ijk: DVec3) -> DVec3 {
        self.origin + self.linear() * ijk
    }

    /// Volume of one voxel in mm³ (|det| of the linear part).
    pub fn voxel_volume(&self) -> f64 {
        self.linear().determinant().abs()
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

    /// Distance between slices along the slice normal, in mm.
    pub fn slice_spacing(&self) -> f64 {
        (self.linear().z_axis.dot(self.slice_normal())).abs()
    }

    /// World position of the centroid of the grid's voxel centres.
    pub fn centre(&self) -> DVec3 {
        let c = DVec3::new(
            (self.dims[0] as f64 - 1.0) * 0.5,
            (self.dims[1] as f64 - 1.0) * 0.5,
            (self.dims[2] as f64 - 1.0) * 0.5,
        );
        self.to_world(c)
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
