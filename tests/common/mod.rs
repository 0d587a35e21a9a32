//! Helpers shared by the integration tests.
#![allow(dead_code)]

use fisheye_mocap::camera::{DoubleSphere, Intrinsics, KannalaBrandt, Lens, RadTan};
use fisheye_mocap::geometry::CamDir;
use nalgebra::Vector3;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

pub fn kb_lens() -> KannalaBrandt {
    KannalaBrandt::new(
        Intrinsics {
            fx: 254.6,
            fy: 254.1,
            cx: 399.7,
            cy: 400.4,
        },
        [0.0213, -0.0042, 0.00061, -0.000052],
    )
    .unwrap()
}

pub fn ds_lens() -> DoubleSphere {
    DoubleSphere::new(
        Intrinsics {
            fx: 177.0,
            fy: 177.4,
            cx: 398.9,
            cy: 401.3,
        },
        -0.2,
        0.6,
    )
    .unwrap()
}

pub fn radtan_lens() -> RadTan {
    RadTan::new(
        Intrinsics {
            fx: 600.0,
            fy: 601.0,
            cx: 319.5,
            cy: 239.5,
        },
        [-0.12, 0.03, 0.0008, -0.0005, -0.002],
    )
    .unwrap()
}

/// Every model, with the largest off-axis angle the round-trip tests cover (degrees).
pub fn all_lenses() -> Vec<(Lens, f64)> {
    vec![
        (kb_lens().into(), 110.0),
        (ds_lens().into(), 110.0),
        (radtan_lens().into(), 45.0),
    ]
}

/// Perturbs a unit vector by an isotropic angular noise of `sigma` radians per axis.
pub fn perturb<R: Rng>(rng: &mut R, d: &Vector3<f64>, sigma: f64) -> Vector3<f64> {
    let (e1, e2) = fisheye_mocap::geometry::math::tangent_basis(d);
    let g1: f64 = StandardNormal.sample(rng);
    let g2: f64 = StandardNormal.sample(rng);
    (d + (e1 * g1 + e2 * g2) * sigma).normalize()
}

pub fn perturb_dir<R: Rng>(rng: &mut R, d: &CamDir, sigma: f64) -> CamDir {
    CamDir::new_normalize(perturb(rng, d.as_vector(), sigma)).unwrap()
}

/// A loopback port free for TCP now (a server about to bind it may take UDP on it too).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

pub mod daemon;
pub mod netns;
pub mod spots;
pub mod ws;
