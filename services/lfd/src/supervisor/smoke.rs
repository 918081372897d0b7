//! The smoke task's tracking report: each detection of lfd-vision beside the simulator's
//! projected ground truth, and the centroid error over the run.
//!
//! Not the tracker (lfd-vision) nor the scene (lfd-sim).

use super::{Stop, Supervisor};
use anyhow::anyhow;
use lfd_msg::vision::{Blob, BlobObservation, GroundTruthPixels};
use std::collections::HashMap;
use std::time::{Duration, Instant};

#[derive(Default)]
pub(super) struct Smoke {
    pub(super) truth_of: HashMap<(String, u64), GroundTruthPixels>,
    pub(super) pending: Vec<BlobObservation>,
    pub(super) printed: u64,
    pub(super) partial: u64,
    pub(super) errors: Vec<f64>,
}

/// The centroid's distance to the truth, for whole blobs only (a partial blob's centroid is
/// not the object's, and the tracker says so).
pub(super) fn err_px(blob: &Option<Blob>, truth: Option<[f64; 2]>) -> Option<f64> {
    let t = truth?;
    blob.filter(|b| !b.partial)
        .map(|b| ((b.u_px - t[0]).powi(2) + (b.v_px - t[1]).powi(2)).sqrt())
}

pub(super) fn describe(blob: &Option<Blob>, truth: Option<[f64; 2]>) -> String {
    match (blob, truth) {
        (Some(b), Some(t)) if b.partial => format!(
            "({:6.1},{:6.1}) truth ({:6.1},{:6.1}) partial (occluded or cut), not a measurement",
            b.u_px, b.v_px, t[0], t[1],
        ),
        (Some(b), Some(t)) => format!(
            "({:6.1},{:6.1}) truth ({:6.1},{:6.1}) err {:4.2} px",
            b.u_px,
            b.v_px,
            t[0],
            t[1],
            err_px(blob, truth).unwrap_or(f64::NAN)
        ),
        (Some(b), None) => format!("({:6.1},{:6.1})", b.u_px, b.v_px),
        (None, _) => "not seen".to_owned(),
    }
}

impl Supervisor {
    pub(super) fn pump_smoke(&mut self) {
        let (Some(blobs), Some(truths)) = (&self.blobs_sub, &self.truth_sub) else {
            return;
        };
        while let Ok(Some(s)) = truths.try_recv() {
            if let Ok(t) = lfd_msg::decode::<GroundTruthPixels>(&s.payload().to_bytes()) {
                self.smoke
                    .truth_of
                    .insert((t.camera.clone(), t.frame_seq), t);
            }
        }
        while let Ok(Some(s)) = blobs.try_recv() {
            if let Ok(o) = lfd_msg::decode::<BlobObservation>(&s.payload().to_bytes()) {
                self.smoke.pending.push(o);
            }
        }
        let pending = std::mem::take(&mut self.smoke.pending);
        for obs in pending {
            let truth = self
                .smoke
                .truth_of
                .remove(&(obs.camera.clone(), obs.frame_seq));
            if let Some(t) = &truth {
                self.smoke.errors.extend(err_px(&obs.red, t.red_px));
                self.smoke.errors.extend(err_px(&obs.blue, t.blue_px));
            }
            self.smoke.partial += [obs.red, obs.blue]
                .iter()
                .flatten()
                .filter(|b| b.partial)
                .count() as u64;
            self.smoke.printed += 1;
            let text = format!(
                "{} #{:03} t={:5.2}s  red {}  blue {}",
                obs.camera,
                obs.frame_seq,
                obs.header.stamp_ns as f64 * 1e-9,
                describe(&obs.red, truth.as_ref().and_then(|t| t.red_px)),
                describe(&obs.blue, truth.as_ref().and_then(|t| t.blue_px)),
            );
            self.line(&text);
        }
    }

    /// Smoke: waits for the detections of `frames` frames per camera (or the simulator's end and
    /// 2 s for the stragglers) and prints the tracking error against the ground truth.
    pub(crate) async fn run_smoke(&mut self, frames: u64) -> Result<(), Stop> {
        self.episode_label = format!("smoke ({} frames per camera)", frames);
        let expected = frames * 2;
        let frames_time = Duration::from_secs_f64(60.0 + frames as f64 / 10.0);
        // Until every detection arrived, or the simulator finished and the stragglers had 2 s.
        let mut finished_at: Option<Instant> = None;
        self.pump_until(Some(frames_time), "the smoke detections", |s| {
            let sim_done = s
                .children
                .0
                .iter()
                .any(|r| r.name == "sim" && r.exited.is_some());
            if sim_done && finished_at.is_none() {
                finished_at = Some(Instant::now());
            }
            s.smoke.printed >= expected
                || finished_at.is_some_and(|t| t.elapsed() > Duration::from_secs(2))
        })
        .await?;
        let e = &self.smoke.errors;
        let max = e.iter().cloned().fold(0.0, f64::max);
        let mean = e.iter().sum::<f64>() / e.len().max(1) as f64;
        let text = format!(
            "lfd run smoke: {} of {expected} detections; centroid error vs projected ground truth: \
             mean {mean:.2} px, max {max:.2} px over {} whole blobs ({} partial blobs flagged and \
             left out)",
            self.smoke.printed,
            e.len(),
            self.smoke.partial
        );
        self.line(&text);
        if self.smoke.printed < expected {
            return Err(Stop::Error(anyhow!(
                "only {} of {expected} detections arrived",
                self.smoke.printed
            )));
        }
        Ok(())
    }
}
