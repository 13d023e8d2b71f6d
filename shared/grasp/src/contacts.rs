//! Where the fingers touched: the thumb's and index finger's contact centres of a grasp, the
//! object's surface normals there, and the grasp location vector s ∈ R¹² they make.
//!
//! s = (c_thumb, n_thumb, c_index, n_index), object frame: the layout of the perception's
//! contact parts (the grasp location of the paper's Sec. III-D), so a demonstration's
//! (s_demo, ω_demo) and a matched part's s live in one space.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Contact points (object frame) within this distance of the palm's face plane, in the palm
/// frame's z, are palm contacts and belong to neither finger (m).
const PALM_FACE_MARGIN: f64 = 0.006;

/// The centres (object frame, m) of the thumb's and the index finger's contacts of a grasp
/// executed with `omega` (object frame).
///
/// The contacts are expressed in the palm frame of ω's grasp pose (+x from the thumb towards
/// the fingers, the index finger at +y, +z the palm normal, the crate docs);
/// contacts on the palm's face (palm z < 6 mm) are set aside unless nothing else touched. The
/// rest split at the middle of their x range: the −x side is the thumb's, the +x side the two
/// fingers', of which those at or above the side's mean y are the index finger's. Each centre is
/// the group's medoid (the contact nearest its mean, so it lies on the surface). `None` if
/// there are no contacts or one side is empty.
pub fn finger_contact_centres(contacts: &[[f32; 3]], omega: &[f64; 10]) -> Option<([f64; 3], [f64; 3])> {
    if contacts.is_empty() || !omega.iter().all(|v| v.is_finite()) {
        return None;
    }
    let q = Quaternion::new(omega[6], omega[7], omega[8], omega[9]);
    if !(q.norm() > 1e-9) {
        return None;
    }
    let q = UnitQuaternion::from_quaternion(q);
    let p = Vector3::new(omega[3], omega[4], omega[5]);
    let all: Vec<(Vector3<f64>, Vector3<f64>)> = contacts
        .iter()
        .filter(|c| c.iter().all(|v| v.is_finite()))
        .map(|c| {
            let o = Vector3::new(c[0] as f64, c[1] as f64, c[2] as f64);
            (o, q.inverse_transform_vector(&(o - p)))
        })
        .collect();
    let fingers: Vec<_> = all.iter().filter(|(_, l)| l.z >= PALM_FACE_MARGIN).copied().collect();
    let pts = if fingers.len() >= 2 { fingers } else { all };
    let (lo, hi) = pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (_, l)| (a.min(l.x), b.max(l.x)));
    if !(hi > lo) {
        return None;
    }
    let mid = 0.5 * (lo + hi);
    let thumb: Vec<_> = pts.iter().filter(|(_, l)| l.x < mid).collect();
    let side: Vec<_> = pts.iter().filter(|(_, l)| l.x >= mid).collect();
    if thumb.is_empty() || side.is_empty() {
        return None;
    }
    let mean_y = side.iter().map(|(_, l)| l.y).sum::<f64>() / side.len() as f64;
    let index: Vec<_> = side.iter().filter(|(_, l)| l.y >= mean_y).copied().collect();
    let index = if index.is_empty() { side } else { index };
    // The medoid: the contact nearest the group's mean (on the surface, unlike the mean of
    // contacts spread around a curved mantle).
    let centre = |xs: &[&(Vector3<f64>, Vector3<f64>)]| {
        let mean = xs.iter().fold(Vector3::zeros(), |a, (o, _)| a + o) / xs.len() as f64;
        let mut best = xs[0].0;
        for (o, _) in xs {
            if (o - mean).norm_squared() < (best - mean).norm_squared() {
                best = *o;
            }
        }
        [best.x, best.y, best.z]
    };
    Some((centre(&thumb), centre(&index)))
}

/// Outward unit surface normal of object `object_id` at `p` (object frame): the normalised
/// central-difference gradient of its signed distance (2 mm steps).
pub fn surface_normal(object_id: u32, p: [f64; 3]) -> Option<[f64; 3]> {
    let spec = crate::object(object_id).ok()?;
    let h = 0.002;
    let mut g = [0.0; 3];
    for (d, gd) in g.iter_mut().enumerate() {
        let (mut a, mut b) = (p, p);
        a[d] += h;
        b[d] -= h;
        *gd = (spec.signed_distance(a) - spec.signed_distance(b)) / (2.0 * h);
    }
    let n = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
    (n > 1e-9 && n.is_finite()).then(|| [g[0] / n, g[1] / n, g[2] / n])
}

/// The grasp location vector s ∈ R¹² of a grasp that made `contacts` (object frame) with
/// `omega`: thumb centre, thumb normal, index centre, index normal (module docs).
pub fn demonstration_location(object_id: u32, contacts: &[[f32; 3]], omega: &[f64; 10]) -> Option<[f64; 12]> {
    let (t, i) = finger_contact_centres(contacts, omega)?;
    let (tn, inn) = (surface_normal(object_id, t)?, surface_normal(object_id, i)?);
    let mut s = [0.0; 12];
    s[0..3].copy_from_slice(&t);
    s[3..6].copy_from_slice(&tn);
    s[6..9].copy_from_slice(&i);
    s[9..12].copy_from_slice(&inn);
    Some(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{GraspParams, GraspType};

    #[test]
    fn demonstration_contacts_split_into_thumb_and_index() {
        let params = GraspParams::default();
        for t in GraspType::ALL {
            let d = crate::demonstrations(t)[0];
            let r = crate::rollout(&params, d.object_id, &d.pose, t, &d.omega).unwrap();
            assert!(r.lifted, "{t:?} demonstration lifts");
            let s = demonstration_location(d.object_id, &r.contacts_object_frame, &d.omega).expect("location");
            // Thumb and index are on (near) the surface, apart, with unit normals.
            let spec = crate::object(d.object_id).unwrap();
            for c in [[s[0], s[1], s[2]], [s[6], s[7], s[8]]] {
                assert!(spec.signed_distance(c).abs() < 0.01, "{t:?}: contact centre {c:?} off the surface");
            }
            let gap = ((s[0] - s[6]).powi(2) + (s[1] - s[7]).powi(2) + (s[2] - s[8]).powi(2)).sqrt();
            assert!(gap > 0.005, "{t:?}: thumb and index {gap} m apart");
            for n in [&s[3..6], &s[9..12]] {
                assert!((n.iter().map(|v| v * v).sum::<f64>().sqrt() - 1.0).abs() < 1e-9);
            }
        }
    }
}
