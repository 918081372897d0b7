//! Debug overlays: the frame with each colour's mask tinted, the blobs' centroids, outlines and
//! a label, written as PNG for a person to look at.

use crate::VisionError;
use crate::tracker::{BlobDetection, Color, Detections, Tracker};
use opencv::core::{self, Mat, Point, Scalar, Vec3b};
use opencv::imgproc;
use opencv::prelude::*;
use std::path::Path;

/// Draws the overlay of `detections` (computed by `tracker` on this frame) on an RGB8 frame and
/// returns it as a BGR image.
pub fn draw_overlay(
    tracker: &mut Tracker,
    rgb: &[u8],
    width: u32,
    height: u32,
    detections: &Detections,
) -> Result<Mat, VisionError> {
    // Recompute the masks for this frame.
    tracker.track_rgb(rgb, width, height)?;
    let frame = Mat::new_rows_cols_with_bytes::<Vec3b>(height as i32, width as i32, rgb)?;
    let mut out = Mat::default();
    imgproc::cvt_color_def(&frame, &mut out, imgproc::COLOR_RGB2BGR)?;
    for (color, tint) in [
        (Color::Red, Scalar::new(0.0, 255.0, 255.0, 0.0)),
        (Color::Blue, Scalar::new(255.0, 255.0, 0.0, 0.0)),
    ] {
        let mask = tracker.mask_of_last_frame(color);
        let mut tinted = out.clone();
        tinted.set_to(&tint, mask)?;
        let mut blended = Mat::default();
        core::add_weighted_def(&out, 0.5, &tinted, 0.5, 0.0, &mut blended)?;
        blended.copy_to_masked(&mut out, mask)?;
        if let Some(blob) = detections.get(color) {
            draw_blob(&mut out, color, blob)?;
        }
    }
    Ok(out)
}

fn draw_blob(out: &mut Mat, color: Color, blob: &BlobDetection) -> Result<(), VisionError> {
    let ink = if blob.is_valid() {
        Scalar::new(0.0, 255.0, 0.0, 0.0)
    } else {
        Scalar::new(0.0, 140.0, 255.0, 0.0)
    };
    // Sub-pixel drawing with 4 fractional bits.
    let shift = 4;
    let scale = (1 << shift) as f64;
    let centre = Point::new(
        (blob.u_px * scale).round() as i32,
        (blob.v_px * scale).round() as i32,
    );
    let radius = ((blob.area_px / std::f64::consts::PI).sqrt() * scale).round() as i32;
    imgproc::circle(out, centre, radius, ink, 1, imgproc::LINE_AA, shift)?;
    let arm = (4.0 * scale) as i32;
    for (dx, dy) in [(arm, 0), (0, arm)] {
        imgproc::line(
            out,
            Point::new(centre.x - dx, centre.y - dy),
            Point::new(centre.x + dx, centre.y + dy),
            ink,
            1,
            imgproc::LINE_AA,
            shift,
        )?;
    }
    let label = format!(
        "{} ({:.1},{:.1}) A={:.0} s={:.2}{}",
        match color {
            Color::Red => "red",
            Color::Blue => "blue",
        },
        blob.u_px,
        blob.v_px,
        blob.area_px,
        blob.solidity,
        if blob.partial { " partial" } else { "" }
    );
    let org = Point::new(
        (blob.u_px + 8.0).round() as i32,
        (blob.v_px - 6.0).round().max(10.0) as i32,
    );
    imgproc::put_text(
        out,
        &label,
        org,
        imgproc::FONT_HERSHEY_SIMPLEX,
        0.35,
        ink,
        1,
        imgproc::LINE_AA,
        false,
    )?;
    Ok(())
}

/// Draws the overlay and writes it as a PNG file.
pub fn save_overlay_png(
    path: impl AsRef<Path>,
    tracker: &mut Tracker,
    rgb: &[u8],
    width: u32,
    height: u32,
    detections: &Detections,
) -> Result<(), VisionError> {
    let path = path.as_ref();
    let image = draw_overlay(tracker, rgb, width, height, detections)?;
    let written = opencv::imgcodecs::imwrite_def(path.as_os_str(), &image)?;
    if !written {
        return Err(VisionError::SourceUnavailable {
            source_name: path.display().to_string(),
            reason: "OpenCV could not write the PNG (does the folder exist?)".into(),
        });
    }
    Ok(())
}
