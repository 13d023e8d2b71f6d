//! Cross-check of the closed-form first crossing against parry3d ray casts.
//!
//! The landscape is sampled at 28 001 points over [−8, 20] (1 mm; linear-interpolation error
//! ≤ max|h''|·dx²/8 ≈ 2e-7 m) and turned into parry3d shapes with heights along parry's y
//! axis, our x along parry's x shifted by −6 (centred), extruded over parry z ∈ [−1, 1]:
//!
//! * a `TriMesh` strip (2 triangles per cell) — the strict check: every throw must agree;
//! * a `HeightField` on the same samples — checked too, but parry3d 0.31.1's heightfield ray
//!   traversal can stop early when a ray moving towards −x starts within f32 rounding of a
//!   cell boundary (`toi_x` comes out negative, and with `dir.z == 0` the loop breaks), so
//!   a few chords miss; every hit it does report must agree, and misses must stay rare.
//!   `parry_heightfield_traversal_miss` pins the one chord found.
//!
//! The trajectory is cut into 2 ms chords (sagitta ≤ g·dt²/8 ≈ 5e-6 m), each cast as a ray
//! with time of impact ≤ 1; the first chord that hits gives parry's landing point. parry3d
//! is single precision, so agreement is expected to ~1e-5 m; asserted at 1e-3 m.

use parry3d::math::Vector;
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{HeightField, TriMesh};
use parry3d::utils::Array2;
use prefhrl_ball::{BallOption, BallParams, Landing, throw};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

const X_SHIFT: f64 = 6.0;
const CELLS: usize = 28_000;
const RAY_Z: f32 = 0.3;

fn samples(params: &BallParams) -> Vec<(f32, f32)> {
    let (x0, x1) = (params.landscape.x_min, params.landscape.x_max);
    (0..=CELLS)
        .map(|j| {
            let x = x0 + (x1 - x0) * j as f64 / CELLS as f64;
            ((x - X_SHIFT) as f32, params.landscape.height(x) as f32)
        })
        .collect()
}

fn heightfield(params: &BallParams) -> HeightField {
    let s = samples(params);
    let nrows = 2;
    // Column-major: index i + j·nrows, row i along parry z, column j along parry x.
    let data: Vec<f32> = s.iter().flat_map(|&(_, h)| [h, h]).collect();
    let width = (params.landscape.x_max - params.landscape.x_min) as f32;
    HeightField::new(
        Array2::new(nrows, CELLS + 1, data),
        Vector::new(width, 1.0, 2.0),
    )
}

fn trimesh(params: &BallParams) -> TriMesh {
    let s = samples(params);
    let vertices: Vec<Vector> = s
        .iter()
        .flat_map(|&(x, h)| [Vector::new(x, h, -1.0), Vector::new(x, h, 1.0)])
        .collect();
    let mut indices = Vec::with_capacity(2 * CELLS);
    for j in 0..CELLS as u32 {
        let (a, b, c, d) = (2 * j, 2 * j + 1, 2 * j + 2, 2 * j + 3);
        indices.push([a, b, c]);
        indices.push([b, d, c]);
    }
    TriMesh::new(vertices, indices).expect("valid strip")
}

fn chord_ray(a: [f64; 2], b: [f64; 2]) -> Ray {
    Ray::new(
        Vector::new((a[0] - X_SHIFT) as f32, a[1] as f32, RAY_Z),
        Vector::new((b[0] - a[0]) as f32, (b[1] - a[1]) as f32, 0.0),
    )
}

/// First hit of the trajectory's chords against `shape`, up to `t_max`.
fn parry_hit(
    shape: &dyn RayCast,
    g: f64,
    p0: [f64; 2],
    v: [f64; 2],
    t_max: f64,
) -> Option<[f64; 2]> {
    let dt = 2e-3;
    let at = |t: f64| [p0[0] + v[0] * t, p0[1] + v[1] * t - 0.5 * g * t * t];
    let mut k = 0u32;
    loop {
        let (t0, t1) = (k as f64 * dt, ((k + 1) as f64 * dt).min(t_max));
        if t0 >= t_max {
            return None;
        }
        let (a, b) = (at(t0), at(t1));
        if let Some(toi) = shape.cast_local_ray(&chord_ray(a, b), 1.0, false) {
            let toi = toi as f64;
            return Some([a[0] + toi * (b[0] - a[0]), a[1] + toi * (b[1] - a[1])]);
        }
        k += 1;
    }
}

#[test]
fn closed_form_landing_matches_parry_ray_casts() {
    let params = BallParams::default();
    let (hf, tm) = (heightfield(&params), trimesh(&params));
    let mut rng = StdRng::seed_from_u64(99);
    let (mut n_ground, mut n_other, mut max_err_tm, mut max_err_hf, mut hf_misses) =
        (0, 0, 0.0f64, 0.0f64, 0);
    for k in 0..400 {
        let option = BallOption::ALL[k % 2];
        let i = option.index();
        // Initial-policy throws with doubled spread, for variety.
        let mut omega = params.initial_policy_means[i];
        for (w, sd) in omega.iter_mut().zip(params.initial_policy_stds[i]) {
            let z: f64 = StandardNormal.sample(&mut rng);
            *w += 2.0 * sd * z;
        }
        let s = rng.random_range(2.0..10.0);
        let t = throw(&params, option, &omega, s).expect("valid");
        if t.landing == Landing::ReleasedBelowGround {
            continue;
        }
        let (p, v, g) = (t.release, t.release_velocity, params.gravity);
        match t.landing {
            Landing::Ground => {
                n_ground += 1;
                let ph = parry_hit(&tm, g, p, v, t.flight_time + 0.05).unwrap_or_else(|| {
                    panic!("throw {k}: trimesh finds no hit, closed form {:?}", t.hit)
                });
                let err = (ph[0] - t.hit[0]).hypot(ph[1] - t.hit[1]);
                max_err_tm = max_err_tm.max(err);
                assert!(
                    err < 1e-3,
                    "throw {k}: trimesh {ph:?} vs closed form {:?} ({err:.2e} m)",
                    t.hit
                );
                match parry_hit(&hf, g, p, v, t.flight_time + 0.05) {
                    Some(ph) => {
                        let err = (ph[0] - t.hit[0]).hypot(ph[1] - t.hit[1]);
                        // A traversal miss of the crossing chord shows up as a later hit (or none).
                        if err < 1e-3 {
                            max_err_hf = max_err_hf.max(err);
                        } else {
                            hf_misses += 1;
                        }
                    }
                    None => hf_misses += 1,
                }
            }
            _ => {
                n_other += 1;
                // Left the range / timed out: parry must find no crossing before that.
                let early = parry_hit(&tm, g, p, v, t.flight_time - 1e-3);
                assert!(
                    early.is_none(),
                    "throw {k}: trimesh hits at {early:?}, closed form {:?}",
                    t.landing
                );
            }
        }
    }
    println!(
        "parry cross-check: {n_ground} ground landings, trimesh max |Δ| = {max_err_tm:.3e} m, heightfield max |Δ| = \
         {max_err_hf:.3e} m with {hf_misses} traversal misses; {n_other} left the range or timed out"
    );
    assert!(n_ground >= 300);
    assert!(hf_misses <= n_ground / 50, "{hf_misses} heightfield misses");
}

/// The parry3d 0.31.1 heightfield traversal miss found by the cross-check: the chord from
/// t = 1.546 s of a right-base throw starts 5e-7 m from a cell boundary while moving towards
/// −x and crosses the ground at t = 1.54786 s (clearance +0.0159 m → −0.0012 m); the
/// heightfield reports nothing, the trimesh of the same samples reports the crossing.
#[test]
fn parry_heightfield_traversal_miss() {
    let params = BallParams::default();
    let (hf, tm) = (heightfield(&params), trimesh(&params));
    let (p0, v, g) = (
        [17.85897765961953, 2.1750198714594893],
        [-6.771007852091539, 6.18547095259468],
        params.gravity,
    );
    let at = |t: f64| [p0[0] + v[0] * t, p0[1] + v[1] * t - 0.5 * g * t * t];
    let (a, b) = (at(1.546), at(1.548));
    let h = |p: [f64; 2]| p[1] - params.landscape.height(p[0]);
    assert!(h(a) > 0.0 && h(b) < 0.0, "the chord crosses the ground");
    let ray = chord_ray(a, b);
    assert!(
        tm.cast_local_ray(&ray, 1.0, false).is_some(),
        "trimesh sees the crossing"
    );
    let hf_hit = hf.cast_local_ray(&ray, 1.0, false);
    println!("heightfield on the boundary chord: {hf_hit:?} (None = parry traversal miss)");
}
