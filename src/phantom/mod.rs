//! Synthetic phantoms with analytic ground truth.
//!
//! A phantom is a grid plus an ordered list of labelled primitive solids (sphere,
//! ellipsoid, torus, box, capsule, ellipsoidal shell, and the generated "blobs" and
//! "atlas" kinds), defined in a readable TOML file
//! (`phantoms/*.toml`, embedded in the binary; any other `.toml` path loads too — the
//! format is documented in `docs/phantoms.md`).
//!
//! # Built-in phantoms and what they test
//!
//! | name | purpose |
//! |------|---------|
//! | `sphere` | r 20 mm, 1 mm isotropic: volume/area convergence, the basic Hausdorff bound |
//! | `sphere-aniso` | 0.8 × 0.8 × 3 mm voxels: anisotropic spacing handling |
//! | `sphere-oblique` | rotated (30° about a non-axis direction), anisotropic, far from the world origin: world placement, direction/axis-order bugs |
//! | `torus` | genus 1 (Euler 0), tilted axis: topology preservation |
//! | `two-spheres` | labels 1 and 2 whose surfaces are exactly 2 mm apart: multi-label, gaps |
//! | `three-labels` | three boxes sharing faces: touching labels, sharp edges |
//! | `vessel-tree` | a capsule union (a Y plus a second bifurcation, radii 1.5–4 mm, 0.5 mm voxels): thin tubular structures, union truth |
//! | `vessel-thin`, `vessel-ring`, `vessel-kissing`, `vessel-noisy` | vessels as segmentations give them (issue 20): thin branches on an oblique 0.45 mm grid, a ring with inflows and outflows (genus 1), two tubes touching over 10 mm, a tree with 5 % of its boundary voxels flipped |
//! | `blobs-256`, `blobs-512` | a few hundred random spheres/ellipsoids in 256³ / 512³ label volumes: benchmarks |
//! | `islands` | a main body plus detached spheres and edge-/corner-touching blocks: connected-component filtering (6/18/26) |
//! | `thin-shell` | a closed spheroidal shell 2.36–3.65 voxels thick along its normal on a 1 × 1 × 2.5 mm grid: thin plates, holes |
//! | `atlas-like` | 121 labels tiling a brain-sized ellipsoid at 1 mm (touching cells, 1 and 2 mm sulci, thin capsules and plates): scale |
//! | `atlas-large` | the same recipe at TotalSegmentator size (512 × 512 × 400, 0.8 × 0.8 × 1.5 mm): benchmarks |
//!
//! # The truth contract
//!
//! - **Painting order.** Shapes are closed sets, applied in file order: a point's label is
//!   the label of the *last* listed shape that contains it (0 if none). A label-0 shape
//!   paints background over what came before it (a sulcus) and is no label of its own.
//!   [`Phantom::voxelise`] applies this to voxel centres, [`Phantom::exact_volume`]
//!   integrates exactly this region.
//! - **Volume.** [`Phantom::exact_volume`] is analytic (sum of closed-form primitive
//!   volumes) when the label's shapes are pairwise disjoint (disjoint bounding boxes) and
//!   no later shape of another label overlaps them; otherwise it is computed by adaptive
//!   quadrature of exact chord lengths (see `integrate.rs`) with relative error ≤ the
//!   phantom's `volume_rel_tol` (default [`UNION_VOLUME_REL_TOL`]; measured ≤ 1.2e-6 at
//!   the default in the tests); in phantoms with an `atlas` entry it is decomposed by
//!   last painter where later shapes lie inside earlier ones (cells in the ellipsoid).
//! - **Signed distance.** [`Phantom::sdf`] of a label is the minimum of its shapes' exact
//!   signed distances, i.e. the SDF of the *union of the label's own shapes* (overrides by
//!   later shapes of other labels are ignored; the built-ins other than `blobs-*` have no
//!   such overlaps). Outside the union (value > 0) it is the exact Euclidean distance to
//!   the union. Inside (value < 0) its magnitude is the depth inside the deepest
//!   containing shape, a *lower bound* on the true depth `t`: `−t ≤ sdf ≤ 0`; it equals
//!   the true depth where that shape's nearest boundary point is not covered by another
//!   shape of the label — in particular everywhere when the label is a single shape or
//!   disjoint shapes. Every primitive's SDF is exact (the ellipsoid by Eberly's root
//!   solve), so single-shape labels have an exact SDF everywhere.
//! - **Surface samples.** [`Phantom::surface_samples`] returns points exactly on each
//!   shape's boundary, dropping those strictly inside another shape of the same label: the
//!   result lies on the boundary of the union (the truth → mesh direction of Hausdorff).
//! - **World frame.** Everything is in LPS millimetres; the grid maps voxel-centre index
//!   `(i, j, k)` to `origin + direction · diag(spacing) · (i, j, k)`.

mod atlas;
mod integrate;
mod shapes;
mod spec;

pub use shapes::Shape;

use crate::error::{Error, Result};
use crate::volume::{Grid, LabelInfo, LabelMap, Volume};
use glam::DVec3;
use rayon::prelude::*;
use std::collections::BTreeMap;

/// Documented bound on the relative error of [`Phantom::exact_volume`] when it is not
/// analytic (unions of overlapping shapes, painted overrides).
pub const UNION_VOLUME_REL_TOL: f64 = 1e-5;

/// Built-in definitions, embedded at compile time.
const BUILTIN: &[(&str, &str)] = &[
    ("sphere", include_str!("../../phantoms/sphere.toml")),
    (
        "sphere-aniso",
        include_str!("../../phantoms/sphere-aniso.toml"),
    ),
    (
        "sphere-oblique",
        include_str!("../../phantoms/sphere-oblique.toml"),
    ),
    ("torus", include_str!("../../phantoms/torus.toml")),
    (
        "two-spheres",
        include_str!("../../phantoms/two-spheres.toml"),
    ),
    (
        "three-labels",
        include_str!("../../phantoms/three-labels.toml"),
    ),
    (
        "vessel-tree",
        include_str!("../../phantoms/vessel-tree.toml"),
    ),
    ("vessel-y", include_str!("../../phantoms/vessel-y.toml")),
    (
        "vessel-cross",
        include_str!("../../phantoms/vessel-cross.toml"),
    ),
    (
        "vessel-thin",
        include_str!("../../phantoms/vessel-thin.toml"),
    ),
    (
        "vessel-ring",
        include_str!("../../phantoms/vessel-ring.toml"),
    ),
    (
        "vessel-kissing",
        include_str!("../../phantoms/vessel-kissing.toml"),
    ),
    (
        "vessel-noisy",
        include_str!("../../phantoms/vessel-noisy.toml"),
    ),
    ("blobs-256", include_str!("../../phantoms/blobs-256.toml")),
    ("blobs-512", include_str!("../../phantoms/blobs-512.toml")),
    ("islands", include_str!("../../phantoms/islands.toml")),
    ("thin-shell", include_str!("../../phantoms/thin-shell.toml")),
    ("atlas-like", include_str!("../../phantoms/atlas-like.toml")),
    (
        "atlas-large",
        include_str!("../../phantoms/atlas-large.toml"),
    ),
];

/// How [`Phantom::exact_volume`] obtains a label's volume.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VolumeMethod {
    /// Closed-form sum over disjoint primitives (exact to rounding).
    Analytic,
    /// Adaptive quadrature of exact chord lengths (relative error ≤ [`UNION_VOLUME_REL_TOL`]).
    Integrated,
}

/// Parameters of [`Phantom::intensity`] (the `[intensity]` table of a definition).
#[derive(Debug, Clone, PartialEq)]
pub struct IntensityParams {
    /// Value of a voxel fully inside the label (default 1).
    pub inside: f64,
    /// Value of a voxel fully outside (default 0).
    pub outside: f64,
    /// Standard deviation of additive Gaussian noise (default 0 = none).
    pub noise_sigma: f64,
    /// Noise seed (default 0); the noise of a voxel depends only on the seed and its index.
    pub seed: u64,
    /// Sub-samples per axis for the partial-volume fraction (default 4 → 64 per voxel).
    pub supersample: usize,
}

/// Label noise applied by [`Phantom::voxelise`] (the `[mask_noise]` table of a
/// definition): a corrupted segmentation of the same truth, as a noisy threshold or a
/// hand-drawn mask gives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MaskNoise {
    /// Probability that a boundary voxel (one with a 6-neighbour of another label, in
    /// the clean map) takes the label of one of those neighbours, chosen at random: for
    /// a binary mask, a surface voxel flipped in or out (single-voxel bumps and dents).
    pub flip: f64,
    /// Seed; the decision for a voxel depends only on the seed and its index.
    pub seed: u64,
}

/// A phantom: a grid and labelled shapes with analytic truth (see the module docs).
#[derive(Debug, Clone)]
pub struct Phantom {
    /// Name (the built-in name, or the `name` field of a file).
    pub name: String,
    /// One-line description of what the phantom is for.
    pub description: String,
    /// The voxel grid (world LPS mm).
    pub grid: Grid,
    /// Intensity-image parameters.
    pub intensity_params: IntensityParams,
    /// Contracted relative error of [`Phantom::exact_volume`] where it integrates (the
    /// `[truth] volume_rel_tol` of the definition, default [`UNION_VOLUME_REL_TOL`]).
    pub volume_rel_tol: f64,
    /// Label names and colours from the definition.
    pub table: Vec<LabelInfo>,
    /// The shapes in painting order, with their labels (label 0 paints background).
    pub shapes: Vec<(u16, Shape)>,
    /// Label noise on the voxelised map (`None`: the clean painting). The truth (SDF,
    /// volume, surface samples) stays that of the shapes.
    pub mask_noise: Option<MaskNoise>,
    by_label: BTreeMap<u16, Vec<usize>>,
    gap_cells: Vec<atlas::GapCell>,
    /// Whether the definition has an `atlas` entry ([`Phantom::exact_volume`] decomposes
    /// by last painter only then).
    has_atlas: bool,
}

/// A sulcus of a generated atlas: `label` (a gap cell) was painted after a background
/// ball that cleared everything within `width_mm` of it, so the regions painted with
/// `label` and with `other` (painted before it) are at least `width_mm` apart, and
/// exactly that where the sulcus survives (see [`Phantom::gaps`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gap {
    /// The gap cell (painted later).
    pub label: u16,
    /// A label painted before the gap cell and bordering its sulcus.
    pub other: u16,
    /// The sulcus width (mm): the exact minimum distance between the two painted regions.
    pub width_mm: f64,
    /// How many of the probing rays (about the smallest voxel spacing apart on
    /// the cell's sphere) cross an intact sulcus from `label` into `other`: where the
    /// distance `width_mm` is attained.
    pub rays: usize,
}

/// Built-in phantoms as `(name, description)`, in a fixed order.
pub fn list() -> Vec<(String, String)> {
    BUILTIN
        .iter()
        .map(|(name, text)| {
            let desc = spec::parse(text, name)
                .map(|p| p.description)
                .unwrap_or_default();
            (name.to_string(), desc)
        })
        .collect()
}

/// Loads a built-in phantom by name, or a definition file by path (`.toml`).
/// An unknown name is an [`Error::Phantom`] that lists the built-in names.
pub fn load(name_or_path: &str) -> Result<Phantom> {
    if let Some((_, text)) = BUILTIN.iter().find(|(n, _)| *n == name_or_path) {
        return from_toml(text, name_or_path);
    }
    let path = std::path::Path::new(name_or_path);
    if name_or_path.ends_with(".toml") || path.is_file() {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        return from_toml(&text, name_or_path);
    }
    let names: Vec<&str> = BUILTIN.iter().map(|(n, _)| *n).collect();
    Err(Error::Phantom {
        name: name_or_path.to_string(),
        message: format!(
            "unknown phantom; built-in phantoms: {} (or give a .toml path)",
            names.join(", ")
        ),
    })
}

/// Parses a phantom definition from TOML text; `source` names it in error messages.
pub fn from_toml(text: &str, source: &str) -> Result<Phantom> {
    let p = spec::parse(text, source)?;
    let mut by_label: BTreeMap<u16, Vec<usize>> = BTreeMap::new();
    for (i, (l, _)) in p.shapes.iter().enumerate() {
        // Label 0 shapes paint background: they cut other labels but are no label.
        if *l != 0 {
            by_label.entry(*l).or_default().push(i);
        }
    }
    let ip = p.intensity;
    Ok(Phantom {
        name: p.name,
        description: p.description,
        grid: p.grid,
        volume_rel_tol: p.volume_rel_tol,
        intensity_params: IntensityParams {
            inside: ip.inside,
            outside: ip.outside,
            noise_sigma: ip.noise_sigma,
            seed: ip.seed,
            supersample: ip.supersample,
        },
        table: p.table,
        shapes: p.shapes,
        mask_noise: p.mask_noise.map(|n| MaskNoise {
            flip: n.flip,
            seed: n.seed,
        }),
        by_label,
        gap_cells: p.gap_cells,
        has_atlas: p.has_atlas,
    })
}

/// The region painted with one label: shapes are painted in definition order, so it is
/// `∪ᵢ (Sᵢ ∖ ∪ⱼ Sⱼ)` over the label's shapes `i` and the shapes `j` of other labels painted
/// after `i` (its cutters).
pub struct PaintedRegion<'a> {
    phantom: &'a Phantom,
    label: u16,
    /// Each shape of the label with its cutters.
    parts: Vec<(usize, Vec<usize>)>,
}

impl PaintedRegion<'_> {
    /// Signed distance (mm, negative inside) to the painted region, evaluated as
    /// `minᵢ max(dᵢ, −minⱼ dⱼ)`: the sign and the zero set are exact; the value is
    /// [`Phantom::sdf`]'s where no cutter meets the label's shapes, and a lower bound of the
    /// distance near the curves where a cut meets a shape. `+∞` for an absent label.
    pub fn sdf(&self, p: DVec3) -> f64 {
        if self.parts.iter().all(|(_, c)| c.is_empty()) {
            return self.phantom.sdf(self.label, p);
        }
        let sh = &self.phantom.shapes;
        // Part i's value max(dᵢ, −cᵢ) is ≥ dᵢ ≥ loᵢ: exact values in increasing lower
        // bound, stopping once no bound can beat the best (as `Phantom::sdf`).
        let mut lo: Vec<(f64, usize)> = self
            .parts
            .iter()
            .enumerate()
            .map(|(n, (i, _))| (sh[*i].1.sdf_bounds(p).0, n))
            .collect();
        lo.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        let mut best = f64::INFINITY;
        for (l, n) in lo {
            if l >= best {
                break;
            }
            let (i, cut) = &self.parts[n];
            let d = sh[*i].1.sdf(p);
            // max(d, −c) with c = min_j d_j only depends on the cutters with d_j < −d:
            // c' = min(−d, min_j d_j) gives the same value. Cheap upper bounds first, then
            // exact values only for cutters whose lower bound can beat the running c'.
            let bounds: Vec<(f64, f64)> = cut.iter().map(|&j| sh[j].1.sdf_bounds(p)).collect();
            let mut c = bounds.iter().fold(-d, |m, b| m.min(b.1));
            for (&j, &(lo, _)) in cut.iter().zip(&bounds) {
                if lo < c {
                    c = c.min(sh[j].1.sdf(p));
                }
            }
            best = best.min(d.max(-c));
        }
        best
    }
}

/// Inclusive voxel index ranges `[i0, i1, j0, j1, k0, k1]`; `None` when outside the grid.
type IndexBox = Option<[usize; 6]>;

impl Phantom {
    /// Sorted distinct labels used by the shapes (never 0: label-0 shapes paint
    /// background).
    pub fn labels(&self) -> Vec<u16> {
        self.by_label.keys().copied().collect()
    }

    /// Name of a label: from the definition's `[[labels]]` table, else `label_N`.
    pub fn label_name(&self, label: u16) -> String {
        self.table
            .iter()
            .find(|e| e.value == label)
            .map(|e| e.name.clone())
            .unwrap_or_else(|| format!("label_{label}"))
    }

    fn own(&self, label: u16) -> &[usize] {
        self.by_label.get(&label).map_or(&[], |v| v.as_slice())
    }

    /// How [`Phantom::exact_volume`] computes this label's volume.
    pub fn volume_method(&self, label: u16) -> VolumeMethod {
        let own = self.own(label);
        let boxes: Vec<_> = self.shapes.iter().map(|(_, s)| s.aabb()).collect();
        let overlap = |a: usize, b: usize| {
            let ((a0, a1), (b0, b1)) = (boxes[a], boxes[b]);
            a1.x > b0.x && b1.x > a0.x && a1.y > b0.y && b1.y > a0.y && a1.z > b0.z && b1.z > a0.z
        };
        for (n, &i) in own.iter().enumerate() {
            if own[n + 1..].iter().any(|&j| overlap(i, j)) {
                return VolumeMethod::Integrated;
            }
            if (i + 1..self.shapes.len()).any(|j| self.shapes[j].0 != label && overlap(i, j)) {
                return VolumeMethod::Integrated;
            }
        }
        VolumeMethod::Analytic
    }

    /// Exact volume (mm³) of the region painted with `label` (see the module docs):
    /// analytic for disjoint primitives, else adaptive quadrature of exact chords with
    /// relative error ≤ [`Phantom::volume_rel_tol`] (default [`UNION_VOLUME_REL_TOL`]),
    /// decomposed by last painter where it can be in atlas phantoms. 0 for an absent label.
    pub fn exact_volume(&self, label: u16) -> f64 {
        match self.volume_method(label) {
            VolumeMethod::Analytic => self
                .own(label)
                .iter()
                .map(|&i| self.shapes[i].1.volume())
                .sum(),
            // The decomposition is for generated atlases (later shapes generated inside
            // earlier ones); other phantoms keep the plain quadrature, so their recorded
            // truth (tests/bit_identity.rs) does not move by rounding.
            VolumeMethod::Integrated if self.has_atlas => {
                integrate::decomposed_volume(&self.shapes, label, self.quadrature_tol())
            }
            VolumeMethod::Integrated => self.integrated_volume(label),
        }
    }

    /// The quadrature of [`Phantom::exact_volume`], forced even where a closed form exists
    /// (for validating the integrator against formulas), over the label's whole region
    /// (no decomposition by last painter).
    pub fn integrated_volume(&self, label: u16) -> f64 {
        integrate::painted_volume(&self.shapes, label, self.quadrature_tol())
    }

    /// The quadrature's internal refinement target: 1/100 of the contracted error. At the
    /// default contract it is the literal 1e-7 the quadrature always used (1e-5 / 100 is
    /// one ulp above it), so the truth of phantoms without `[truth]` stays bit for bit.
    fn quadrature_tol(&self) -> f64 {
        if self.volume_rel_tol == UNION_VOLUME_REL_TOL {
            1e-7
        } else {
            self.volume_rel_tol / integrate::CONTRACT_MARGIN
        }
    }

    /// Analytic centroid of the label's solid when its volume is analytic (disjoint
    /// primitives, each centrally symmetric: the volume-weighted mean of their centres);
    /// `None` otherwise or for an absent label.
    pub fn exact_centroid(&self, label: u16) -> Option<DVec3> {
        let own = self.own(label);
        if own.is_empty() || self.volume_method(label) != VolumeMethod::Analytic {
            return None;
        }
        let (mut c, mut v) = (DVec3::ZERO, 0.0);
        for &i in own {
            let s = &self.shapes[i].1;
            c += s.centroid() * s.volume();
            v += s.volume();
        }
        Some(c / v)
    }

    /// Signed distance (mm, negative inside) from world point `p` to the union of the
    /// label's shapes: exact outside, a bound inside where shapes overlap — precisely as
    /// stated in the module docs. `+∞` for an absent label.
    pub fn sdf(&self, label: u16, p: DVec3) -> f64 {
        let own = self.own(label);
        let mut best = f64::INFINITY;
        // Cheap bounds first, exact values only for shapes that can beat the best bound.
        let mut bounds: Vec<(f64, usize)> = Vec::with_capacity(own.len());
        for &i in own {
            let (lo, hi) = self.shapes[i].1.sdf_bounds(p);
            best = best.min(hi);
            bounds.push((lo, i));
        }
        for (lo, i) in bounds {
            if lo < best {
                best = best.min(self.shapes[i].1.sdf(p));
            }
        }
        best
    }

    /// Points on the true boundary of the label (the union of its shapes), roughly
    /// `spacing_mm` apart: each shape's surface samples, minus those strictly inside
    /// (deeper than 1e-9 mm) another shape of the same label. Deterministic order.
    pub fn surface_samples(&self, label: u16, spacing_mm: f64) -> Vec<DVec3> {
        assert!(spacing_mm > 0.0, "spacing must be > 0");
        let own = self.own(label);
        let boxes: Vec<_> = own.iter().map(|&i| self.shapes[i].1.aabb()).collect();
        let per: Vec<Vec<DVec3>> = own
            .par_iter()
            .enumerate()
            .map(|(n, &i)| {
                let mut pts = self.shapes[i].1.surface_samples(spacing_mm);
                pts.retain(|&p| {
                    own.iter().enumerate().all(|(m, &j)| {
                        let (a, b) = boxes[m];
                        m == n
                            || !(p.cmpge(a).all() && p.cmple(b).all())
                            || self.shapes[j].1.sdf(p) >= -1e-9
                    })
                });
                pts
            })
            .collect();
        per.into_iter().flatten().collect()
    }

    /// The sulci of generated atlases (the `gaps` of an `atlas` entry): one [`Gap`] per gap
    /// cell and label painted before it that borders its intact sulcus, sorted by
    /// `(label, other)`; empty when the phantom has no gap cells.
    ///
    /// Found by probing rays from the cell's centre, one per point of a Fibonacci lattice
    /// about the smallest voxel spacing apart on the sulcus' outer sphere: a ray counts
    /// for `other` when the painted label is the cell just inside the cell's sphere,
    /// background halfway through the sulcus, and `other` just beyond it (1e-6 mm either
    /// side). Its two ends are then `width_mm` (+2e-6 mm) apart, and no two points of the
    /// two regions are closer (the painting argument in `atlas.rs`), so `width_mm` is
    /// their exact minimum distance. Labels whose only contact with the sulcus is
    /// missed by every ray are not listed; they are still at least `width_mm` away.
    pub fn gaps(&self) -> Vec<Gap> {
        let s = self
            .grid
            .spacing
            .iter()
            .cloned()
            .fold(f64::INFINITY, f64::min);
        let boxes: Vec<_> = self.shapes.iter().map(|(_, sh)| sh.aabb()).collect();
        let mut out: Vec<Gap> = self
            .gap_cells
            .par_iter()
            .flat_map_iter(|g| {
                let reach = g.radius + g.width + 1.0;
                // Shapes whose boxes meet the probed ball, in painting order.
                let cands: Vec<usize> = (0..self.shapes.len())
                    .filter(|&j| {
                        let (a, b) = boxes[j];
                        (g.centre.clamp(a, b) - g.centre).length() <= reach
                    })
                    .collect();
                let label_at = |p: DVec3| -> u16 {
                    cands
                        .iter()
                        .rev()
                        .find(|&&j| {
                            let (a, b) = boxes[j];
                            p.cmpge(a).all() && p.cmple(b).all() && self.shapes[j].1.sdf(p) < -1e-9
                        })
                        .map_or(0, |&j| self.shapes[j].0)
                };
                let probe = Shape::Sphere {
                    c: DVec3::ZERO,
                    r: g.radius + g.width,
                };
                let eps = 1e-6;
                let mut rays: BTreeMap<u16, usize> = BTreeMap::new();
                for q in probe.surface_samples(s) {
                    let u = q.normalize();
                    if label_at(g.centre + u * (g.radius - eps)) != g.label
                        || label_at(g.centre + u * (g.radius + 0.5 * g.width)) != 0
                    {
                        continue;
                    }
                    let other = label_at(g.centre + u * (g.radius + g.width + eps));
                    if other != 0
                        && other != g.label
                        && self.own(other).iter().all(|&i| i < g.shape)
                    {
                        *rays.entry(other).or_default() += 1;
                    }
                }
                rays.into_iter().map(move |(other, rays)| Gap {
                    label: g.label,
                    other,
                    width_mm: g.width,
                    rays,
                })
            })
            .collect();
        out.sort_by_key(|g| (g.label, g.other));
        out
    }

    /// The label painted at `p`: that of the last shape (in definition order) containing
    /// it strictly (sdf < −1e-9 mm), skipping shape `skip`; 0 when none.
    fn painted_label_at(&self, p: DVec3, boxes: &[(DVec3, DVec3)], skip: Option<usize>) -> u16 {
        for j in (0..self.shapes.len()).rev() {
            let (a, b) = boxes[j];
            if Some(j) != skip
                && p.cmpge(a).all()
                && p.cmple(b).all()
                && self.shapes[j].1.sdf(p) < -1e-9
            {
                return self.shapes[j].0;
            }
        }
        0
    }

    /// Shapes painted after the label's shape `i` with another label whose boxes meet
    /// shape `i`'s: the only ones that can cut it.
    fn cutters(&self, i: usize, boxes: &[(DVec3, DVec3)]) -> Vec<usize> {
        let label = self.shapes[i].0;
        let (a0, a1) = boxes[i];
        (i + 1..self.shapes.len())
            .filter(|&j| {
                let (b0, b1) = boxes[j];
                self.shapes[j].0 != label && a1.cmpgt(b0).all() && b1.cmpgt(a0).all()
            })
            .collect()
    }

    /// The region actually painted with `label`, prepared for many queries (see
    /// [`PaintedRegion`]).
    pub fn painted(&self, label: u16) -> PaintedRegion<'_> {
        let boxes: Vec<_> = self.shapes.iter().map(|(_, s)| s.aabb()).collect();
        let parts = self
            .own(label)
            .iter()
            .map(|&i| (i, self.cutters(i, &boxes)))
            .collect();
        PaintedRegion {
            phantom: self,
            label,
            parts,
        }
    }

    /// [`PaintedRegion::sdf`] for one point (prepares the region each call).
    pub fn painted_sdf(&self, label: u16, p: DVec3) -> f64 {
        self.painted(label).sdf(p)
    }

    /// Points on the boundary of the region painted with `label` (see
    /// [`Phantom::painted_sdf`]), roughly `spacing_mm` apart: the surface samples of every
    /// shape that can bound it (the label's own and their cutters) where the painted label
    /// just inside that shape differs from the one just outside and one of them is
    /// `label`. Equals [`Phantom::surface_samples`] when no shape of another label is
    /// painted over the label's shapes. Deterministic order.
    pub fn painted_surface_samples(&self, label: u16, spacing_mm: f64) -> Vec<DVec3> {
        assert!(spacing_mm > 0.0, "spacing must be > 0");
        let own = self.own(label);
        let boxes: Vec<_> = self.shapes.iter().map(|(_, s)| s.aabb()).collect();
        let mut cand: Vec<usize> = own.to_vec();
        for &i in own {
            cand.extend(self.cutters(i, &boxes));
        }
        cand.sort_unstable();
        cand.dedup();
        let per: Vec<Vec<DVec3>> = cand
            .par_iter()
            .map(|&k| {
                let mut pts = self.shapes[k].1.surface_samples(spacing_mm);
                let kl = self.shapes[k].0;
                pts.retain(|&p| {
                    let outside = self.painted_label_at(p, &boxes, Some(k));
                    // Just inside shape k: k paints unless a later shape strictly holds p.
                    let later = (k + 1..self.shapes.len()).rev().find(|&j| {
                        let (a, b) = boxes[j];
                        p.cmpge(a).all() && p.cmple(b).all() && self.shapes[j].1.sdf(p) < -1e-9
                    });
                    let inside = later.map_or(kl, |j| self.shapes[j].0);
                    inside != outside && (inside == label || outside == label)
                });
                pts
            })
            .collect();
        per.into_iter().flatten().collect()
    }

    /// Index boxes of every shape's world bounding box, padded by `pad` voxels.
    fn index_boxes(&self, pad: f64) -> Vec<IndexBox> {
        let inv = self.grid.linear().inverse();
        let o = self.grid.origin;
        let d = self.grid.dims;
        self.shapes
            .iter()
            .map(|(_, s)| {
                let (mn, mx) = s.aabb();
                let (mut lo, mut hi) =
                    (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
                for c in 0..8 {
                    let p = DVec3::new(
                        if c & 1 == 0 { mn.x } else { mx.x },
                        if c & 2 == 0 { mn.y } else { mx.y },
                        if c & 4 == 0 { mn.z } else { mx.z },
                    );
                    let q = inv * (p - o);
                    lo = lo.min(q);
                    hi = hi.max(q);
                }
                let mut r = [0usize; 6];
                for a in 0..3 {
                    let l = (lo[a] - pad - 1e-9).ceil().max(0.0);
                    let h = (hi[a] + pad + 1e-9).floor().min(d[a] as f64 - 1.0);
                    if l > h {
                        return None;
                    }
                    r[2 * a] = l as usize;
                    r[2 * a + 1] = h as usize;
                }
                Some(r)
            })
            .collect()
    }

    /// The label map: each voxel gets the label of its centre under the painting rule
    /// (later shapes override earlier ones; boundaries count as inside). Parallel over k
    /// slices; each shape only visits the voxels of its bounding box in index space.
    pub fn voxelise(&self) -> LabelMap {
        let g = self.grid;
        let [nx, ny, _] = g.dims;
        let boxes = self.index_boxes(0.0);
        let lin = g.linear();
        let mut data = vec![0u16; g.len()];
        data.par_chunks_mut(nx * ny)
            .enumerate()
            .for_each(|(k, slice)| {
                for ((label, shape), b) in self.shapes.iter().zip(&boxes) {
                    let Some(b) = b else { continue };
                    if k < b[4] || k > b[5] {
                        continue;
                    }
                    for j in b[2]..=b[3] {
                        let row = g.origin + lin * DVec3::new(0.0, j as f64, k as f64);
                        for i in b[0]..=b[1] {
                            if shape.contains(row + lin.x_axis * i as f64) {
                                slice[i + nx * j] = *label;
                            }
                        }
                    }
                }
            });
        if let Some(noise) = self.mask_noise {
            data = flip_boundary_voxels(&data, g.dims, noise);
        }
        let used = self.labels();
        let table = self
            .table
            .iter()
            .filter(|e| used.contains(&e.value))
            .cloned()
            .collect();
        LabelMap {
            volume: Volume::from_fortran_vec(g, data),
            table,
        }
    }

    /// A synthetic intensity image of one label: per voxel, the fraction of its
    /// `supersample³` sub-points painted with `label` (partial volume), mapped to
    /// `outside + fraction · (inside − outside)`, plus Gaussian noise (σ, seed) when
    /// requested ([`IntensityParams`]). Voxels whose cell no shape boundary can cross
    /// (every shape's |SDF| at the centre exceeds the voxel's half diagonal) are pure and
    /// skip the sub-sampling. Deterministic and independent of thread count.
    pub fn intensity(&self, label: u16) -> Volume<f32> {
        let g = self.grid;
        let [nx, ny, _] = g.dims;
        let ip = &self.intensity_params;
        let ss = ip.supersample.max(1);
        let lm = self.voxelise();
        let centre = lm.volume.as_fortran_slice();
        let boxes = self.index_boxes(0.5);
        let lin = g.linear();
        let mut hvox = 0.0f64;
        for c in 0..8 {
            let v = DVec3::new(
                if c & 1 == 0 { -0.5 } else { 0.5 },
                if c & 2 == 0 { -0.5 } else { 0.5 },
                if c & 4 == 0 { -0.5 } else { 0.5 },
            );
            hvox = hvox.max((lin * v).length());
        }
        let mut data = vec![0f32; g.len()];
        data.par_chunks_mut(nx * ny)
            .enumerate()
            .for_each(|(k, out)| {
                let cands: Vec<usize> = (0..self.shapes.len())
                    .filter(|&s| boxes[s].is_some_and(|b| k >= b[4] && k <= b[5]))
                    .collect();
                let mut mixed = vec![false; nx * ny];
                for &s in &cands {
                    let b = boxes[s].expect("filtered");
                    let shape = &self.shapes[s].1;
                    for j in b[2]..=b[3] {
                        for i in b[0]..=b[1] {
                            let idx = i + nx * j;
                            if mixed[idx] {
                                continue;
                            }
                            let p = g.origin + lin * DVec3::new(i as f64, j as f64, k as f64);
                            let (lo, hi) = shape.sdf_bounds(p);
                            if lo > hvox || hi < -hvox {
                                continue;
                            }
                            if shape.sdf(p).abs() <= hvox {
                                mixed[idx] = true;
                            }
                        }
                    }
                }
                let base = k * nx * ny;
                for j in 0..ny {
                    for i in 0..nx {
                        let idx = i + nx * j;
                        let frac = if mixed[idx] {
                            let here: Vec<usize> = cands
                                .iter()
                                .copied()
                                .filter(|&s| {
                                    let b = boxes[s].expect("filtered");
                                    i >= b[0] && i <= b[1] && j >= b[2] && j <= b[3]
                                })
                                .collect();
                            let mut hits = 0usize;
                            for c in 0..ss {
                                for bb in 0..ss {
                                    for a in 0..ss {
                                        let off = DVec3::new(
                                            (a as f64 + 0.5) / ss as f64 - 0.5,
                                            (bb as f64 + 0.5) / ss as f64 - 0.5,
                                            (c as f64 + 0.5) / ss as f64 - 0.5,
                                        );
                                        let p = g.origin
                                            + lin
                                                * (DVec3::new(i as f64, j as f64, k as f64) + off);
                                        let l = here
                                            .iter()
                                            .rev()
                                            .find(|&&s| self.shapes[s].1.contains(p))
                                            .map_or(0, |&s| self.shapes[s].0);
                                        hits += (l == label) as usize;
                                    }
                                }
                            }
                            hits as f64 / (ss * ss * ss) as f64
                        } else {
                            (centre[base + idx] == label) as u8 as f64
                        };
                        let mut v = ip.outside + frac * (ip.inside - ip.outside);
                        if ip.noise_sigma > 0.0 {
                            v += ip.noise_sigma * gaussian(ip.seed, (base + idx) as u64);
                        }
                        out[idx] = v as f32;
                    }
                }
            });
        Volume::from_fortran_vec(g, data)
    }
}

/// [`MaskNoise`] on a painted map (x fastest): every voxel whose label differs from one
/// of its 6-neighbours' in `data` takes, with probability `flip`, the label of one of
/// those neighbours (uniformly chosen); decisions are made on the clean map, so flips do
/// not cascade. Deterministic per (seed, voxel index).
fn flip_boundary_voxels(data: &[u16], dims: [usize; 3], noise: MaskNoise) -> Vec<u16> {
    let [nx, ny, nz] = dims;
    let mut out = data.to_vec();
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let idx = i + nx * (j + ny * k);
                let here = data[idx];
                let mut other = [0u16; 6];
                let mut n = 0;
                let mut look = |ok: bool, at: usize| {
                    if ok && data[at] != here {
                        other[n] = data[at];
                        n += 1;
                    }
                };
                look(i > 0, idx.wrapping_sub(1));
                look(i + 1 < nx, idx + 1);
                look(j > 0, idx.wrapping_sub(nx));
                look(j + 1 < ny, idx + nx);
                look(k > 0, idx.wrapping_sub(nx * ny));
                look(k + 1 < nz, idx + nx * ny);
                if n == 0 {
                    continue;
                }
                let mut r =
                    spec::SplitMix(noise.seed ^ (idx as u64).wrapping_mul(0x9E6C_63D0_676A_9A99));
                r.next_u64();
                if r.unit() < noise.flip {
                    out[idx] = other[(r.next_u64() % n as u64) as usize];
                }
            }
        }
    }
    out
}

/// Standard normal deviate depending only on `(seed, index)` (Box–Muller on SplitMix64).
fn gaussian(seed: u64, index: u64) -> f64 {
    let mut r = spec::SplitMix(seed ^ index.wrapping_mul(0xD129_0E2B_4C1A_5F37));
    r.next_u64();
    let u1 = 1.0 - r.unit();
    let u2 = r.unit();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}
