//! Connected components of binary masks (6/18/26-connectivity) and of triangle meshes, and
//! the `--keep all|largest|N|min=MM3` filter with a report of what was kept and dropped.
//!
//! # Method (voxels)
//! Run-based two-pass labelling with union-find, in the family of
//! A. Rosenfeld, J. L. Pfaltz, "Sequential operations in digital picture processing",
//! J. ACM 13(4), 1966 (two raster passes, label equivalences) and of
//! K. Wu, E. Otoo, K. Suzuki, "Optimizing two-pass connected-component labeling
//! algorithms", Pattern Analysis and Applications 12, 2009 (union-find kept as a parent
//! array whose roots are the smallest label, so the equivalences resolve in one in-order
//! sweep), applied to *runs* (maximal x-runs of inside voxels) as in scanline labelling
//! (L. He, Y. Chao, K. Suzuki, "A run-based two-scan labeling algorithm", IEEE TIP 17(5),
//! 2008). Implementation:
//!
//! 1. Count the runs of every z-slab (parallel). Prefix sums give each slab its first run
//!    id, so run ids are global and in Fortran scan order whatever the slab split.
//! 2. Per slab (parallel): scan rows in `(k, j)` order; every run gets the next id (stored
//!    `id + 1` in the `u32` label volume) and is united with the runs it touches in the
//!    already-scanned neighbour rows of its slab — `(j−1, k)`, `(j, k−1)` for 6; plus
//!    one-voxel dilation in x and the rows `(j±1, k−1)` for 18/26 (see [`Connectivity`]).
//!    The union links the larger root under the smaller one, so a root is always the
//!    smallest run id of its set and every parent is smaller than its child.
//! 3. Merge across slab boundaries (sequential, one slice per boundary): the first slice
//!    of every slab is united with the last slice of the previous one.
//! 4. Resolve in one sweep over run ids in order: a root gets the next component id,
//!    any other run takes its (already resolved, smaller) parent's id. Component ids are
//!    therefore ordered by their first voxel in Fortran order (`i` fastest).
//! 5. Relabel the volume (parallel) and count voxels per component.
//!
//! The result depends only on the mask and the connectivity, never on the number of rayon
//! threads (the slab split changes the union-find trees, not the partition nor the run ids).
//! Memory: the `u32` label volume (4 bytes per voxel) plus one `u32` parent per run (at most
//! one run per two voxels of a row, so ≤ 2 further bytes per voxel in the worst case) and
//! one `u64` size per component. Panics if the number of runs reaches `u32::MAX`.
//!
//! # Default connectivity: 6
//! Both extractors treat the inside of a mask as 6-connected: cuberille pairs the faces at
//! an edge shared by two diagonal voxels per voxel (separate closed surfaces), and marching
//! cubes' asymptotic decider separates diagonal corners of a 0/1 face at iso 0.5 (a tie,
//! `a c = b d`) and leaves the cell interior separated. So voxels that touch only along an
//! edge or at a corner become separate surfaces; filtering with 6-connectivity keeps the
//! component list consistent with the surfaces that will be written. 18 and 26 are
//! available for other uses (e.g. dropping specks that merely touch an organ diagonally
//! under 6 would be kept as separate islands and be dropped by `largest`).
//!
//! # Mesh components
//! [`mesh_components`] joins faces sharing a vertex *index* (this includes sharing an edge).
//! Vertices that coincide in space but have different indices (cuberille's duplicated
//! pinch vertices) do not join faces. Ids are ordered by first face.
//! [`filter_mesh`] ranks components by the absolute value of their enclosed volume (signed
//! tetrahedra from the component's bounding-box centre). For a closed, outward-oriented
//! component this is its volume; for an open component the value depends on the closing
//! point and is only a size proxy (documented, not an error).
//!
//! # Keep rules and ties
//! [`KeepRule::Largest`] = the `N(1)` rule. Components are ranked by size (voxel count for
//! masks, |volume| then face count for meshes), ties broken by the smaller component id
//! (first in Fortran / face order). [`KeepRule::MinVolume`] keeps components whose volume
//! is `>=` the threshold (mm³).

use crate::mesh::{Attribute, Mesh};
use crate::union_find::UnionFindSlice;
use crate::volume::{LabelMap, Volume};
use glam::Vec3;
use rayon::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};

/// Voxel adjacency.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Connectivity {
    /// Face neighbours only (6). The default: how both extractors treat the inside.
    #[default]
    #[serde(rename = "6")]
    Six,
    /// Face and edge neighbours (18).
    #[serde(rename = "18")]
    Eighteen,
    /// Face, edge and corner neighbours (26).
    #[serde(rename = "26")]
    TwentySix,
}

impl Connectivity {
    /// Number of neighbours: 6, 18 or 26.
    pub fn count(self) -> usize {
        match self {
            Connectivity::Six => 6,
            Connectivity::Eighteen => 18,
            Connectivity::TwentySix => 26,
        }
    }

    /// True when voxel offset `(di, dj, dk)` (not all zero) is a neighbour.
    pub fn is_neighbour(self, d: [i64; 3]) -> bool {
        let a = d.map(|x| x.abs());
        if a.iter().any(|&x| x > 1) || a == [0, 0, 0] {
            return false;
        }
        let s: i64 = a.iter().sum();
        match self {
            Connectivity::Six => s == 1,
            Connectivity::Eighteen => s <= 2,
            Connectivity::TwentySix => true,
        }
    }

    /// Already-scanned neighbour rows of a run: `(dj, dk, x dilation)`.
    fn back_rows(self) -> &'static [(isize, isize, usize)] {
        match self {
            Connectivity::Six => &[(-1, 0, 0), (0, -1, 0)],
            Connectivity::Eighteen => &[(-1, 0, 1), (0, -1, 1), (-1, -1, 0), (1, -1, 0)],
            Connectivity::TwentySix => &[(-1, 0, 1), (0, -1, 1), (-1, -1, 1), (1, -1, 1)],
        }
    }
}

impl std::str::FromStr for Connectivity {
    type Err = ParseKeepError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "6" => Ok(Connectivity::Six),
            "18" => Ok(Connectivity::Eighteen),
            "26" => Ok(Connectivity::TwentySix),
            other => Err(ParseKeepError(format!(
                "connectivity `{other}`: expected 6, 18 or 26"
            ))),
        }
    }
}

/// Which components to keep.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub enum KeepRule {
    /// Keep every component (the default; the report still lists them).
    #[default]
    All,
    /// Keep the largest component only (same as `N(1)`).
    Largest,
    /// Keep the `N` largest components.
    N(usize),
    /// Keep components whose volume is at least this many mm³.
    MinVolume(f64),
}

/// Error parsing a [`KeepRule`] or [`Connectivity`] from its command-line syntax.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ParseKeepError(pub String);

impl std::str::FromStr for KeepRule {
    type Err = ParseKeepError;
    /// Parses `all`, `largest`, a positive integer `N`, or `min=MM3` (a finite volume
    /// `>= 0` in mm³). Case-insensitive, surrounding spaces ignored.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim().to_ascii_lowercase();
        let expected = "expected all, largest, a positive integer N, or min=MM3 (volume in mm³)";
        match t.as_str() {
            "all" => return Ok(KeepRule::All),
            "largest" => return Ok(KeepRule::Largest),
            "" => return Err(ParseKeepError(format!("--keep is empty: {expected}"))),
            _ => {}
        }
        if let Some(v) = t.strip_prefix("min=") {
            let v = v.trim().trim_end_matches("mm3").trim();
            return match v.parse::<f64>() {
                Ok(x) if x.is_finite() && x >= 0.0 => Ok(KeepRule::MinVolume(x)),
                Ok(x) => Err(ParseKeepError(format!(
                    "--keep min={x}: the volume must be finite and >= 0 mm³"
                ))),
                Err(_) => Err(ParseKeepError(format!(
                    "--keep `{s}`: `{v}` is not a number (min=MM3, e.g. min=50 or min=0.5)"
                ))),
            };
        }
        if t.bytes().all(|b| b.is_ascii_digit()) {
            return match t.parse::<usize>() {
                Ok(0) => Err(ParseKeepError(
                    "--keep 0 would drop everything: N must be >= 1".to_string(),
                )),
                Ok(n) => Ok(KeepRule::N(n)),
                Err(_) => Err(ParseKeepError(format!("--keep `{s}`: N is too large"))),
            };
        }
        Err(ParseKeepError(format!("--keep `{s}`: {expected}")))
    }
}

impl std::fmt::Display for KeepRule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            KeepRule::All => write!(f, "all"),
            KeepRule::Largest => write!(f, "largest"),
            KeepRule::N(n) => write!(f, "{n}"),
            KeepRule::MinVolume(v) => write!(f, "min={v}"),
        }
    }
}

/// Options of [`filter_mask`] and [`filter_labels`].
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct ComponentOptions {
    /// Voxel adjacency (default 6, see the module docs).
    pub connectivity: Connectivity,
    /// What to keep (default all).
    pub keep: KeepRule,
}

/// One component in a [`ComponentReport`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ComponentInfo {
    /// Component id (1-based, ordered by first voxel in Fortran order, or first face).
    pub id: u32,
    /// Voxels (mask) or faces (mesh).
    pub count: u64,
    /// Volume in mm³: voxels × voxel volume, or |enclosed volume| for a mesh component.
    pub volume_mm3: f64,
}

/// What a component filter kept and dropped.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct ComponentReport {
    /// The rule applied.
    pub rule: String,
    /// Connectivity (`None` for meshes: faces join through shared vertices).
    pub connectivity: Option<Connectivity>,
    /// `"voxels"` or `"faces"`: what [`ComponentInfo::count`] counts.
    pub unit: String,
    /// Kept components, largest first (ties: smaller id first).
    pub kept: Vec<ComponentInfo>,
    /// Dropped components, largest first (ties: smaller id first).
    pub dropped: Vec<ComponentInfo>,
    /// Sum of kept counts.
    pub kept_count: u64,
    /// Sum of dropped counts.
    pub dropped_count: u64,
    /// Sum of kept volumes, mm³.
    pub kept_volume_mm3: f64,
    /// Sum of dropped volumes, mm³.
    pub dropped_volume_mm3: f64,
}

impl ComponentReport {
    /// Number of components before filtering.
    pub fn num_components(&self) -> usize {
        self.kept.len() + self.dropped.len()
    }
}

/// Labelled components of a mask.
#[derive(Debug, Clone)]
pub struct ComponentLabels {
    /// 0 = background, `c` = component `c` (1-based, ordered by first voxel, Fortran order).
    pub labels: Volume<u32>,
    /// Voxel count of component `c` at index `c - 1`.
    pub sizes: Vec<u64>,
}

/// Unites run `id` spanning `[s, e]` with every labelled voxel of `row` in `[s-d, e+d]`
/// (the smaller root survives: roots are set minima, parents smaller than children).
fn connect(runs: &mut UnionFindSlice, id: u32, s: usize, e: usize, d: usize, row: &[u32]) {
    let lo = s.saturating_sub(d);
    let hi = (e + d).min(row.len() - 1);
    let mut last = 0u32;
    for &l in &row[lo..=hi] {
        if l != 0 && l != last {
            runs.union_min(id, l - 1);
            last = l;
        }
    }
}

/// Calls `f(start, end_inclusive)` for every run of nonzero bytes in `row`; zeros are
/// skipped eight at a time.
#[inline]
fn runs(row: &[u8], mut f: impl FnMut(usize, usize)) {
    let n = row.len();
    let mut i = 0;
    while i < n {
        while i + 8 <= n && u64::from_ne_bytes(row[i..i + 8].try_into().expect("8 bytes")) == 0 {
            i += 8;
        }
        while i < n && row[i] == 0 {
            i += 1;
        }
        if i == n {
            break;
        }
        let s = i;
        while i < n && row[i] != 0 {
            i += 1;
        }
        f(s, i - 1);
    }
}

/// Labels the connected components of `mask` (nonzero = inside). See the module docs for
/// the method; the output is identical for any number of rayon threads.
pub fn label_components(mask: &Volume<u8>, connectivity: Connectivity) -> ComponentLabels {
    let [nx, ny, nz] = mask.dims();
    let grid = mask.grid;
    let n = nx * ny * nz;
    if n == 0 {
        return ComponentLabels {
            labels: Volume::from_fortran_vec(grid, Vec::new()),
            sizes: Vec::new(),
        };
    }
    let data = mask.as_fortran_slice();
    let slice = nx * ny;
    // Slabs: a few per thread for load balance; at least one slice each.
    let nslab = (rayon::current_num_threads() * 4).clamp(1, nz);
    let bounds: Vec<usize> = (0..=nslab).map(|s| s * nz / nslab).collect();
    // 1. Runs per slab.
    let counts: Vec<u64> = (0..nslab)
        .into_par_iter()
        .map(|s| {
            let mut c = 0u64;
            for row in data[bounds[s] * slice..bounds[s + 1] * slice].chunks_exact(nx) {
                runs(row, |_, _| c += 1);
            }
            c
        })
        .collect();
    let mut offs = Vec::with_capacity(nslab + 1);
    let mut total = 0u64;
    for &c in &counts {
        offs.push(total as usize);
        total += c;
    }
    offs.push(total as usize);
    assert!(
        total < u32::MAX as u64,
        "component labelling: {total} runs exceed u32 ids"
    );
    let nruns = total as usize;
    let mut par: Vec<u32> = (0..nruns as u32).collect();
    let mut labels = vec![0u32; n];
    // 2. Label each slab.
    {
        let mut lab_slabs = Vec::with_capacity(nslab);
        let mut par_slabs = Vec::with_capacity(nslab);
        let (mut lrest, mut prest) = (labels.as_mut_slice(), par.as_mut_slice());
        for s in 0..nslab {
            let (a, b) = lrest.split_at_mut((bounds[s + 1] - bounds[s]) * slice);
            lab_slabs.push(a);
            lrest = b;
            let (a, b) = prest.split_at_mut(offs[s + 1] - offs[s]);
            par_slabs.push(a);
            prest = b;
        }
        let back = connectivity.back_rows();
        lab_slabs
            .into_par_iter()
            .zip(par_slabs)
            .enumerate()
            .for_each(|(s, (lab, par))| {
                let base = offs[s];
                let mut slab_runs = UnionFindSlice::new(par, base as u32);
                let src = &data[bounds[s] * slice..bounds[s + 1] * slice];
                let nzs = bounds[s + 1] - bounds[s];
                let mut next = base as u32;
                for kk in 0..nzs {
                    for j in 0..ny {
                        let r0 = nx * (j + ny * kk);
                        let (done, cur) = lab.split_at_mut(r0);
                        let cur = &mut cur[..nx];
                        runs(&src[r0..r0 + nx], |a, e| {
                            let id = next;
                            next += 1;
                            cur[a..=e].fill(id + 1);
                            for &(dj, dk, d) in back {
                                let (jj, kn) = (j as isize + dj, kk as isize + dk);
                                if jj < 0 || jj >= ny as isize || kn < 0 {
                                    continue;
                                }
                                let q = nx * (jj as usize + ny * kn as usize);
                                connect(&mut slab_runs, id, a, e, d, &done[q..q + nx]);
                            }
                        });
                    }
                }
            });
    }
    // 3. Merge slab boundaries.
    let back = connectivity.back_rows();
    let mut all_runs = UnionFindSlice::new(&mut par, 0);
    for &k in &bounds[1..nslab] {
        let (prev, cur) = labels.split_at_mut(k * slice);
        let prev = &prev[(k - 1) * slice..];
        for j in 0..ny {
            let r0 = nx * j;
            runs(&data[k * slice + r0..k * slice + r0 + nx], |s0, e| {
                let id = cur[r0 + s0] - 1;
                for &(dj, dk, d) in back {
                    let jj = j as isize + dj;
                    if dk != -1 || jj < 0 || jj >= ny as isize {
                        continue;
                    }
                    let q = nx * jj as usize;
                    connect(&mut all_runs, id, s0, e, d, &prev[q..q + nx]);
                }
            });
        }
    }
    // 4. Resolve: parents are smaller than children, roots are set minima.
    let mut ncomp = 0u32;
    for r in 0..nruns {
        let p = par[r] as usize;
        par[r] = if p == r {
            ncomp += 1;
            ncomp
        } else {
            par[p]
        };
    }
    // 5. Relabel and count.
    let sizes: Vec<AtomicU64> = (0..ncomp).map(|_| AtomicU64::new(0)).collect();
    labels
        .par_chunks_mut(slice)
        .zip(data.par_chunks(slice))
        .for_each(|(sl, msl)| {
            for (row, mrow) in sl.chunks_exact_mut(nx).zip(msl.chunks_exact(nx)) {
                runs(mrow, |a, e| {
                    let c = par[row[a] as usize - 1];
                    row[a..=e].fill(c);
                    sizes[c as usize - 1].fetch_add((e + 1 - a) as u64, Ordering::Relaxed);
                });
            }
        });
    ComponentLabels {
        labels: Volume::from_fortran_vec(grid, labels),
        sizes: sizes.into_iter().map(|a| a.into_inner()).collect(),
    }
}

/// Decides which components to keep. `sizes[c]` is the rank key (count, volume) of
/// component `c + 1`; returns one flag per component and the report (without rule text).
fn decide(items: &[(u64, f64)], keep: &KeepRule) -> (Vec<bool>, Vec<ComponentInfo>) {
    let mut order: Vec<usize> = (0..items.len()).collect();
    order.sort_by(|&a, &b| {
        items[b]
            .1
            .total_cmp(&items[a].1)
            .then(items[b].0.cmp(&items[a].0))
            .then(a.cmp(&b))
    });
    let mut flags = vec![false; items.len()];
    for (rank, &c) in order.iter().enumerate() {
        flags[c] = match *keep {
            KeepRule::All => true,
            KeepRule::Largest => rank < 1,
            KeepRule::N(n) => rank < n,
            KeepRule::MinVolume(v) => items[c].1 >= v,
        };
    }
    let infos = order
        .iter()
        .map(|&c| ComponentInfo {
            id: c as u32 + 1,
            count: items[c].0,
            volume_mm3: items[c].1,
        })
        .collect();
    (flags, infos)
}

fn report(
    infos: Vec<ComponentInfo>,
    flags: &[bool],
    keep: &KeepRule,
    connectivity: Option<Connectivity>,
    unit: &str,
) -> ComponentReport {
    let mut r = ComponentReport {
        rule: keep.to_string(),
        connectivity,
        unit: unit.to_string(),
        ..Default::default()
    };
    for info in infos {
        if flags[info.id as usize - 1] {
            r.kept_count += info.count;
            r.kept_volume_mm3 += info.volume_mm3;
            r.kept.push(info);
        } else {
            r.dropped_count += info.count;
            r.dropped_volume_mm3 += info.volume_mm3;
            r.dropped.push(info);
        }
    }
    r
}

/// Filters `mask` in place (dropped components set to 0; kept voxels keep their value)
/// and reports every component kept and dropped (voxel count and mm³).
pub fn filter_mask_in_place(mask: &mut Volume<u8>, opts: &ComponentOptions) -> ComponentReport {
    let cl = label_components(mask, opts.connectivity);
    let vv = mask.grid.voxel_volume();
    let items: Vec<(u64, f64)> = cl.sizes.iter().map(|&c| (c, c as f64 * vv)).collect();
    let (flags, infos) = decide(&items, &opts.keep);
    apply(mask, &cl.labels, &flags, false);
    report(infos, &flags, &opts.keep, Some(opts.connectivity), "voxels")
}

/// Zeroes the voxels of dropped components; with `binarise`, kept voxels become 1.
fn apply(mask: &mut Volume<u8>, labels: &Volume<u32>, flags: &[bool], binarise: bool) {
    if !binarise && flags.iter().all(|&f| f) {
        return;
    }
    let lab = labels.as_fortran_slice();
    let dst = mask
        .data
        .as_slice_memory_order_mut()
        .expect("contiguous mask");
    dst.par_chunks_mut(1 << 16)
        .zip(lab.par_chunks(1 << 16))
        .for_each(|(d, l)| {
            for (d, &l) in d.iter_mut().zip(l) {
                if *d != 0 {
                    if !flags[l as usize - 1] {
                        *d = 0;
                    } else if binarise {
                        *d = 1;
                    }
                }
            }
        });
}

/// The filtered copy of `mask` (kept voxels 1, everything else 0) and the report.
pub fn filter_mask(mask: &Volume<u8>, opts: &ComponentOptions) -> (Volume<u8>, ComponentReport) {
    let cl = label_components(mask, opts.connectivity);
    let vv = mask.grid.voxel_volume();
    let items: Vec<(u64, f64)> = cl.sizes.iter().map(|&c| (c, c as f64 * vv)).collect();
    let (flags, infos) = decide(&items, &opts.keep);
    let mut out = mask.clone();
    apply(&mut out, &cl.labels, &flags, true);
    (
        out,
        report(infos, &flags, &opts.keep, Some(opts.connectivity), "voxels"),
    )
}

/// Applies the filter to every label of `map` separately (each label's mask is its own
/// foreground; dropped voxels become background 0). Returns `(label, report)` in label
/// order. One mask buffer is reused across labels.
pub fn filter_labels(map: &mut LabelMap, opts: &ComponentOptions) -> Vec<(u16, ComponentReport)> {
    let grid = map.volume.grid;
    let mut mask = Volume::from_fortran_vec(grid, vec![0u8; grid.len()]);
    let mut out = Vec::new();
    for (label, _) in map.label_counts() {
        map.mask_into(label, &mut mask);
        let r = filter_mask_in_place(&mut mask, opts);
        if r.dropped_count > 0 {
            let m = mask.as_fortran_slice();
            let dst = map
                .volume
                .data
                .as_slice_memory_order_mut()
                .expect("contiguous labels");
            dst.par_chunks_mut(1 << 16)
                .zip(m.par_chunks(1 << 16))
                .for_each(|(d, m)| {
                    for (d, &m) in d.iter_mut().zip(m) {
                        if *d == label && m == 0 {
                            *d = 0;
                        }
                    }
                });
        }
        out.push((label, r));
    }
    out
}

/// Component id per face (0-based, ordered by first face): faces sharing a vertex index
/// (hence also those sharing an edge) are in the same component.
/// The same as [`Mesh::face_components`], which it calls.
pub fn mesh_components(mesh: &Mesh) -> Vec<u32> {
    mesh.face_components()
}

/// Filters a mesh's components by `keep`, sized by |enclosed volume| (see the module
/// docs). Per-face attributes follow the kept faces; unused vertices are removed (per-vertex
/// attributes follow). Report counts are faces.
pub fn filter_mesh(mesh: &Mesh, keep: &KeepRule) -> (Mesh, ComponentReport) {
    let comp = mesh_components(mesh);
    let nc = comp.iter().map(|&c| c as usize + 1).max().unwrap_or(0);
    let mut lo = vec![Vec3::splat(f32::INFINITY); nc];
    let mut hi = vec![Vec3::splat(f32::NEG_INFINITY); nc];
    let mut faces = vec![0u64; nc];
    for (t, &c) in mesh.triangles.iter().zip(&comp) {
        let c = c as usize;
        faces[c] += 1;
        for &v in t {
            let p = mesh.positions[v as usize];
            lo[c] = lo[c].min(p);
            hi[c] = hi[c].max(p);
        }
    }
    let mut vol = vec![0f64; nc];
    for (f, &c) in comp.iter().enumerate() {
        let c = c as usize;
        let o = ((lo[c] + hi[c]) * 0.5).as_dvec3();
        let [a, b, d] = mesh.tri(f);
        vol[c] += (a - o).dot((b - o).cross(d - o));
    }
    let items: Vec<(u64, f64)> = (0..nc).map(|c| (faces[c], (vol[c] / 6.0).abs())).collect();
    let (flags, infos) = decide(&items, keep);
    let keep_face: Vec<bool> = comp.iter().map(|&c| flags[c as usize]).collect();
    let mut out = Mesh {
        positions: mesh.positions.clone(),
        triangles: mesh
            .triangles
            .iter()
            .zip(&keep_face)
            .filter(|(_, &k)| k)
            .map(|(t, _)| *t)
            .collect(),
        point_data: mesh.point_data.clone(),
        cell_data: mesh
            .cell_data
            .iter()
            .map(|(n, a)| (n.clone(), filter_attr(a, &keep_face)))
            .collect(),
    };
    out.remove_unused_vertices();
    (out, report(infos, &flags, keep, None, "faces"))
}

fn filter_attr(a: &Attribute, keep: &[bool]) -> Attribute {
    fn go<T: Copy>(v: &[T], keep: &[bool]) -> Vec<T> {
        v.iter()
            .zip(keep)
            .filter(|(_, &k)| k)
            .map(|(x, _)| *x)
            .collect()
    }
    match a {
        Attribute::F32(v) => Attribute::F32(go(v, keep)),
        Attribute::I32(v) => Attribute::I32(go(v, keep)),
        Attribute::Vec3(v) => Attribute::Vec3(go(v, keep)),
    }
}
