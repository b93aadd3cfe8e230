//! The generated `atlas` kind: a brain-sized ellipsoid tiled by many labelled cells, the
//! quirks of a real atlas label map (100+ labels, neighbours that touch, sulci one or two
//! voxels wide, thin structures) with an analytic truth.
//!
//! Painting order (later over earlier, as every phantom):
//!
//! 1. the fill label paints the whole ellipsoid;
//! 2. `cells` cells, each a sphere or a random-axis ellipsoid of radius in `cell_radius`,
//!    placed fully inside the ellipsoid at random (rejection sampling) with centres at
//!    least `min_separation × (R_a + R_b)` apart (`R` a cell's largest semi-axis plus its
//!    sulcus), so a later cell bites into earlier ones it overlaps — they touch — without
//!    swallowing them. A chosen fraction of the cells (per `gaps` entry) are *gap cells*:
//!    spheres painted right after a background (label 0) ball of radius `r + w`, so the
//!    cell is separated from everything painted before it by a sulcus of width `w`
//!    (cells painted later may overwrite parts of the sulcus and then touch it);
//! 3. `capsules` thin capsules (radius in `capsule_radius`, length in `capsule_length`),
//!    which may cross cells and sulci;
//! 4. `plates` thin boxes (thickness `plate_thickness`, sides in `plate_size`), placed in
//!    the fill label away from every cell so they do not split one.
//!
//! Labels: the fill label `label`, cells `label + 1 ..= label + cells`, then the
//! capsules, then the plates. Everything is drawn from one SplitMix64 stream seeded by
//! `seed`: the same definition gives the same shapes on every platform.
//!
//! The sulcus' width is exact: painting only ever replaces a point's label, so a label
//! painted before a gap cell and the gap cell itself can only shrink afterwards, and when
//! the cell was painted they were at least `w` apart (the background ball of radius
//! `r + w` had just cleared everything within `w` of the cell). So the distance between
//! the two painted regions is ≥ `w`, and equal to it where the sulcus survives
//! ([`super::Phantom::gaps`] finds those pairs).

use super::shapes::Shape;
use super::spec::SplitMix;
use glam::{DMat3, DQuat, DVec3};

/// The validated parameters of an `atlas` entry (field meanings in the module docs and
/// in `docs/phantoms.md`).
#[derive(Debug, Clone)]
pub(crate) struct AtlasParams {
    pub centre: DVec3,
    pub radii: DVec3,
    pub rot: DMat3,
    pub label: u16,
    pub cells: usize,
    pub seed: u64,
    pub cell_radius: [f64; 2],
    pub ellipsoid_fraction: f64,
    pub max_aspect: f64,
    pub min_separation: f64,
    /// `(fraction of the cells, sulcus width mm)`, one per `gaps` entry.
    pub gaps: Vec<(f64, f64)>,
    pub capsules: usize,
    pub capsule_radius: [f64; 2],
    pub capsule_length: [f64; 2],
    pub plates: usize,
    pub plate_thickness: f64,
    pub plate_size: [f64; 2],
}

/// A gap cell as generated: its shape's index in the generated list, its label, its
/// sphere and the sulcus width.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GapCell {
    pub shape: usize,
    pub label: u16,
    pub centre: DVec3,
    pub radius: f64,
    pub width: f64,
}

/// The generated shapes in painting order, and the gap cells among them.
pub(crate) struct Generated {
    pub shapes: Vec<(u16, Shape)>,
    pub gap_cells: Vec<GapCell>,
}

/// Placement attempts per cell or thin label before the generator gives up.
const MAX_ATTEMPTS: usize = 20_000;
/// Thin labels stay this far (mm) inside the ellipsoid and from each other's bounds.
const THIN_CLEARANCE: f64 = 1.0;

/// A uniformly distributed rotation (Shoemake's subgroup algorithm).
fn random_rotation(rng: &mut SplitMix) -> DMat3 {
    use std::f64::consts::TAU;
    let (u1, u2, u3) = (rng.unit(), rng.unit(), rng.unit());
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let q = DQuat::from_xyzw(
        a * (TAU * u2).sin(),
        a * (TAU * u2).cos(),
        b * (TAU * u3).sin(),
        b * (TAU * u3).cos(),
    );
    DMat3::from_quat(q.normalize())
}

/// A uniformly distributed unit vector.
fn random_direction(rng: &mut SplitMix) -> DVec3 {
    let z = rng.range(-1.0, 1.0);
    let phi = rng.range(0.0, std::f64::consts::TAU);
    let s = (1.0 - z * z).max(0.0).sqrt();
    DVec3::new(s * phi.cos(), s * phi.sin(), z)
}

/// Generates the atlas; an error message names the parameter to change when the
/// ellipsoid cannot hold what was asked for.
pub(crate) fn generate(p: &AtlasParams) -> Result<Generated, String> {
    let brain = Shape::Ellipsoid {
        c: p.centre,
        radii: p.radii,
        rot: p.rot,
    };
    let mut rng = SplitMix(p.seed);
    // A point uniformly in the ellipsoid's bounding box (in its own frame).
    let random_point = |rng: &mut SplitMix| {
        let q = DVec3::new(
            rng.range(-p.radii.x, p.radii.x),
            rng.range(-p.radii.y, p.radii.y),
            rng.range(-p.radii.z, p.radii.z),
        );
        p.centre + p.rot * q
    };
    let mut shapes = vec![(p.label, brain.clone())];
    let mut gap_cells = Vec::new();

    // Cells: (centre, bounding radius including the sulcus).
    let mut placed: Vec<(DVec3, f64)> = Vec::with_capacity(p.cells);
    for k in 0..p.cells {
        let label = p.label + 1 + k as u16;
        // The gap class: cumulative fractions over `gaps`.
        let u = rng.unit();
        let mut acc = 0.0;
        let width = p.gaps.iter().find_map(|&(f, w)| {
            acc += f;
            (u < acc).then_some(w)
        });
        let r = rng.range(p.cell_radius[0], p.cell_radius[1]);
        let ellipsoid = width.is_none() && rng.unit() < p.ellipsoid_fraction;
        let (radii, rot) = if ellipsoid {
            // Volume-preserving stretch: semi-axes (r·s, r, r/s), aspect s² ≤ max_aspect.
            let s = rng.range(1.0, p.max_aspect.sqrt());
            (DVec3::new(r * s, r, r / s), random_rotation(&mut rng))
        } else {
            (DVec3::splat(r), DMat3::IDENTITY)
        };
        let bound = radii.max_element() + width.unwrap_or(0.0);
        let mut found = None;
        for _ in 0..MAX_ATTEMPTS {
            let c = random_point(&mut rng);
            if brain.sdf(c) > -bound {
                continue;
            }
            if placed
                .iter()
                .all(|&(o, ob)| (o - c).length() >= p.min_separation * (ob + bound))
            {
                found = Some(c);
                break;
            }
        }
        let Some(c) = found else {
            return Err(format!(
                "could not place cell {} of {} inside the ellipsoid after {MAX_ATTEMPTS} \
                 attempts; lower `cells`, `cell_radius` or `min_separation`",
                k + 1,
                p.cells
            ));
        };
        placed.push((c, bound));
        if let Some(w) = width {
            shapes.push((0, Shape::Sphere { c, r: r + w }));
            // The index the cell gets: it is pushed right after its background ball.
            gap_cells.push(GapCell {
                shape: shapes.len(),
                label,
                centre: c,
                radius: r,
                width: w,
            });
        }
        shapes.push((
            label,
            if ellipsoid {
                Shape::Ellipsoid { c, radii, rot }
            } else {
                Shape::Sphere { c, r }
            },
        ));
    }

    // Thin labels: bounding balls kept apart from each other (and plates from cells).
    let mut thin: Vec<(DVec3, f64)> = Vec::new();
    let mut next = p.label + 1 + p.cells as u16;
    for k in 0..p.capsules {
        let r = rng.range(p.capsule_radius[0], p.capsule_radius[1]);
        let len = rng.range(p.capsule_length[0], p.capsule_length[1]);
        let mut found = None;
        for _ in 0..MAX_ATTEMPTS {
            let a = random_point(&mut rng);
            let b = a + random_direction(&mut rng) * len;
            let (mid, br) = ((a + b) * 0.5, 0.5 * len + r);
            // The ellipsoid is convex: both end balls inside ⇒ the capsule inside.
            if brain.sdf(a) > -(r + THIN_CLEARANCE) || brain.sdf(b) > -(r + THIN_CLEARANCE) {
                continue;
            }
            if thin
                .iter()
                .all(|&(o, ob)| (o - mid).length() >= ob + br + THIN_CLEARANCE)
            {
                found = Some((a, b, mid, br));
                break;
            }
        }
        let Some((a, b, mid, br)) = found else {
            return Err(format!(
                "could not place capsule {} of {}; lower `capsules` or `capsule_length`",
                k + 1,
                p.capsules
            ));
        };
        thin.push((mid, br));
        shapes.push((next, Shape::Capsule { a, b, r }));
        next += 1;
    }
    for k in 0..p.plates {
        let half = DVec3::new(
            0.5 * rng.range(p.plate_size[0], p.plate_size[1]),
            0.5 * rng.range(p.plate_size[0], p.plate_size[1]),
            0.5 * p.plate_thickness,
        );
        let rot = random_rotation(&mut rng);
        let br = half.length();
        let mut found = None;
        for _ in 0..MAX_ATTEMPTS {
            let c = random_point(&mut rng);
            let corners_inside = (0..8).all(|n| {
                let s = DVec3::new(
                    if n & 1 == 0 { -1.0 } else { 1.0 },
                    if n & 2 == 0 { -1.0 } else { 1.0 },
                    if n & 4 == 0 { -1.0 } else { 1.0 },
                );
                brain.sdf(c + rot * (s * half)) <= -THIN_CLEARANCE
            });
            if !corners_inside {
                continue;
            }
            let clear = |&(o, ob): &(DVec3, f64)| (o - c).length() >= ob + br + THIN_CLEARANCE;
            if thin.iter().all(clear) && placed.iter().all(clear) {
                found = Some(c);
                break;
            }
        }
        let Some(c) = found else {
            return Err(format!(
                "could not place plate {} of {} away from the cells; lower `plates`, \
                 `plate_size` or `cells`",
                k + 1,
                p.plates
            ));
        };
        thin.push((c, br));
        shapes.push((next, Shape::Box { c, half, rot }));
        next += 1;
    }
    Ok(Generated { shapes, gap_cells })
}
