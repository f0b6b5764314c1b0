//! Criterion benchmarks of one filter step and the input Jacobian on the peer workload
//! (in=2 → d → d → out=2, ReLU, dropout 0.5, flip probability 0.01), named
//! `filter/step/<masked>/<N>x<d>` and `model/jacobian/<masked>/<d>`.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use smcd_core::rng::Rng;
use smcd_core::{Activation, FilterConfig, Layer, Mask, MaskSpec, MaskedMlp, SmcdFilter};

fn model(d: usize, spec: MaskSpec) -> MaskedMlp {
    let mut rng = Rng::from_seed(0);
    let layers = [(d, 2), (d, d), (2, d)]
        .into_iter()
        .map(|(o, i)| {
            let s = 1.0 / (i as f64).sqrt();
            let w = (0..o * i).map(|_| (rng.normal() * s) as f32).collect();
            let b = (0..o).map(|_| (rng.normal() * 0.1) as f32).collect();
            Layer::new(w, b, o, i).unwrap()
        })
        .collect();
    MaskedMlp::new(layers, Activation::Relu, 0.5, spec).unwrap()
}

fn bench_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("filter/step");
    group.sample_size(20);
    for (name, spec) in [("last", MaskSpec::Last), ("all", MaskSpec::All)] {
        for (n, d) in [(100, 512), (1000, 1024)] {
            let cfg = FilterConfig {
                n_particles: n,
                flip_prob: 0.01,
                sigma_obs: 0.1.into(),
                ..Default::default()
            };
            let mut f = SmcdFilter::new(model(d, spec.clone()), cfg).unwrap();
            let mut rng = Rng::from_seed(5);
            group.bench_function(BenchmarkId::new(name, format!("{n}x{d}")), |b| {
                b.iter(|| {
                    let v: [f32; 4] = std::array::from_fn(|_| rng.normal() as f32);
                    f.step(&v[..2], &v[2..]).unwrap()
                })
            });
        }
    }
    group.finish();
}

fn bench_jacobian(c: &mut Criterion) {
    let mut group = c.benchmark_group("model/jacobian");
    for (name, spec) in [("last", MaskSpec::Last), ("all", MaskSpec::All)] {
        for d in [512, 1024] {
            let m = model(d, spec.clone());
            let mask = vec![0.5f32; m.mask_dim()];
            let mut ws = smcd_core::Workspace::default();
            let mut jac = [0.0f32; 4];
            group.bench_function(BenchmarkId::new(name, d), |b| {
                b.iter(|| {
                    m.input_jacobian_into(&[0.3, -0.7], Mask::Shared(&mask), &mut jac, &mut ws)
                        .unwrap()
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench_step, bench_jacobian);
criterion_main!(benches);
