//! One pose case of the open-loop tables: the shipped pipeline (`CameraStage`, `Fuser`) built
//! from the daemon config its poses give, or for the seed's method the same stages' rays to its
//! unweighted nearest point.

use anyhow::Context;
use fisheye_mocap::camera::Lens;
use fisheye_mocap::detect::Frame;
use fisheye_mocap::fusion::{nearest_point_seed, Observation, Ray};
use fisheye_mocap::geometry::CameraPose;
use fisheye_mocap::pipeline::{CameraStage, FusedEstimate, Fuser};
use nalgebra::Vector3;

use super::Setup;
use crate::daemon_config::daemon_config;
use crate::scenario::Scenario;

pub(super) struct CasePoses {
    pub(super) name: &'static str,
    pub(super) description: &'static str,
    pub(super) poses: Vec<CameraPose>,
    pub(super) seed_style: bool,
}

/// The index of the P3P case (ours) in the case list.
pub(super) const P3P_CASE: usize = 2;
pub(super) const FILTERED_NAME: &str = "pose from P3P as sent (filtered)";
pub(super) const FILTERED_DESCRIPTION: &str =
    "ours as the link sends it: the filter's estimate of the capture time, lever arm applied";

/// One frame's output of a case: the light's position in the room, with its covariance when
/// the method gives one.
pub(super) struct CaseOutput {
    pub(super) light: Vector3<f64>,
    pub(super) covariance: Option<nalgebra::Matrix3<f64>>,
    pub(super) cameras: usize,
    pub(super) rms_residual: f64,
}

/// One case's pipeline: the shipped stages built from the daemon config its poses give.
pub(super) struct CasePipeline {
    pub(super) stages: Vec<CameraStage>,
    /// `None` for the seed's method, which triangulates the rays itself.
    pub(super) fuser: Option<Fuser>,
    /// This frame time's observations and estimates.
    pub(super) observations: Vec<Observation>,
    pub(super) fused: Vec<FusedEstimate>,
}

impl CasePipeline {
    pub(super) fn new(
        sc: &Scenario,
        lenses: &[Lens],
        setup: &Setup,
        case: &CasePoses,
    ) -> anyhow::Result<Self> {
        let cfg = daemon_config(sc, lenses, &case.poses, &setup.statics, 14550);
        let pipeline = cfg
            .pipeline_setup()
            .with_context(|| format!("the daemon config of case {:?}", case.name))?;
        Ok(Self {
            stages: CameraStage::all(&pipeline),
            fuser: (!case.seed_style).then(|| Fuser::new(&pipeline)),
            observations: Vec::new(),
            fused: Vec::new(),
        })
    }

    pub(super) fn start_frame(&mut self) {
        self.observations.clear();
        self.fused.clear();
    }

    pub(super) fn process(&mut self, camera: usize, frame: &Frame, t_us: u64) {
        let Some(stage) = self.stages.get_mut(camera) else {
            return;
        };
        let o = stage.process(frame, t_us);
        if let Some(f) = self.fuser.as_mut() {
            self.fused.extend(f.push(o.clone(), t_us));
        }
        self.observations.push(o);
    }

    /// The frame's raw fix: the seed's nearest point of the rays, or the Fuser's triangulation.
    pub(super) fn frame_fix(&self, t_us: u64) -> Option<CaseOutput> {
        if self.fuser.is_none() {
            let rays: Vec<Ray> = self.observations.iter().filter_map(|o| o.ray).collect();
            return nearest_point_seed(&rays).ok().map(|p| CaseOutput {
                light: p.0,
                covariance: None,
                cameras: rays.len(),
                rms_residual: 0.0,
            });
        }
        let f = self.fused.iter().find(|f| f.estimate.capture_us == t_us)?;
        let fix = f.fix.as_ref()?;
        Some(CaseOutput {
            light: fix.position.0,
            covariance: Some(fix.covariance),
            cameras: f.cameras.len(),
            rms_residual: fix.rms_residual(),
        })
    }

    /// The frame's filtered estimate (what the link sends, before the lever arm).
    pub(super) fn frame_estimate(&self, t_us: u64) -> Option<CaseOutput> {
        let f = self.fused.iter().find(|f| f.estimate.capture_us == t_us)?;
        Some(CaseOutput {
            light: f.estimate.position.0,
            covariance: Some(f.estimate.covariance),
            cameras: f.cameras.len(),
            rms_residual: f.fix.as_ref().map_or(f64::NAN, |x| x.rms_residual()),
        })
    }
}
