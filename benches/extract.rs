//! Criterion benches of the extractors on a 128³ many-sphere mask (generated here).
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use medsurf::extract::cuberille::{cuberille, CuberilleOptions};
use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::volume::{Grid, Volume};
use std::hint::black_box;

/// 128³ mask: 40 spheres of radius 4..16 voxels at pseudo-random centres.
fn spheres(n: usize) -> Volume<u8> {
    let mut s = 0x9E37_79B9_7F4A_7C15u64;
    let mut rnd = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let balls: Vec<([f64; 3], f64)> = (0..40)
        .map(|_| {
            let c = [rnd() * n as f64, rnd() * n as f64, rnd() * n as f64];
            (c, 4.0 + 12.0 * rnd())
        })
        .collect();
    let mut data = vec![0u8; n * n * n];
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let p = [i as f64, j as f64, k as f64];
                let inside = balls.iter().any(|(c, r)| {
                    (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2) <= r * r
                });
                data[i + n * (j + n * k)] = inside as u8;
            }
        }
    }
    Volume::from_fortran_vec(Grid::new([n; 3], [0.7, 0.7, 1.5], glam::DVec3::ZERO), data)
}

fn bench(c: &mut Criterion) {
    let v = spheres(128);
    let mut g = c.benchmark_group("extract_128");
    g.sample_size(20);
    g.throughput(Throughput::Elements((128 * 128 * 128) as u64));
    g.bench_function("cuberille", |b| {
        b.iter(|| cuberille(black_box(&v), &CuberilleOptions::default()))
    });
    g.bench_function("marching_cubes", |b| {
        b.iter(|| marching_cubes(black_box(&v), &McOptions::default()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
