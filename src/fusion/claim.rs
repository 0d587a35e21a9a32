//! Which blobs belong to which LED constellation when several vehicles carry one (issue 28;
//! `pipeline::fleet` keeps the vehicles' state).
//!
//! Each tracked constellation's LEDs are predicted into the room (its filter's pose at the
//! capture time); a camera's blob is near an LED when its ray passes within the LED's gate:
//! `fusion.constellation.predicted_gate_deg` plus the angle that three sigmas of the
//! prediction's doubt at the LEDs subtend at that range. Each predicted LED wants its nearest
//! blob within its gate; a blob wanted by LEDs of two vehicles is contested and goes to
//! neither (both vehicles' LEDs merged into it), a blob wanted by one vehicle's is that
//! vehicle's, so two vehicles' images may interleave in a camera without costing either a
//! blob ([`claim_blobs`]). Merged LEDs of two vehicles are so refused rather than handed
//! to the wrong vehicle; each vehicle's own labelling (`fusion::constellation`,
//! `fusion::joint_labels`) then sees only its own blobs and the ones nobody's prediction is
//! near. That is the gating of multi-target tracking (Bar-Shalom, Willett and Tian, *Tracking
//! and Data Fusion*, 2011, chapter 7) with the LEDs as each target's parts: a constellation's
//! identity is its geometry (`Constellation::confusable_with` refuses two that distances
//! cannot tell apart), so no pad and no assignment across frames is needed to keep it.

use nalgebra::Vector3;

use super::constellation::angle_to;
use super::Ray;

/// A blob within this ratio of two vehicles' gates (the farther's distance in gates below this
/// times the nearer's) is contested: neither gets it.
pub const CONTEST_RATIO: f64 = 2.0;

/// A constellation's LEDs predicted at a capture time, room frame, and the prediction's doubt
/// at them (one sigma, metres).
#[derive(Debug, Clone, PartialEq)]
pub struct PredictedBody {
    pub leds: Vec<Vector3<f64>>,
    pub sigma_m: f64,
}

/// Whose a blob is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Claim {
    /// No tracked vehicle's prediction is near it.
    Free,
    /// Vehicle `i`'s (its index in the `bodies` given).
    Body(usize),
    /// Near two vehicles' predictions alike (these two, nearest first): nobody's.
    Contested(usize, usize),
}

/// The distance of `ray` from `led` of `body`, in gates (below 1: near).
fn led_in_gates(ray: &Ray, led: &Vector3<f64>, body: &PredictedBody, gate_rad: f64) -> f64 {
    let range = (led - ray.origin.0).norm().max(1e-3);
    let gate = gate_rad + (3.0 * body.sigma_m / range).atan() + 3.0 * ray.sigma;
    angle_to(ray, led) / gate
}

/// The distance of `ray` from `body`'s nearest predicted LED, in gates.
fn in_gates(ray: &Ray, body: &PredictedBody, gate_rad: f64) -> f64 {
    body.leds
        .iter()
        .map(|led| led_in_gates(ray, led, body, gate_rad))
        .fold(f64::INFINITY, f64::min)
}

/// Each of one camera's blob rays claimed by the tracked bodies (`None`: that vehicle has no
/// prediction), with `gate_deg` the tracking gate.
///
/// Each predicted LED wants the nearest blob within its gate. A blob that LEDs of two vehicles
/// want is contested: it may be both their LEDs merged, its centroid on neither (an LED that
/// has a blob of its own nearer wants that one, so two vehicles' images may interleave without
/// losing a blob). A blob one vehicle's LEDs want is that vehicle's. A blob no LED wants (a
/// reflection, a stray light) but within some vehicle's gate goes to the nearest unless
/// another is within [`CONTEST_RATIO`] of it.
pub fn claim_blobs(rays: &[Ray], bodies: &[Option<PredictedBody>], gate_deg: f64) -> Vec<Claim> {
    if bodies.iter().all(Option::is_none) {
        return vec![Claim::Free; rays.len()];
    }
    let gate = gate_deg.to_radians();
    // For each blob, the vehicles whose LEDs want it, with how near.
    let mut wanted: Vec<Vec<(f64, usize)>> = vec![Vec::new(); rays.len()];
    for (b, body) in bodies.iter().enumerate() {
        let Some(body) = body else { continue };
        for led in &body.leds {
            let nearest = rays
                .iter()
                .enumerate()
                .map(|(j, r)| (led_in_gates(r, led, body, gate), j))
                .filter(|(d, _)| d.is_finite() && *d < 1.0)
                .min_by(|a, c| a.0.total_cmp(&c.0));
            if let Some((d, j)) = nearest {
                wanted[j].push((d, b));
            }
        }
    }
    rays.iter()
        .zip(wanted)
        .map(|(ray, mut wants)| {
            wants.sort_by(|a, c| a.0.total_cmp(&c.0));
            if let Some(&(_, i)) = wants.first() {
                return match wants.iter().find(|(_, j)| *j != i) {
                    Some(&(_, j)) => Claim::Contested(i, j),
                    None => Claim::Body(i),
                };
            }
            let mut near: Vec<(f64, usize)> = bodies
                .iter()
                .enumerate()
                .filter_map(|(i, b)| b.as_ref().map(|b| (in_gates(ray, b, gate), i)))
                .filter(|(d, _)| d.is_finite() && *d < 1.0)
                .collect();
            near.sort_by(|a, c| a.0.total_cmp(&c.0));
            match near.as_slice() {
                [] => Claim::Free,
                [(_, i)] => Claim::Body(*i),
                [(d0, i), (d1, j), ..] if *d1 < CONTEST_RATIO * d0 => Claim::Contested(*i, *j),
                [(_, i), ..] => Claim::Body(*i),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{RoomDir, RoomPoint};

    fn ray_to(p: Vector3<f64>) -> Ray {
        let o = Vector3::new(0.0, -4.0, 1.0);
        Ray {
            origin: RoomPoint(o),
            dir: RoomDir::new_normalize(p - o).unwrap(),
            sigma: 1e-4,
        }
    }

    fn body(at: Vector3<f64>) -> PredictedBody {
        PredictedBody {
            leds: vec![
                at + Vector3::new(0.1, 0.0, 0.0),
                at + Vector3::new(-0.1, 0.05, 0.0),
                at + Vector3::new(0.0, -0.08, 0.05),
            ],
            sigma_m: 0.002,
        }
    }

    #[test]
    fn each_blob_goes_to_the_vehicle_whose_led_it_sees_and_a_shared_one_to_none() {
        let a = body(Vector3::new(-0.6, 0.0, 1.0));
        let b = body(Vector3::new(0.6, 0.0, 1.0));
        let rays = vec![
            ray_to(a.leds[0]),
            ray_to(b.leds[2] + Vector3::new(0.001, 0.0, 0.0)),
            ray_to(Vector3::new(0.0, 2.0, 2.5)),
        ];
        let claims = claim_blobs(&rays, &[Some(a.clone()), Some(b.clone())], 1.0);
        assert_eq!(claims, vec![Claim::Body(0), Claim::Body(1), Claim::Free]);
        // Untracked vehicles claim nothing.
        let claims = claim_blobs(&rays, &[None, Some(b.clone())], 1.0);
        assert_eq!(claims, vec![Claim::Free, Claim::Body(1), Claim::Free]);
        // An LED of each merged into one blob between them: neither's.
        let mut c = b.clone();
        c.leds[0] = a.leds[0] + Vector3::new(0.0, 0.0, 0.004);
        let mid = ray_to(a.leds[0] + Vector3::new(0.0, 0.0, 0.002));
        assert!(matches!(
            claim_blobs(&[mid], &[Some(a.clone()), Some(c)], 1.0)[..],
            [Claim::Contested(_, _)]
        ));
        // A blob on one vehicle's LED with the other's LED 0.05 m off (0.7 deg, inside its
        // gate) and no blob of its own: that light may be in this blob, pulling the centroid
        // off: neither's.
        let mut d = b;
        d.leds[0] = a.leds[0] + Vector3::new(0.0, 0.0, 0.05);
        let on_a = ray_to(a.leds[0]);
        assert_eq!(
            claim_blobs(&[on_a], &[Some(a.clone()), Some(d.clone())], 1.0),
            vec![Claim::Contested(0, 1)]
        );
        // With a blob of its own there, it wants that one and leaves this one to the first.
        let both = [on_a, ray_to(d.leds[0])];
        assert_eq!(
            claim_blobs(&both, &[Some(a.clone()), Some(d.clone())], 1.0),
            vec![Claim::Body(0), Claim::Body(1)]
        );
        // A stray blob that no LED wants (each has its own), within both gates: the nearer's,
        // unless the other is nearly as near.
        let stray = ray_to(a.leds[0] + Vector3::new(0.0, 0.0, 0.01));
        let three = [on_a, ray_to(d.leds[0]), stray];
        assert_eq!(
            claim_blobs(&three, &[Some(a.clone()), Some(d.clone())], 1.0)[2],
            Claim::Body(0)
        );
        let halfway = ray_to(a.leds[0] + Vector3::new(0.0, 0.0, 0.024));
        let three = [on_a, ray_to(d.leds[0]), halfway];
        assert!(matches!(
            claim_blobs(&three, &[Some(a), Some(d)], 1.0)[2],
            Claim::Contested(_, _)
        ));
    }
}
