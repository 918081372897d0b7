//! The HSV blob tracker.

use opencv::core::{self, Mat, Point, Scalar, Size, Vec3b, Vector};
use opencv::imgproc;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

/// Errors of the tracker.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// The frame's buffer does not match its declared size.
    #[error("frame buffer has {got} bytes, {width}x{height} RGB needs {expected}")]
    FrameSize {
        /// Declared width.
        width: u32,
        /// Declared height.
        height: u32,
        /// Needed bytes.
        expected: usize,
        /// Given bytes.
        got: usize,
    },
    /// A configuration value is out of range.
    #[error("invalid tracker configuration: {0}")]
    Config(String),
    /// OpenCV reported an error.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// An HSV box in OpenCV's 8-bit HSV (H in 0..180, S and V in 0..256). When `h_min > h_max`
/// the hue range wraps around 180 (red).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColorRange {
    /// Lowest hue (inclusive).
    pub h_min: u8,
    /// Highest hue (inclusive); below `h_min` for a range that wraps around 180.
    pub h_max: u8,
    /// Lowest saturation.
    pub s_min: u8,
    /// Lowest value (brightness).
    pub v_min: u8,
}

/// Tracker parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerConfig {
    /// The red object's colour.
    pub red: ColorRange,
    /// The blue object's colour.
    pub blue: ColorRange,
    /// Blobs smaller than this (pixels) are ignored.
    pub min_area_px: f64,
    /// Side of the square structuring element of the opening (pixels, odd; 1 disables it).
    pub open_kernel_px: i32,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            red: ColorRange {
                h_min: 170,
                h_max: 10,
                s_min: 120,
                v_min: 60,
            },
            blue: ColorRange {
                h_min: 100,
                h_max: 130,
                s_min: 120,
                v_min: 60,
            },
            min_area_px: 12.0,
            open_kernel_px: 3,
        }
    }
}

/// One blob found in a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlobDetection {
    /// Sub-pixel centroid, horizontal.
    pub u_px: f64,
    /// Sub-pixel centroid, vertical.
    pub v_px: f64,
    /// Number of mask pixels of the blob.
    pub area_px: f64,
    /// In [0, 1]: how much of the colour's mask the largest blob holds, scaled down for blobs
    /// close to the minimum area.
    pub confidence: f64,
}

/// The red and the blue blob of one frame, each `None` if not seen.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Detections {
    /// The red blob.
    pub red: Option<BlobDetection>,
    /// The blue blob.
    pub blue: Option<BlobDetection>,
}

/// A reusable tracker (it keeps its scratch images between frames).
#[derive(Debug)]
pub struct Tracker {
    config: TrackerConfig,
    kernel: Mat,
    hsv: Mat,
    mask: Mat,
    mask_b: Mat,
    opened: Mat,
}

impl Tracker {
    /// A tracker with the given configuration.
    pub fn new(config: TrackerConfig) -> Result<Self, VisionError> {
        if config.open_kernel_px < 1 || config.open_kernel_px % 2 == 0 {
            return Err(VisionError::Config(format!(
                "open_kernel_px must be odd and at least 1, got {}",
                config.open_kernel_px
            )));
        }
        if config.min_area_px.is_nan() || config.min_area_px < 0.0 {
            return Err(VisionError::Config(format!(
                "min_area_px must be a non-negative number, got {}",
                config.min_area_px
            )));
        }
        let k = config.open_kernel_px;
        let kernel = imgproc::get_structuring_element(
            imgproc::MORPH_RECT,
            Size::new(k, k),
            Point::new(-1, -1),
        )?;
        Ok(Tracker {
            config,
            kernel,
            hsv: Mat::default(),
            mask: Mat::default(),
            mask_b: Mat::default(),
            opened: Mat::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// Finds the red and the blue blob in an RGB8 frame (row-major, top row first). The buffer
    /// is wrapped, not copied.
    pub fn track_rgb(
        &mut self,
        rgb: &[u8],
        width: u32,
        height: u32,
    ) -> Result<Detections, VisionError> {
        let expected = width as usize * height as usize * 3;
        if rgb.len() != expected || width == 0 || height == 0 {
            return Err(VisionError::FrameSize {
                width,
                height,
                expected,
                got: rgb.len(),
            });
        }
        let frame = Mat::new_rows_cols_with_bytes::<Vec3b>(height as i32, width as i32, rgb)?;
        imgproc::cvt_color_def(&frame, &mut self.hsv, imgproc::COLOR_RGB2HSV)?;
        let red = self.detect(self.config.red)?;
        let blue = self.detect(self.config.blue)?;
        Ok(Detections { red, blue })
    }

    fn detect(&mut self, range: ColorRange) -> Result<Option<BlobDetection>, VisionError> {
        let lo = |h: u8| Scalar::new(h as f64, range.s_min as f64, range.v_min as f64, 0.0);
        let hi = |h: u8| Scalar::new(h as f64, 255.0, 255.0, 0.0);
        if range.h_min <= range.h_max {
            core::in_range(
                &self.hsv,
                &lo(range.h_min),
                &hi(range.h_max),
                &mut self.mask,
            )?;
        } else {
            core::in_range(&self.hsv, &lo(range.h_min), &hi(179), &mut self.mask)?;
            core::in_range(&self.hsv, &lo(0), &hi(range.h_max), &mut self.mask_b)?;
            let first = self.mask.clone();
            core::bitwise_or_def(&first, &self.mask_b, &mut self.mask)?;
        }
        if self.config.open_kernel_px > 1 {
            imgproc::morphology_ex_def(
                &self.mask,
                &mut self.opened,
                imgproc::MORPH_OPEN,
                &self.kernel,
            )?;
        } else {
            self.mask.copy_to(&mut self.opened)?;
        }
        let total = core::count_non_zero(&self.opened)? as f64;
        if total < self.config.min_area_px.max(1.0) {
            return Ok(None);
        }
        let mut contours = Vector::<Vector<Point>>::new();
        imgproc::find_contours_def(
            &self.opened,
            &mut contours,
            imgproc::RETR_EXTERNAL,
            imgproc::CHAIN_APPROX_SIMPLE,
        )?;
        let mut best: Option<(f64, Vector<Point>)> = None;
        for contour in contours {
            let area = imgproc::contour_area_def(&contour)?;
            if best.as_ref().is_none_or(|(a, _)| area > *a) {
                best = Some((area, contour));
            }
        }
        let Some((_, contour)) = best else {
            return Ok(None);
        };
        // Moments of the mask pixels inside the contour's bounding box, restricted to the
        // contour: the centroid of the pixels themselves, not of the contour polygon.
        let rect = imgproc::bounding_rect(&contour)?;
        let mut blob_mask = Mat::zeros(rect.height, rect.width, core::CV_8UC1)?.to_mat()?;
        let mut shifted = Vector::<Vector<Point>>::new();
        shifted.push(
            contour
                .iter()
                .map(|p| Point::new(p.x - rect.x, p.y - rect.y))
                .collect(),
        );
        imgproc::draw_contours(
            &mut blob_mask,
            &shifted,
            0,
            Scalar::all(255.0),
            imgproc::FILLED,
            imgproc::LINE_8,
            &core::no_array(),
            i32::MAX,
            Point::new(0, 0),
        )?;
        let roi = Mat::roi(&self.opened, rect)?;
        let mut pixels = Mat::default();
        core::bitwise_and_def(&roi, &blob_mask, &mut pixels)?;
        let m = imgproc::moments(&pixels, true)?;
        if m.m00 < self.config.min_area_px.max(1.0) {
            return Ok(None);
        }
        let size_factor = (m.m00 / (4.0 * self.config.min_area_px.max(1.0))).min(1.0);
        Ok(Some(BlobDetection {
            u_px: rect.x as f64 + m.m10 / m.m00,
            v_px: rect.y as f64 + m.m01 / m.m00,
            area_px: m.m00,
            confidence: (m.m00 / total).min(1.0) * size_factor,
        }))
    }
}
