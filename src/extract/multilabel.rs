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
//! - A. Doi, A. Koide, "An efficient method of triangulating equi-valued surfaces by using
//!   tetrahedral cells", IEICE Transactions E74-D(1), 1991 — marching tetrahedra, used
//!   (with edge midpoints) by the default hybrid where only 2 labels meet.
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
//! that point.
//!
//! [`MultilabelMethod::DualCells`] (pure Nielson–Franke): the barycentric subdivision of a
//! tetrahedron gives each corner the 6 of its 24 sub-tetrahedra that touch it; a voxel's
//! region is its barycentric dual cell. For each tetrahedron edge `e = (v1, v2)` with
//! different labels, the two sub-faces `(m_e, c_f, c_t)` (edge midpoint, face centroid,
//! tetrahedron centroid) for the two faces `f ⊃ e` are emitted. All sub-tetrahedra have
//! equal volume, so every label encloses exactly `count × voxel volume`.
//!
//! [`MultilabelMethod::Hybrid`] (default) keeps that complex only where 3+ labels meet:
//! - a tetrahedron with 2 labels gets marching tetrahedra on the edge midpoints: a 1–3 split
//!   the triangle of the odd corner's 3 edge midpoints, a 2–2 split `{A1, A2} | {B1, B2}`
//!   the quad `m(A1B1), m(A1B2), m(A2B2), m(A2B1)` as 2 triangles (no centroid);
//! - a tetrahedron with 3+ labels gets a cone from `c_t` over the curves on its 4 faces: a
//!   face with 2 labels (odd corner `o`) contributes the segment `m(o,p1) – m(o,p2)`, a face
//!   with 3 labels the three segments `m_xy – c_f`; each segment between labels `u | v`
//!   gives the triangle `(segment, c_t)` between `u | v`.
//!
//! This is the dual-cell complex with the interior vertices of single-interface discs
//! (`c_f` of 2-label faces, `c_t` of 2-label tetrahedra) removed and the discs
//! re-triangulated on the same boundary, so each label's surface stays closed and
//! 2-manifold: on a face, the curve depends only on that face's labels (neighbours agree);
//! in a tetrahedron with 3+ labels every label's part of the tetrahedron boundary is
//! connected (all corners are pairwise adjacent), so the cone over its boundary curve is one
//! disc. A flat interface on a lattice plane between voxel layers has all its vertices on
//! that plane (8 triangles per lattice square, MC has 2, dual cells 40). The volume is no
//! longer the voxel count: it differs only inside the label's cut tetrahedra (the
//! midpoint triangles cut convex corners, about half as much as marching cubes).
//!
//! Orientation (both methods): each triangle's plane passes through the midpoint of an
//! edge whose corners carry the two labels it separates and does not contain that edge,
//! so the corners are strictly on opposite sides; the winding is chosen from the sign of
//! `n · (corner_small − corner_large)` in index space (normal out of the larger label) and
//! flipped for left-handed grids.
//!
//! Checked by `tests/multilabel.rs` (proptest on 400 random maps for both methods: every
//! label closed, 2-manifold, shared faces identical, volume exact (dual cells) or within
//! the cut tetrahedra's volume (hybrid); planarity of a flat interface; phantoms).
//!
//! # Contract
//! - Input: a label map; labels not in `labels` count as background (an empty list keeps
//!   every non-zero label). Output: a [`SharedSurface`] in world LPS mm (`f32`), every
//!   face stored once with `[inside, outside]`, `inside > outside`, normal out of `inside`
//!   (the winding is flipped when the grid is left-handed, so this holds in world).
//! - Vertices: one per cut lattice edge (midpoint); a face centroid per tetrahedron face
//!   with 3 labels (dual cells: with 2+) and a tetrahedron centroid per tetrahedron with
//!   3+ labels (dual cells: 2+); each mapped by [`crate::volume::Grid::to_world`] in `f64`
//!   and shared by every face and label using it.
//! - Deterministic and identical for any number of rayon threads: vertices are numbered in
//!   (k, j, i) order of their base cube, then by a fixed element order inside the cube.
//! - Size: hybrid ~3–3.7× marching cubes on the same labels, dual cells ~15× (measured in
//!   `docs/multilabel.md`); meant to be smoothed and decimated per interface.
//!
//! # Implementation
//! Two passes over z-layers of cubes in parallel. Pass 1 reads each cube's 8 labels and,
//! for non-uniform cubes, records the bit mask of its *owned* active elements (7 edges, 12
//! faces, 6 tetrahedra with this base point) and counts the triangles its tetrahedra emit
//! (one function, `tet_triangles`, lists a tetrahedron's triangles for both passes);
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

/// Which surface [`separating_surface`] builds (see the module docs).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MultilabelMethod {
    /// Marching tetrahedra with edge-midpoint vertices in tetrahedra with 2 labels, the
    /// Nielson–Franke cone (face and tetrahedron centroids) only where 3+ labels meet:
    /// ~4× fewer triangles than [`MultilabelMethod::DualCells`], flat on lattice planes.
    #[default]
    Hybrid,
    /// Pure Nielson–Franke: the boundaries of the barycentric dual cells (exact voxel
    /// volume, ~15× the triangles of marching cubes, corrugated on flat interfaces).
    DualCells,
}

/// Options of [`separating_surface`]. The split diagonal is fixed to `(0,0,0)–(1,1,1)` of
/// every cube (it only changes which of two equivalent triangulations a pattern gets).
#[derive(Debug, Clone, Default)]
pub struct MultilabelOptions {
    /// Surface construction; default [`MultilabelMethod::Hybrid`].
    pub method: MultilabelMethod,
}

/// Number of owned element kinds per lattice point: 7 edges, 12 faces, 6 tetrahedra.
const EDGE_BITS: u32 = 0;
const FACE_BITS: u32 = 7;
const TET_BITS: u32 = 19;

/// A vertex element: the cube corner owning it and its kind bit there.
#[derive(Debug, Clone, Copy, Default)]
struct Elem {
    owner: u8,
    bit: u8,
}

/// One Kuhn tetrahedron of the cube: its corners (cube corner codes, bit 0 = +x, 1 = +y,
/// 2 = +z, increasing along the chain), the midpoint element of each edge `(i, j)`, the
/// centroid element of the face opposite each corner, and its own centroid element.
#[derive(Debug, Clone, Copy, Default)]
struct Tet {
    c: [u8; 4],
    edge: [[Elem; 4]; 4],
    face: [Elem; 4],
    centroid: Elem,
}

struct Tables {
    /// Index-space offset of each owned element's vertex from its base point.
    offset: [DVec3; 25],
    /// Corners `(base, +A, +A+B)` of each face kind.
    face_corners: [[u8; 3]; 12],
    tets: [Tet; 6],
}

fn corner_vec(c: u8) -> DVec3 {
    DVec3::new((c & 1) as f64, ((c >> 1) & 1) as f64, ((c >> 2) & 1) as f64)
}

impl Tables {
    /// Cube-local index-space position of an element's vertex.
    #[inline]
    fn local(&self, e: Elem) -> DVec3 {
        corner_vec(e.owner) + self.offset[e.bit as usize]
    }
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
        let mut tets = [Tet::default(); 6];
        for (q, p) in perms.iter().enumerate() {
            let c1 = 1u8 << p[0];
            let c2 = c1 | 1 << p[1];
            let c = [0, c1, c2, 7];
            offset[TET_BITS as usize + q] = c.iter().map(|&c| corner_vec(c)).sum::<DVec3>() / 4.0;
            let t = &mut tets[q];
            t.c = c;
            t.centroid = Elem {
                owner: 0,
                bit: (TET_BITS + q as u32) as u8,
            };
            for i in 0..4 {
                for j in i + 1..4 {
                    // Chains increase, so c[j] = c[i] | d: the edge's base is c[i].
                    let d = c[i] ^ c[j];
                    let e = Elem {
                        owner: c[i],
                        bit: (EDGE_BITS + d as u32 - 1) as u8,
                    };
                    t.edge[i][j] = e;
                    t.edge[j][i] = e;
                }
                let u: Vec<u8> = (0..4).filter(|&m| m != i).map(|m| c[m]).collect();
                let kind = face_index[((u[1] ^ u[0]) | (u[2] ^ u[1]) << 3) as usize];
                assert!(kind != u8::MAX);
                t.face[i] = Elem {
                    owner: u[0],
                    bit: FACE_BITS as u8 + kind,
                };
            }
        }
        Tables {
            offset,
            face_corners,
            tets,
        }
    })
}

/// Number of distinct values among `v`.
#[inline]
fn distinct(v: &[u16]) -> usize {
    (0..v.len()).filter(|&i| !v[..i].contains(&v[i])).count()
}

/// The triangles of one tetrahedron with corner labels `lab` (see the module docs), each
/// as its 3 vertex elements (unoriented) and two tetrahedron corners `(u, v)` with
/// different labels whose edge midpoint lies on the triangle's plane (the labels it
/// separates; they orient it). The single source of the triangle list for both passes.
#[inline]
fn tet_triangles(
    t: &Tet,
    lab: [u16; 4],
    method: MultilabelMethod,
    mut out: impl FnMut([Elem; 3], usize, usize),
) {
    let n = distinct(&lab);
    if n == 1 {
        return;
    }
    let m = |i: usize, j: usize| t.edge[i][j];
    if n == 2 && method == MultilabelMethod::Hybrid {
        // Marching tetrahedra on the midpoints.
        let same: Vec<usize> = (0..4).filter(|&i| lab[i] == lab[0]).collect();
        let other: Vec<usize> = (0..4).filter(|&i| lab[i] != lab[0]).collect();
        let odd = match (same.len(), other.len()) {
            (1, _) => Some(0),
            (_, 1) => Some(other[0]),
            _ => None,
        };
        match odd {
            Some(o) => {
                let r: Vec<usize> = (0..4).filter(|&i| i != o).collect();
                out([m(o, r[0]), m(o, r[1]), m(o, r[2])], o, r[0]);
            }
            None => {
                let (a1, a2, b1, b2) = (same[0], same[1], other[0], other[1]);
                out([m(a1, b1), m(a1, b2), m(a2, b2)], a1, b1);
                out([m(a1, b1), m(a2, b2), m(a2, b1)], a1, b1);
            }
        }
        return;
    }
    // Cone from the tetrahedron centroid over the curves on its 4 faces.
    for k in 0..4 {
        let f: [usize; 3] = match k {
            0 => [1, 2, 3],
            1 => [0, 2, 3],
            2 => [0, 1, 3],
            _ => [0, 1, 2],
        };
        let fl = f.map(|i| lab[i]);
        let nf = distinct(&fl);
        if nf == 1 {
            continue;
        }
        if nf == 2 && method == MultilabelMethod::Hybrid {
            let o = if fl[0] != fl[1] && fl[0] != fl[2] {
                0
            } else if fl[1] != fl[0] {
                1
            } else {
                2
            };
            let (o, p1, p2) = (f[o], f[(o + 1) % 3], f[(o + 2) % 3]);
            out([m(o, p1), m(o, p2), t.centroid], o, p1);
        } else {
            for (x, y) in [(f[0], f[1]), (f[1], f[2]), (f[0], f[2])] {
                if lab[x] != lab[y] {
                    out([m(x, y), t.face[k], t.centroid], x, y);
                }
            }
        }
    }
}

/// Owned active mask and triangle count of a cube with corner labels `l`.
#[inline]
fn classify(t: &Tables, l: &[u16; 8], method: MultilabelMethod) -> (u32, u32) {
    let dual = method == MultilabelMethod::DualCells;
    let mut mask = 0u32;
    for d in 1..8 {
        if l[0] != l[d] {
            mask |= 1 << (EDGE_BITS + d as u32 - 1);
        }
    }
    for (f, c) in t.face_corners.iter().enumerate() {
        let n = distinct(&c.map(|c| l[c as usize]));
        if n == 3 || (dual && n == 2) {
            mask |= 1 << (FACE_BITS + f as u32);
        }
    }
    let mut tris = 0;
    for (q, tet) in t.tets.iter().enumerate() {
        let lab = tet.c.map(|c| l[c as usize]);
        let n = distinct(&lab);
        if n >= 3 || (dual && n == 2) {
            mask |= 1 << (TET_BITS + q as u32);
        }
        tet_triangles(tet, lab, method, |_, _, _| tris += 1);
    }
    (mask, tris)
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

/// The separating surface of `map` (see the module docs): one closed 2-manifold surface per
/// label, interfaces shared. `labels` lists the labels to extract (others count as
/// background 0); an empty list means every non-zero label.
pub fn separating_surface(
    map: &LabelMap,
    labels: &[u16],
    opts: &MultilabelOptions,
) -> SharedSurface {
    let method = opts.method;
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
                    let (mask, tris) = classify(t, &l, method);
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
                for tet in &t.tets {
                    let lab = tet.c.map(|c| l[c as usize]);
                    tet_triangles(tet, lab, method, |el, u, v| {
                        let p = el.map(|e| t.local(e));
                        let nrm = (p[1] - p[0]).cross(p[2] - p[0]);
                        let (lu, lv) = (lab[u], lab[v]);
                        let (cu, cv) = (corner_vec(tet.c[u]), corner_vec(tet.c[v]));
                        // Normal out of the larger label (canonical inside).
                        let out_dir = if lu > lv { cv - cu } else { cu - cv };
                        let dot = nrm.dot(out_dir);
                        debug_assert!(dot.abs() > 1e-9, "degenerate triangle");
                        let ids = el.map(|e| id(e.owner, e.bit));
                        tris[to] = if (dot > 0.0) != flip {
                            ids
                        } else {
                            [ids[0], ids[2], ids[1]]
                        };
                        fls[to] = [lu.max(lv), lu.min(lv)];
                        to += 1;
                    });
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
    let labels = s.labels();
    let meshes = s.label_meshes_of(&labels);
    labels
        .into_iter()
        .zip(meshes)
        .map(|(l, (m, _))| (l, m))
        .collect()
}
