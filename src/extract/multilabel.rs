//! Multi-label extraction: the separating surface of a tetrahedral decomposition, one
//! closed surface per label with every interface shared by the two labels it separates.
//!
//! # Reference
//! - G. M. Nielson, R. Franke, "Computing the separating surface for segmented data",
//!   IEEE Visualization 1997 — the method: decompose the lattice of voxel centres into
//!   tetrahedra, give each tetrahedron corner the part of the tetrahedron nearer to it in
//!   the barycentric subdivision, and output the faces between parts of different labels.
//! - H. Freudenthal, "Simplizialzerlegungen von beschränkter Flachheit", Annals of
//!   Mathematics 1942 (also H. W. Kuhn 1960) — the 6-tetrahedron split of the cube around
//!   one main diagonal, consistent across the lattice.
//!
//! # Method
//! Voxel centres are lattice points; the lattice is padded by one background (0) voxel on
//! every side so surfaces close at the volume border. Every lattice cube (8 voxel centres)
//! is split into the 6 tetrahedra `p, p+e_a, p+e_a+e_b, p+(1,1,1)` (one per permutation
//! `a, b, c` of the axes): the Freudenthal/Kuhn triangulation, the same in every cube, so
//! neighbouring cubes agree on the split of their common face. Its edges are the lattice
//! vectors `p → p+d` for the 7 non-empty axis subsets `d`, its faces `p, p+A, p+A+B` for the
//! 12 ordered pairs of disjoint non-empty subsets, its tetrahedra the 6 chains above: every
//! simplex has a unique *base* lattice point (its smallest corner) and lies in the cube at
//! that point. The barycentric subdivision of a tetrahedron gives each corner the 6 of its
//! 24 sub-tetrahedra that touch it; a voxel's region is the union over the 24 tetrahedra
//! around its centre, i.e. its barycentric dual cell. For each tetrahedron edge
//! `e = (v1, v2)` whose corners have different labels, the two sub-faces
//! `(m_e, c_f, c_t)` (edge midpoint, face centroid, tetrahedron centroid) for the two
//! faces `f ⊃ e` are emitted, oriented from `v1`'s label into `v2`'s.
//!
//! Why this is right (each claim is checked by `tests/multilabel.rs`):
//! - **Volume.** All 24 sub-tetrahedra of a barycentric subdivision have equal volume, so
//!   a corner owns 1/4 of each of its tetrahedra; a lattice point is a corner of 24
//!   tetrahedra of volume 1/6 voxel, so its cell has exactly one voxel's volume, and a
//!   label's surface encloses exactly `count × voxel volume` (the affine index→world map
//!   scales all volumes alike).
//! - **Closed, 2-manifold, any label pattern.** A label's surface is the boundary of the
//!   union of its voxels' cells. Restricted to one tetrahedron with 1 (or 2) of its corners
//!   in the label, the faces form one disk: a fan around `c_t` with a 6-cycle (8-cycle)
//!   boundary alternating edge midpoints and face centroids. On a tetrahedron face the disk
//!   leaves one arc `m_e1 – c_f – m_e2`, which depends only on that face's labels, so the
//!   two tetrahedra at a face agree; around a cut edge every tetrahedron is cut, so the
//!   wedges at `m_e` close into one fan. Triple (and quadruple) lines need no special case:
//!   each label sees only "mine or not mine". Interface edges where 3+ labels meet have 3+
//!   faces in the *shared* surface but exactly 2 in each label's surface.
//!
//! # Contract
//! - Input: a label map; labels not in `labels` count as background (an empty list keeps
//!   every non-zero label). Output: a [`SharedSurface`] in world LPS mm (`f32`), every
//!   face stored once with `[inside, outside]`, `inside > outside`, normal out of `inside`
//!   (the winding is flipped when the grid is left-handed, so this holds in world).
//! - Vertices: one per cut lattice edge (midpoint), per tetrahedron face with mixed labels
//!   (centroid), per tetrahedron with mixed labels (centroid), each mapped by
//!   [`crate::volume::Grid::to_world`] in `f64` and shared by every face and label using
//!   it.
//! - Deterministic and identical for any number of rayon threads: vertices are numbered in
//!   (k, j, i) order of their base cube, then by a fixed element order inside the cube.
//! - Size: the surface is much finer than marching cubes (a flat interface between voxel
//!   planes gets 40 triangles per voxel face instead of 2; measured ratios in
//!   `docs/multilabel.md`); it is meant to be smoothed and decimated per interface.
//!
//! # Implementation
//! Two passes over z-layers of cubes in parallel. Pass 1 reads each cube's 8 labels and,
//! for non-uniform cubes, records the bit mask of its *owned* active elements (7 edges, 12
//! faces, 6 tetrahedra with this base point) and counts the triangles its tetrahedra emit;
//! rows keep sparse `(i, mask, first vertex)` entries. Prefix sums over rows give every
//! row's first vertex and triangle. Pass 2 writes positions and triangles into disjoint
//! slices; an element's vertex id is its base row's first vertex plus the entry's offset
//! plus a popcount rank in the mask. Memory: the sparse rows (12 bytes per non-uniform
//! cube) and the output.

use crate::mesh::Mesh;
use crate::shared_surface::SharedSurface;
use crate::volume::LabelMap;
use glam::{DVec3, Vec3};
use rayon::prelude::*;
use std::sync::OnceLock;

/// Options of [`separating_surface`]. There is nothing to tune yet: the method has no
/// parameter (the split diagonal is fixed to `(0,0,0)–(1,1,1)` of every cube, which only
/// changes which of two equivalent triangulations a voxel pattern gets).
#[derive(Debug, Clone, Default)]
pub struct MultilabelOptions {}

/// Number of owned element kinds per lattice point: 7 edges, 12 faces, 6 tetrahedra.
const EDGE_BITS: u32 = 0;
const FACE_BITS: u32 = 7;
const TET_BITS: u32 = 19;

/// One tetrahedron edge's work: its corners (cube corner codes, bit 0 = +x, 1 = +y,
/// 2 = +z), the owner corner and kind bit of its midpoint, and for each of its two faces
/// the owner corner and kind bit of the centroid plus whether `(m_e, c_f, c_t)` has its
/// normal pointing from `a` to `b` in index space.
#[derive(Debug, Clone, Copy)]
struct EdgeWork {
    a: u8,
    b: u8,
    edge_bit: u8,
    faces: [(u8, u8, bool); 2],
}

struct Tables {
    /// Index-space offset of each owned element's vertex from its base point.
    offset: [DVec3; 25],
    /// Corners `(base, +A, +A+B)` of each face kind.
    face_corners: [[u8; 3]; 12],
    /// Per tetrahedron, its 6 edges.
    work: [[EdgeWork; 6]; 6],
}

fn corner_vec(c: u8) -> DVec3 {
    DVec3::new((c & 1) as f64, ((c >> 1) & 1) as f64, ((c >> 2) & 1) as f64)
}

fn tables() -> &'static Tables {
    static T: OnceLock<Tables> = OnceLock::new();
    T.get_or_init(|| {
        let mut face_corners = [[0u8; 3]; 12];
        let mut face_index = [u8::MAX; 64];
        let mut n = 0;
        for a in 1u8..8 {
            for b in 1u8..8 {
                if a & b == 0 {
                    face_corners[n] = [0, a, a | b];
                    face_index[(a | b << 3) as usize] = n as u8;
                    n += 1;
                }
            }
        }
        assert_eq!(n, 12);
        let mut offset = [DVec3::ZERO; 25];
        for d in 1u8..8 {
            offset[(EDGE_BITS + d as u32 - 1) as usize] = corner_vec(d) * 0.5;
        }
        for (f, c) in face_corners.iter().enumerate() {
            offset[FACE_BITS as usize + f] = c.iter().map(|&c| corner_vec(c)).sum::<DVec3>() / 3.0;
        }
        let perms = [
            [0, 1, 2],
            [0, 2, 1],
            [1, 0, 2],
            [1, 2, 0],
            [2, 0, 1],
            [2, 1, 0],
        ];
        let mut tets = [[0u8; 4]; 6];
        for (q, p) in perms.iter().enumerate() {
            let c1 = 1u8 << p[0];
            let c2 = c1 | 1 << p[1];
            tets[q] = [0, c1, c2, 7];
            offset[TET_BITS as usize + q] =
                tets[q].iter().map(|&c| corner_vec(c)).sum::<DVec3>() / 4.0;
        }
        let dummy = EdgeWork {
            a: 0,
            b: 0,
            edge_bit: 0,
            faces: [(0, 0, false); 2],
        };
        let mut work = [[dummy; 6]; 6];
        for (q, t) in tets.iter().enumerate() {
            let ct = offset[TET_BITS as usize + q];
            let mut w = 0;
            for i in 0..4 {
                for j in i + 1..4 {
                    let (a, b) = (t[i], t[j]);
                    let d = a ^ b; // chains increase, so b = a | d
                    let me = corner_vec(a) + corner_vec(d) * 0.5;
                    let mut faces = [(0u8, 0u8, false); 2];
                    for (s, k) in (0..4).filter(|&k| k != i && k != j).enumerate() {
                        let u: Vec<u8> = (0..4).filter(|&m| m != k).map(|m| t[m]).collect();
                        let kind = face_index[((u[1] ^ u[0]) | (u[2] ^ u[1]) << 3) as usize];
                        assert!(kind != u8::MAX);
                        let cf = u.iter().map(|&c| corner_vec(c)).sum::<DVec3>() / 3.0;
                        let nrm = (cf - me).cross(ct - me);
                        let dot = nrm.dot(corner_vec(b) - corner_vec(a));
                        assert!(dot.abs() > 1e-9, "degenerate sub-face");
                        faces[s] = (u[0], FACE_BITS as u8 + kind, dot > 0.0);
                    }
                    work[q][w] = EdgeWork {
                        a,
                        b,
                        edge_bit: (EDGE_BITS + d as u32 - 1) as u8,
                        faces,
                    };
                    w += 1;
                }
            }
        }
        Tables {
            offset,
            face_corners,
            work,
        }
    })
}

/// Sparse per-row record of a non-uniform cube.
#[derive(Debug, Clone, Copy)]
struct Entry {
    /// Cube x index + 1 (the padded cube at x = -1 is 0).
    i: u32,
    /// Owned active elements (bits: 7 edges, 12 faces, 6 tetrahedra).
    mask: u32,
    /// Vertices owned by earlier entries of the row.
    vcum: u32,
}

/// Pass-1 output of one z-layer of cubes: per row, its entries and (vertices, triangles).
type LayerRows = (Vec<Vec<Entry>>, Vec<(u64, u64)>);

/// Reads the (kept) labels of a padded lattice.
struct Lattice<'a> {
    data: &'a [u16],
    dims: [usize; 3],
    keep: Vec<u16>,
}

impl Lattice<'_> {
    /// Label at voxel index `(i, j, k)`, 0 outside the volume.
    #[inline]
    fn at(&self, i: isize, j: isize, k: isize) -> u16 {
        let [nx, ny, nz] = self.dims;
        if i < 0 || j < 0 || k < 0 || i >= nx as isize || j >= ny as isize || k >= nz as isize {
            return 0;
        }
        self.keep[self.data[i as usize + nx * (j as usize + ny * k as usize)] as usize]
    }

    /// Fills `out[c]` (c = 0..nx + 2) with the labels of row `(·, j, k)` at i = c - 1.
    fn row(&self, j: isize, k: isize, out: &mut [u16]) {
        let [nx, ny, nz] = self.dims;
        out.fill(0);
        if j < 0 || k < 0 || j >= ny as isize || k >= nz as isize {
            return;
        }
        let s = nx * (j as usize + ny * k as usize);
        for (o, &v) in out[1..=nx].iter_mut().zip(&self.data[s..s + nx]) {
            *o = self.keep[v as usize];
        }
    }
}

/// The 8 corner labels of cube `i` (index into padded rows) from the 4 rows
/// `(j, k), (j+1, k), (j, k+1), (j+1, k+1)`.
#[inline]
fn corners(rows: &[Vec<u16>; 4], i: usize) -> [u16; 8] {
    let mut l = [0u16; 8];
    for (c, v) in l.iter_mut().enumerate() {
        *v = rows[c >> 1][i + (c & 1)];
    }
    l
}

/// Owned active mask and triangle count of a cube with corner labels `l`.
#[inline]
fn classify(t: &Tables, l: &[u16; 8]) -> (u32, u32) {
    let mut mask = 0u32;
    for d in 1..8 {
        if l[0] != l[d] {
            mask |= 1 << (EDGE_BITS + d as u32 - 1);
        }
    }
    for (f, c) in t.face_corners.iter().enumerate() {
        let (a, b, cc) = (l[c[0] as usize], l[c[1] as usize], l[c[2] as usize]);
        if !(a == b && b == cc) {
            mask |= 1 << (FACE_BITS + f as u32);
        }
    }
    let mut tris = 0;
    for (q, w) in t.work.iter().enumerate() {
        let cut = w
            .iter()
            .filter(|e| l[e.a as usize] != l[e.b as usize])
            .count() as u32;
        if cut > 0 {
            mask |= 1 << (TET_BITS + q as u32);
            tris += 2 * cut;
        }
    }
    (mask, tris)
}

/// The separating surface of `map` (see the module docs): one closed 2-manifold surface per
/// label, interfaces shared. `labels` lists the labels to extract (others count as
/// background 0); an empty list means every non-zero label.
pub fn separating_surface(
    map: &LabelMap,
    labels: &[u16],
    _opts: &MultilabelOptions,
) -> SharedSurface {
    let grid = map.volume.grid;
    let [nx, ny, nz] = grid.dims;
    let keep: Vec<u16> = if labels.is_empty() {
        (0..=u16::MAX).collect()
    } else {
        let mut k = vec![0u16; 65536];
        for &l in labels {
            k[l as usize] = l;
        }
        k
    };
    let lat = Lattice {
        data: map.volume.as_fortran_slice(),
        dims: grid.dims,
        keep,
    };
    let t = tables();
    // Cubes at x, y, z in -1..n: n + 1 per axis; rows (j, k), layers k.
    let (cx, cy, cz) = (nx + 1, ny + 1, nz + 1);
    let row_len = nx + 2;

    // Pass 1: sparse rows and counts.
    let per_layer: Vec<LayerRows> = (0..cz)
        .into_par_iter()
        .map(|kk| {
            let k = kk as isize - 1;
            let mut rows: [Vec<u16>; 4] = std::array::from_fn(|_| vec![0u16; row_len]);
            let mut entries = Vec::with_capacity(cy);
            let mut counts = Vec::with_capacity(cy);
            for jj in 0..cy {
                let j = jj as isize - 1;
                for (r, buf) in rows.iter_mut().enumerate() {
                    lat.row(j + (r & 1) as isize, k + (r >> 1) as isize, buf);
                }
                let mut row = Vec::new();
                let (mut nv, mut nt) = (0u32, 0u32);
                for i in 0..cx {
                    let l = corners(&rows, i);
                    if l.iter().all(|&v| v == l[0]) {
                        continue;
                    }
                    let (mask, tris) = classify(t, &l);
                    row.push(Entry {
                        i: i as u32,
                        mask,
                        vcum: nv,
                    });
                    nv += mask.count_ones();
                    nt += tris;
                }
                entries.push(row);
                counts.push((nv as u64, nt as u64));
            }
            (entries, counts)
        })
        .collect();
    let mut rows: Vec<Vec<Entry>> = Vec::with_capacity(cy * cz);
    let mut counts = Vec::with_capacity(cy * cz);
    for (e, c) in per_layer {
        rows.extend(e);
        counts.extend(c);
    }
    let (vbase, tbase) = super::row_bases(counts.into_iter(), "separating surface");
    let (nv, nt) = (
        *vbase.last().unwrap() as usize,
        *tbase.last().unwrap() as usize,
    );
    if nt == 0 {
        return SharedSurface::default();
    }

    // Pass 2: generate into disjoint slices, one job per layer.
    let mut positions = vec![Vec3::ZERO; nv];
    let mut triangles = vec![[0u32; 3]; nt];
    let mut face_labels = vec![[0u16; 2]; nt];
    let mut jobs = Vec::with_capacity(cz);
    {
        let (mut pr, mut tr, mut lr) =
            (&mut positions[..], &mut triangles[..], &mut face_labels[..]);
        for kk in 0..cz {
            let (r0, r1) = (kk * cy, (kk + 1) * cy);
            let (p, p2) = pr.split_at_mut((vbase[r1] - vbase[r0]) as usize);
            let nt = (tbase[r1] - tbase[r0]) as usize;
            let (tt, t2) = tr.split_at_mut(nt);
            let (ll, l2) = lr.split_at_mut(nt);
            (pr, tr, lr) = (p2, t2, l2);
            jobs.push((kk, p, tt, ll));
        }
    }
    let flip = grid.is_left_handed();
    let row_of = |jj: usize, kk: usize| kk * cy + jj;
    jobs.into_par_iter().for_each(|(kk, pos, tris, fls)| {
        let k = kk as isize - 1;
        let v0 = vbase[kk * cy];
        let mut to = 0usize;
        for jj in 0..cy {
            let j = jj as isize - 1;
            let r = row_of(jj, kk);
            // The rows owning the corners: corner c lives in row (jj + y, kk + z).
            let nb: [usize; 4] = std::array::from_fn(|q| {
                let (dy, dz) = (q & 1, q >> 1);
                if jj + dy < cy && kk + dz < cz {
                    row_of(jj + dy, kk + dz)
                } else {
                    usize::MAX
                }
            });
            let mut cursor = [0usize; 8];
            let mut vo = (vbase[r] - v0) as usize;
            for e in &rows[r] {
                let i = e.i as usize;
                let p = DVec3::new(i as f64 - 1.0, j as f64, k as f64);
                let mut m = e.mask;
                while m != 0 {
                    let b = m.trailing_zeros() as usize;
                    m &= m - 1;
                    pos[vo] = grid.to_world(p + t.offset[b]).as_vec3();
                    vo += 1;
                }
                // Owner entries of the 8 corners (None when the corner's cube is uniform).
                let mut owner: [Option<(u32, &Entry)>; 8] = [None; 8];
                for (c, o) in owner.iter_mut().enumerate() {
                    let rr = nb[c >> 1];
                    if rr == usize::MAX {
                        continue;
                    }
                    let want = (i + (c & 1)) as u32;
                    let row = &rows[rr];
                    let cur = &mut cursor[c];
                    while *cur < row.len() && row[*cur].i < want {
                        *cur += 1;
                    }
                    if *cur < row.len() && row[*cur].i == want {
                        *o = Some((vbase[rr], &row[*cur]));
                    }
                }
                let id = |c: u8, bit: u8| -> u32 {
                    let (base, en) = owner[c as usize].expect("active element has an owner");
                    debug_assert!(en.mask & (1 << bit) != 0);
                    base + en.vcum + (en.mask & ((1u32 << bit) - 1)).count_ones()
                };
                let mut l = [0u16; 8];
                for (c, v) in l.iter_mut().enumerate() {
                    *v = lat.at(
                        i as isize - 1 + (c & 1) as isize,
                        j + ((c >> 1) & 1) as isize,
                        k + (c >> 2) as isize,
                    );
                }
                for (q, w) in t.work.iter().enumerate() {
                    if e.mask & (1 << (TET_BITS + q as u32)) == 0 {
                        continue;
                    }
                    let ct = id(0, (TET_BITS + q as u32) as u8);
                    for ew in w {
                        let (la, lb) = (l[ew.a as usize], l[ew.b as usize]);
                        if la == lb {
                            continue;
                        }
                        let me = id(ew.a, ew.edge_bit);
                        for &(fc, fbit, a_to_b) in &ew.faces {
                            let cf = id(fc, fbit);
                            // Normal from a's label into b's; canonical inside = larger.
                            let mut fwd = a_to_b == (la > lb);
                            if flip {
                                fwd = !fwd;
                            }
                            tris[to] = if fwd { [me, cf, ct] } else { [me, ct, cf] };
                            fls[to] = [la.max(lb), la.min(lb)];
                            to += 1;
                        }
                    }
                }
            }
            debug_assert_eq!(vo as u32, vbase[r + 1] - v0);
        }
        debug_assert_eq!(to, tris.len());
    });
    SharedSurface {
        positions,
        triangles,
        face_labels,
    }
}

/// The label surfaces of a [`SharedSurface`] as separate meshes, in label order: a
/// convenience for callers that want one [`Mesh`] per label (e.g. a `.vtm` writer).
pub fn label_meshes(s: &SharedSurface) -> Vec<(u16, Mesh)> {
    s.labels()
        .into_iter()
        .map(|l| (l, s.label_mesh(l).0))
        .collect()
}
