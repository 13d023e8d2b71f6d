//! One physics rollout per grasp type (its first demonstration) and one depth-camera render.
use criterion::{criterion_group, criterion_main, Criterion};
use prefhrl_grasp::*;
use rand::SeedableRng;

fn bench(c: &mut Criterion) {
    let params = GraspParams::default();
    let mut g = c.benchmark_group("grasp");
    g.sample_size(20);
    for gt in GraspType::ALL {
        let d = demonstrations(gt)[0];
        g.bench_function(format!("rollout_{}", gt.name().replace(' ', "_")), |b| {
            b.iter(|| rollout(&params, d.object_id, &d.pose, gt, &d.omega).unwrap())
        });
    }
    let pose = ObjectPose::new(0.03, -0.02, 0.4);
    g.bench_function("depth_cloud_bottle_64x64", |b| {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        b.iter(|| depth_cloud(&params, 6, &pose, &mut rng).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
