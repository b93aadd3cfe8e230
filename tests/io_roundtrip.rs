//! Write → `read_mesh` round trips, empty meshes, bad meshes and the atomic-write guarantee.

mod io_support;

use glam::Vec3;
use io_support::*;
use medsurf::io::stl::write_stl;
use medsurf::io::vtk::{read_mesh, write_legacy, write_vtm, write_vtp, VtkWriteOptions};
use medsurf::io::Space;
use medsurf::mesh::{Attribute, Mesh};
use std::path::Path;

fn opts(space: Space, compress: bool) -> VtkWriteOptions {
    VtkWriteOptions { space, compress }
}

fn assert_same_geometry(a: &Mesh, b: &Mesh) {
    assert_eq!(a.positions.len(), b.positions.len());
    assert_eq!(a.triangles, b.triangles);
    // f32 exact: LPS↔RAS only flips signs.
    assert!(a
        .positions
        .iter()
        .zip(&b.positions)
        .all(|(p, q)| p.to_array() == q.to_array()));
}

fn assert_attrs(a: &[(String, Attribute)], b: &[(String, Attribute)]) {
    assert_eq!(
        a.len(),
        b.len(),
        "{:?} vs {:?}",
        a.iter().map(|x| &x.0).collect::<Vec<_>>(),
        b.iter().map(|x| &x.0).collect::<Vec<_>>()
    );
    for (name, attr) in a {
        let got = medsurf::mesh::attribute(b, name)
            .unwrap_or_else(|| panic!("attribute {name} lost"))
            .clone();
        assert_eq!(&got, attr, "attribute {name}");
    }
}

#[test]
fn vtp_roundtrip_compressed_and_raw_both_frames() {
    let dir = tempfile::tempdir().unwrap();
    // > 65536 vertices, so positions span several compression blocks.
    let mesh = icosphere(7, 40.0, Vec3::new(10.0, -20.0, 30.0));
    assert!(mesh.num_vertices() > 65536);
    for space in [Space::Lps, Space::Ras] {
        for compress in [true, false] {
            let p = dir.path().join(format!("m_{}_{compress}.vtp", space.tag()));
            write_vtp(&p, &mesh, &opts(space, compress)).unwrap();
            let back = read_mesh(&p).unwrap();
            assert_same_geometry(&mesh, &back);
            assert_attrs(&mesh.point_data, &back.point_data);
            assert_attrs(&mesh.cell_data, &back.cell_data);
            let text = std::fs::read(&p).unwrap();
            let head = String::from_utf8_lossy(&text[..600]);
            assert!(head.contains(&format!("SPACE={}", space.tag())), "{head}");
        }
    }
}

#[test]
fn vtp_output_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = icosphere(6, 10.0, Vec3::ZERO);
    let (a, b) = (dir.path().join("a.vtp"), dir.path().join("b.vtp"));
    write_vtp(&a, &mesh, &VtkWriteOptions::default()).unwrap();
    write_vtp(&b, &mesh, &VtkWriteOptions::default()).unwrap();
    assert_eq!(std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
}

#[test]
fn legacy_roundtrip_both_frames() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = icosphere(3, 5.0, Vec3::new(1.0, 2.0, 3.0));
    for space in [Space::Lps, Space::Ras] {
        let p = dir.path().join(format!("m_{}.vtk", space.tag()));
        write_legacy(&p, &mesh, &opts(space, true)).unwrap();
        let text = std::fs::read(&p).unwrap();
        assert!(text.starts_with(
            format!(
                "# vtk DataFile Version 4.2\nmedsurf output SPACE={}\nBINARY\n",
                space.tag()
            )
            .as_bytes()
        ));
        let back = read_mesh(&p).unwrap();
        assert_same_geometry(&mesh, &back);
        assert_attrs(&mesh.point_data, &back.point_data);
        assert_attrs(&mesh.cell_data, &back.cell_data);
    }
}

#[test]
fn stl_roundtrip_welds_and_converts() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = icosphere(3, 5.0, Vec3::new(1.0, 2.0, 3.0));
    for space in [Space::Lps, Space::Ras] {
        let p = dir.path().join(format!("m_{}.stl", space.tag()));
        write_stl(&p, &mesh, space).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(bytes.len(), 84 + 50 * mesh.num_faces());
        assert!(String::from_utf8_lossy(&bytes[..80]).contains(&format!("SPACE={}", space.tag())));
        // Facet normals point outward (away from the sphere centre, in the written frame).
        let centre = space.from_lps(Vec3::new(1.0, 2.0, 3.0));
        for rec in bytes[84..].chunks_exact(50).take(50) {
            let f = |o: usize| f32::from_le_bytes(rec[o..o + 4].try_into().unwrap());
            let n = Vec3::new(f(0), f(4), f(8));
            let a = Vec3::new(f(12), f(16), f(20));
            assert!((n.length() - 1.0).abs() < 1e-6);
            assert!(n.dot(a - centre) > 0.0);
        }
        let back = read_mesh(&p).unwrap();
        // Welded: the sphere's vertices come back once each, in first-use order.
        assert_eq!(back.num_vertices(), mesh.num_vertices());
        assert_eq!(back.num_faces(), mesh.num_faces());
        for f in 0..mesh.num_faces() {
            assert_eq!(mesh.tri(f), back.tri(f));
        }
    }
}

#[test]
fn empty_mesh_writes_valid_files() {
    let dir = tempfile::tempdir().unwrap();
    let empty = Mesh::default();
    for (name, compress) in [("e.vtp", true), ("r.vtp", false), ("e.vtk", true)] {
        let p = dir.path().join(name);
        if name.ends_with(".vtp") {
            write_vtp(&p, &empty, &opts(Space::Lps, compress)).unwrap();
        } else {
            write_legacy(&p, &empty, &opts(Space::Lps, compress)).unwrap();
        }
        let back = read_mesh(&p).unwrap();
        assert_eq!(back, empty, "{name}");
    }
    let p = dir.path().join("e.stl");
    write_stl(&p, &empty, Space::Lps).unwrap();
    assert_eq!(std::fs::metadata(&p).unwrap().len(), 84);
    assert_eq!(read_mesh(&p).unwrap(), empty);
    write_vtm(
        &dir.path().join("none.vtm"),
        &[],
        &VtkWriteOptions::default(),
    )
    .unwrap();
    write_vtm(
        &dir.path().join("one.vtm"),
        &[("empty".into(), empty)],
        &VtkWriteOptions::default(),
    )
    .unwrap();
}

#[test]
fn bad_meshes_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut bad = icosphere(1, 1.0, Vec3::ZERO);
    bad.triangles.push([0, 1, 1000]);
    let p = dir.path().join("bad.vtp");
    let e = write_vtp(&p, &bad, &VtkWriteOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("bad.vtp") && e.contains("1000"), "{e}");
    assert!(write_legacy(
        &dir.path().join("bad.vtk"),
        &bad,
        &VtkWriteOptions::default()
    )
    .is_err());
    assert!(write_stl(&dir.path().join("bad.stl"), &bad, Space::Lps).is_err());
    let mut bad_attr = icosphere(1, 1.0, Vec3::ZERO);
    bad_attr
        .cell_data
        .push(("short".into(), Attribute::F32(vec![1.0])));
    let e = write_vtp(&p, &bad_attr, &VtkWriteOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("short"), "{e}");
    assert!(listing(dir.path()).is_empty(), "{:?}", listing(dir.path()));
}

#[test]
fn read_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    for (name, content) in [
        ("junk.vtp", &b"not xml at all"[..]),
        ("trunc.stl", &[0u8; 90][..]),
        (
            "junk.vtk",
            &b"# vtk DataFile Version 4.2\nx\nBINARY\nDATASET POLYDATA\nPOINTS 10 float\n"[..],
        ),
        ("x.obj", &b""[..]),
    ] {
        let p = dir.path().join(name);
        std::fs::write(&p, content).unwrap();
        let e = read_mesh(&p).unwrap_err().to_string();
        assert!(e.contains(name), "{e}");
    }
    // Truncated compressed vtp.
    let p = dir.path().join("cut.vtp");
    write_vtp(
        &p,
        &icosphere(4, 1.0, Vec3::ZERO),
        &VtkWriteOptions::default(),
    )
    .unwrap();
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    let e = read_mesh(&p).unwrap_err().to_string();
    assert!(e.contains("cut.vtp"), "{e}");
    assert!(read_mesh(Path::new("/nonexistent/x.vtp"))
        .unwrap_err()
        .to_string()
        .contains("/nonexistent/x.vtp"));
}

#[test]
fn writes_into_missing_folder_fail_and_leave_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no_such_dir");
    let mesh = icosphere(1, 1.0, Vec3::ZERO);
    let o = VtkWriteOptions::default();
    let e = write_vtp(&missing.join("a.vtp"), &mesh, &o)
        .unwrap_err()
        .to_string();
    assert!(e.contains("a.vtp"), "{e}");
    assert!(write_legacy(&missing.join("a.vtk"), &mesh, &o).is_err());
    assert!(write_stl(&missing.join("a.stl"), &mesh, Space::Lps).is_err());
    assert!(write_vtm(&missing.join("a.vtm"), &[("x".into(), mesh)], &o).is_err());
    assert!(!missing.exists());
    assert!(listing(dir.path()).is_empty());
}

#[test]
fn overwrite_leaves_old_or_new_content_and_no_temp_files() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.vtp");
    let small = icosphere(1, 1.0, Vec3::ZERO);
    let big = icosphere(5, 2.0, Vec3::ZERO);
    write_vtp(&p, &small, &VtkWriteOptions::default()).unwrap();
    let old = std::fs::read(&p).unwrap();
    // A failing write (bad mesh) leaves the old file untouched.
    let mut bad = big.clone();
    bad.triangles[0][0] = u32::MAX;
    assert!(write_vtp(&p, &bad, &VtkWriteOptions::default()).is_err());
    assert_eq!(std::fs::read(&p).unwrap(), old);
    // While another thread rewrites the file repeatedly, every read sees a whole file.
    std::thread::scope(|s| {
        let writer = s.spawn(|| {
            for i in 0..20 {
                let m = if i % 2 == 0 { &big } else { &small };
                write_vtp(&p, m, &VtkWriteOptions::default()).unwrap();
            }
        });
        while !writer.is_finished() {
            let m = read_mesh(&p).unwrap();
            assert!(m.num_faces() == small.num_faces() || m.num_faces() == big.num_faces());
        }
    });
    assert_eq!(listing(dir.path()), vec!["m.vtp".to_string()]);
}

#[test]
fn vtm_writes_sanitized_block_files_then_index() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("organs.vtm");
    let blocks = vec![
        ("liver".to_string(), icosphere(2, 5.0, Vec3::ZERO)),
        (
            "left kidney/../x".to_string(),
            icosphere(1, 2.0, Vec3::X * 20.0),
        ),
        ("".to_string(), icosphere(1, 1.0, Vec3::Y * 20.0)),
    ];
    write_vtm(&p, &blocks, &VtkWriteOptions::default()).unwrap();
    assert_eq!(
        listing(&dir.path().join("organs")),
        vec!["0_liver.vtp", "1_left_kidney_.._x.vtp", "2_block.vtp"]
    );
    let x = std::fs::read_to_string(&p).unwrap();
    assert!(
        x.contains(r#"<DataSet index="0" name="liver" file="organs/0_liver.vtp"/>"#),
        "{x}"
    );
    assert!(x.contains(r#"name="left kidney/../x""#), "{x}");
    for (i, f) in ["0_liver.vtp", "1_left_kidney_.._x.vtp", "2_block.vtp"]
        .iter()
        .enumerate()
    {
        let m = read_mesh(&dir.path().join("organs").join(f)).unwrap();
        assert_same_geometry(&blocks[i].1, &m);
    }
}

#[test]
fn ras_files_read_back_in_lps() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = icosphere(2, 3.0, Vec3::new(5.0, 6.0, 7.0));
    let ras = to_ras(&mesh);
    let p = dir.path().join("r.vtp");
    write_vtp(&p, &mesh, &opts(Space::Ras, false)).unwrap();
    // The raw file holds RAS coordinates: read it as if untagged by stripping the tags.
    let bytes = std::fs::read(&p).unwrap();
    let text = String::from_utf8_lossy(&bytes).into_owned();
    assert!(text.contains("82 65 83 0"));
    let untagged: Vec<u8> = replace_bytes(
        &replace_bytes(&bytes, b"82 65 83 0", b"76 80 83 0"),
        b"SPACE=RAS",
        b"SPACE=LPS",
    );
    let q = dir.path().join("u.vtp");
    std::fs::write(&q, untagged).unwrap();
    assert_same_geometry(&ras, &read_mesh(&q).unwrap());
    let back = read_mesh(&p).unwrap();
    assert_same_geometry(&mesh, &back);
    assert_attrs(&mesh.point_data, &back.point_data);
}

fn replace_bytes(h: &[u8], from: &[u8], to: &[u8]) -> Vec<u8> {
    let i = h.windows(from.len()).position(|w| w == from).unwrap();
    [&h[..i], to, &h[i + from.len()..]].concat()
}
