//! World placement through NIfTI on disk: the oblique, far-from-origin sphere phantom is
//! written with the NIfTI writer, read back, extracted, and the surface's centroid must
//! be within 0.05 mm of the analytic centre. This catches axis-order, Fortran-order and
//! RAS/LPS mistakes anywhere between the phantom and the mesh.

use glam::DVec3;
use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::io::{nifti, Image};
use medsurf::mesh::Mesh;
use medsurf::phantom;

/// Centroid of the solid enclosed by a closed mesh (signed tetrahedra).
fn solid_centroid(m: &Mesh) -> DVec3 {
    let (mut c, mut v) = (DVec3::ZERO, 0.0);
    for f in 0..m.num_faces() {
        let [a, b, d] = m.tri(f);
        let w = a.dot(b.cross(d)) / 6.0;
        c += w * (a + b + d) / 4.0;
        v += w;
    }
    c / v
}

#[test]
fn oblique_sphere_lands_where_the_truth_is() {
    let ph = phantom::load("sphere-oblique").unwrap();
    let truth = ph.exact_centroid(1).expect("sphere centre is analytic");
    assert!(
        truth.length() > 100.0,
        "the phantom must sit far from the origin"
    );
    let dir = tempfile::tempdir().unwrap();
    for file in ["s.nii", "s.nii.gz"] {
        let path = dir.path().join(file);
        nifti::write_labels(&path, &ph.voxelise().volume).unwrap();
        let (img, _) = nifti::read(&path).unwrap();
        let Image::Labels(lm) = img else {
            panic!("labels expected")
        };
        let m = marching_cubes(&lm.mask_of(1), &McOptions::default());
        let c = solid_centroid(&m);
        let err = (c - truth).length();
        eprintln!("{file}: centroid error {err:.4} mm");
        assert!(
            err < 0.05,
            "{file}: centroid {c} vs truth {truth} ({err} mm)"
        );
    }
}
