//! Write-speed measurement (ignored; run with
//! `cargo run --release --example io_bench`).
//!
//! A 1.31 M-triangle icosphere (level 8, 655 362 vertices) with one I32 cell array, written
//! as `.vtp` (zlib / raw), legacy `.vtk`, `.stl`, and for comparison through vtkio's XML
//! writer (raw and zlib) and vtkio's legacy big-endian writer (model conversion included).

#[path = "../tests/io_support/mod.rs"]
mod io_support;

use glam::Vec3;
use medsurf::io::stl::write_stl;
use medsurf::io::vtk::{write_legacy, write_vtp, VtkWriteOptions};
use medsurf::io::Space;
use medsurf::mesh::{Attribute, Mesh};
use std::time::Instant;
use vtkio::model::{
    Attribute as VA, Attributes, ByteOrder, DataArray, DataSet, ElementType, IOBuffer,
    PolyDataPiece, Version, VertexNumbers, Vtk,
};

fn vtkio_model(m: &Mesh, legacy: bool) -> Vtk {
    let points: Vec<f32> = m.positions.iter().flat_map(|p| p.to_array()).collect();
    let polys = if legacy {
        VertexNumbers::Legacy {
            num_cells: m.triangles.len() as u32,
            vertices: m
                .triangles
                .iter()
                .flat_map(|t| [3, t[0], t[1], t[2]])
                .collect(),
        }
    } else {
        VertexNumbers::XML {
            connectivity: m.triangles.iter().flat_map(|t| t.map(u64::from)).collect(),
            offsets: (1..=m.triangles.len() as u64).map(|i| 3 * i).collect(),
        }
    };
    let cell = m
        .cell_data
        .iter()
        .filter_map(|(n, a)| match a {
            Attribute::I32(v) => Some(VA::DataArray(DataArray {
                name: n.clone(),
                elem: ElementType::Scalars {
                    num_comp: 1,
                    lookup_table: None,
                },
                data: IOBuffer::I32(v.clone()),
            })),
            _ => None,
        })
        .collect();
    Vtk {
        version: if legacy {
            Version::new_legacy(4, 2)
        } else {
            Version::new_xml(1, 0)
        },
        title: "medsurf SPACE=LPS".into(),
        byte_order: if legacy {
            ByteOrder::BigEndian
        } else {
            ByteOrder::LittleEndian
        },
        file_path: None,
        data: DataSet::inline(PolyDataPiece {
            points: IOBuffer::F32(points),
            polys: Some(polys),
            data: Attributes {
                point: vec![],
                cell,
            },
            ..Default::default()
        }),
    }
}

fn time<F: FnMut()>(label: &str, path: &std::path::Path, mut f: F) {
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let t = Instant::now();
        f();
        best = best.min(t.elapsed().as_secs_f64());
    }
    let size = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    println!(
        "{label:<28} {:>8.1} ms  {:>7.1} MB",
        best * 1e3,
        size as f64 / 1e6
    );
}

fn main() {
    let mut m = io_support::icosphere(8, 100.0, Vec3::new(1.0, 2.0, 3.0));
    m.point_data.clear();
    m.cell_data.retain(|(n, _)| n == "label");
    println!(
        "mesh: {} vertices, {} triangles, threads {}",
        m.num_vertices(),
        m.num_faces(),
        rayon::current_num_threads()
    );
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let z = VtkWriteOptions {
        space: Space::Lps,
        compress: true,
    };
    let raw = VtkWriteOptions {
        space: Space::Lps,
        compress: false,
    };
    time("medsurf .vtp zlib", &d.join("a.vtp"), || {
        write_vtp(&d.join("a.vtp"), &m, &z).unwrap()
    });
    time("medsurf .vtp raw", &d.join("b.vtp"), || {
        write_vtp(&d.join("b.vtp"), &m, &raw).unwrap()
    });
    time("medsurf .vtk legacy BE", &d.join("c.vtk"), || {
        write_legacy(&d.join("c.vtk"), &m, &z).unwrap()
    });
    time("medsurf .stl", &d.join("d.stl"), || {
        write_stl(&d.join("d.stl"), &m, Space::Lps).unwrap()
    });
    time("vtkio XML .vtp (default)", &d.join("e.vtp"), || {
        vtkio_model(&m, false).export(d.join("e.vtp")).unwrap()
    });
    time("vtkio XML .vtp zlib 5", &d.join("f.vtp"), || {
        vtkio_model(&m, false)
            .try_into_xml_format(vtkio::xml::Compressor::ZLib, 5)
            .unwrap()
            .export(d.join("f.vtp"))
            .unwrap()
    });
    time("vtkio legacy .vtk BE", &d.join("g.vtk"), || {
        vtkio_model(&m, true).export_be(d.join("g.vtk")).unwrap()
    });
    // vtkio does not fsync; medsurf's atomic writes do. Same again with an fsync, for fairness.
    let sync = |p: &std::path::Path| std::fs::File::open(p).unwrap().sync_all().unwrap();
    time("vtkio XML .vtp raw + fsync", &d.join("e.vtp"), || {
        vtkio_model(&m, false).export(d.join("e.vtp")).unwrap();
        sync(&d.join("e.vtp"))
    });
    time("vtkio legacy BE + fsync", &d.join("g.vtk"), || {
        vtkio_model(&m, true).export_be(d.join("g.vtk")).unwrap();
        sync(&d.join("g.vtk"))
    });
    // Reading back, for reference.
    for f in ["a.vtp", "b.vtp", "c.vtk", "d.stl"] {
        let t = Instant::now();
        let r = medsurf::io::vtk::read_mesh(&d.join(f)).unwrap();
        println!(
            "read_mesh {f:<18} {:>8.1} ms",
            t.elapsed().as_secs_f64() * 1e3
        );
        assert_eq!(r.num_faces(), m.num_faces());
    }
}
