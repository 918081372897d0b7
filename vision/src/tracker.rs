//! The HSV blob tracker.
//!
//! Per colour: `inRange` on the HSV image (two ranges OR-ed for red, whose hue wraps around
//! 180), a morphological opening (removes isolated pixels and thin edges), external contours,
//! and the largest contour's blob. The centroid is the first-order image moment of the opened
//! mask's pixels inside that contour (pixel centres at integer coordinates), which is sub-pixel
//! accurate; the area is its pixel count. A blob is *partial* (reported, but not valid) when
//! its solidity (area over convex-hull area) is below [`ColorRange::min_solidity`] (or below
//! the stricter [`ColorRange::min_solidity_touching`] when it touches the other colour, the
//! likely occluder), as when the peg entering the tube cuts a notch into the blue top; when its
//! boundary runs along the other colour for more than [`ColorRange::max_shared_boundary`] of its
//! perimeter (the two overlap in the image: one hides the other); or when it touches the image
//! border.
//!
//! Those overlap tests are [`Occlusion::Flag`]: the tracker cannot tell which of two
//! overlapping blobs is in front. The default, [`Occlusion::PegInTube`], knows the scene of the
//! paper's peg-in-hole: the red peg enters the blue top of the tube from above. Where the peg is
//! in front of the tube's top (above the rim), the red pixels inside the blue blob's convex
//! hull are counted as blue: the blue blob is the tube top's whole silhouette, its centroid the
//! tube top's, however far the peg has come down. Where the tube's front wall is in front of
//! the peg (below the rim), the red blob is the peg's visible part: a measurement that keeps
//! changing down into the hole (its centroid moves down at about half the tip's speed once the
//! tip is below the rim), not a partial blob whose last value is held.

use crate::VisionError;
use opencv::core::{self, Mat, Point, Scalar, Size, Vector};
use opencv::imgproc;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

/// An HSV box in OpenCV's 8-bit HSV (H in 0..180, S and V in 0..256) and the blob's acceptance
/// thresholds. When `h_min > h_max` the hue range wraps around 180 (red).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColorRange {
    /// Lowest hue (inclusive, 0..=179).
    pub h_min: u8,
    /// Highest hue (inclusive, 0..=179); below `h_min` for a range that wraps around 180.
    pub h_max: u8,
    /// Lowest saturation.
    pub s_min: u8,
    /// Lowest value (brightness).
    pub v_min: u8,
    /// Blobs with fewer pixels are not reported (pixels).
    pub min_area_px: f64,
    /// Blobs whose solidity is below this are reported as partial (0 disables the check).
    #[serde(default = "default_min_solidity")]
    pub min_solidity: f64,
    /// The same threshold for a blob that touches the other colour, which is then the likely
    /// occluder (a peg in front of the tube's top bites a shallow notch into it).
    #[serde(default = "default_min_solidity_touching")]
    pub min_solidity_touching: f64,
    /// A blob whose boundary runs along the other colour for more than this fraction of its
    /// perimeter is partial: the other object overlaps it in the image, so one hides the
    /// other (a mere tangent contact shares only a few pixels).
    #[serde(default = "default_max_shared_boundary")]
    pub max_shared_boundary: f64,
}

fn default_max_shared_boundary() -> f64 {
    0.2
}

fn default_min_solidity() -> f64 {
    0.85
}

fn default_min_solidity_touching() -> f64 {
    0.95
}

impl ColorRange {
    /// An HSV box with the default blob thresholds (12 px minimum area, the serde defaults of
    /// the solidity and shared-boundary limits).
    pub fn with_default_thresholds(h_min: u8, h_max: u8, s_min: u8, v_min: u8) -> Self {
        ColorRange {
            h_min,
            h_max,
            s_min,
            v_min,
            min_area_px: 12.0,
            min_solidity: default_min_solidity(),
            min_solidity_touching: default_min_solidity_touching(),
            max_shared_boundary: default_max_shared_boundary(),
        }
    }

    fn check(&self, name: &str) -> Result<(), VisionError> {
        let bad = |what: String| Err(VisionError::Config(format!("[{name}] {what}")));
        if self.h_min > 179 || self.h_max > 179 {
            return bad(format!(
                "hues are 0..=179 in OpenCV, got {}..{}",
                self.h_min, self.h_max
            ));
        }
        if !(self.min_area_px.is_finite() && self.min_area_px >= 1.0) {
            return bad(format!(
                "min_area_px must be at least 1, got {}",
                self.min_area_px
            ));
        }
        for (name, v) in [
            ("min_solidity", self.min_solidity),
            ("min_solidity_touching", self.min_solidity_touching),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(format!("{name} must be in [0, 1], got {v}"));
            }
        }
        Ok(())
    }
}

/// Tracker parameters; readable from TOML (see [`TrackerConfig::from_toml_str`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerConfig {
    /// The red object's colour (the peg).
    pub red: ColorRange,
    /// The blue object's colour (the top of the tube).
    pub blue: ColorRange,
    /// Side of the square structuring element of the opening (pixels, odd; 1 disables it).
    #[serde(default = "default_open_kernel")]
    pub open_kernel_px: i32,
    /// What an overlap of the two colours in the image means.
    #[serde(default)]
    pub occlusion: Occlusion,
}

/// What the tracker assumes where the red and the blue blob overlap in the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Occlusion {
    /// The red object (the peg) enters the blue one (the tube's top) from above: the red
    /// pixels inside the blue blob's convex hull hide blue (they count as blue), and a red blob
    /// cut by the blue is the red object's visible part (it stays valid). Blobs are partial
    /// only when they touch the image border or are not solid.
    #[default]
    PegInTube,
    /// Overlapping blobs are partial (not valid): the tracker does not know which one is in
    /// front. See [`ColorRange::max_shared_boundary`] and
    /// [`ColorRange::min_solidity_touching`].
    Flag,
}

fn default_open_kernel() -> i32 {
    3
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            red: ColorRange::with_default_thresholds(170, 10, 120, 60),
            blue: ColorRange::with_default_thresholds(100, 130, 120, 60),
            open_kernel_px: default_open_kernel(),
            occlusion: Occlusion::default(),
        }
    }
}

impl TrackerConfig {
    /// Parses a TOML document:
    ///
    /// ```
    /// let config = vision::TrackerConfig::from_toml_str(r#"
    ///     open_kernel_px = 3
    ///     [red]
    ///     h_min = 170
    ///     h_max = 10
    ///     s_min = 120
    ///     v_min = 60
    ///     min_area_px = 12.0
    ///     [blue]
    ///     h_min = 100
    ///     h_max = 130
    ///     s_min = 120
    ///     v_min = 60
    ///     min_area_px = 12.0
    ///     min_solidity = 0.8
    /// "#).unwrap();
    /// assert_eq!(config.blue.min_solidity, 0.8);
    /// assert_eq!(config.red.min_solidity, 0.85); // the default
    /// ```
    pub fn from_toml_str(text: &str) -> Result<Self, VisionError> {
        let config: TrackerConfig =
            toml::from_str(text).map_err(|e| VisionError::Config(e.to_string()))?;
        config.check()?;
        Ok(config)
    }

    /// Reads a TOML file.
    pub fn from_toml_file(path: impl AsRef<std::path::Path>) -> Result<Self, VisionError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| VisionError::Io {
            path: path.display().to_string(),
            cause: e,
        })?;
        Self::from_toml_str(&text).map_err(|e| match e {
            VisionError::Config(msg) => VisionError::Config(format!("{}: {msg}", path.display())),
            other => other,
        })
    }

    /// The configuration as TOML.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a TrackerConfig always serialises")
    }

    /// Checks every value's range.
    pub fn check(&self) -> Result<(), VisionError> {
        self.red.check("red")?;
        self.blue.check("blue")?;
        if self.open_kernel_px < 1 || self.open_kernel_px % 2 == 0 || self.open_kernel_px > 31 {
            return Err(VisionError::Config(format!(
                "open_kernel_px must be odd, in 1..=31, got {}",
                self.open_kernel_px
            )));
        }
        Ok(())
    }
}

/// Which colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(usize)]
pub enum Color {
    /// The peg.
    Red = 0,
    /// The top of the tube.
    Blue = 1,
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
    /// Area over the area of the blob's convex hull, in (0, 1].
    pub solidity: f64,
    /// The blob touches the image border (it may continue outside).
    pub touches_border: bool,
    /// The blob touches a blob of the other colour (which may hide part of it).
    pub touches_other: bool,
    /// In [0, 1]: the share of the colour's mask the blob holds, times its solidity, scaled
    /// down for blobs close to the minimum area.
    pub confidence: f64,
    /// The blob is only partly visible (low solidity or cut by the border): its centroid is
    /// not the object's. Partial blobs are reported but are not [`BlobDetection::is_valid`].
    pub partial: bool,
}

impl BlobDetection {
    /// A whole, trustworthy blob.
    pub fn is_valid(&self) -> bool {
        !self.partial
    }
}

/// The red and the blue blob of one frame, each `None` if not seen at all.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Detections {
    /// The red blob.
    pub red: Option<BlobDetection>,
    /// The blue blob.
    pub blue: Option<BlobDetection>,
}

impl Detections {
    /// The blob of one colour.
    pub fn get(&self, color: Color) -> Option<&BlobDetection> {
        match color {
            Color::Red => self.red.as_ref(),
            Color::Blue => self.blue.as_ref(),
        }
    }
}

/// A reusable tracker. It keeps its scratch images between frames, so a frame costs no
/// allocation once the size is known. Not `Sync` (scratch state); `Send`.
#[derive(Debug)]
pub struct Tracker {
    config: TrackerConfig,
    kernel: Mat,
    near_kernel: Mat,
    raw: [Mat; 2],
    opened: [Mat; 2],
    blob_mask: Mat,
    pixels: Mat,
    near_other: Mat,
    touching: Mat,
    hull_mask: Mat,
}

impl Tracker {
    /// A tracker with the given configuration (checked).
    pub fn new(config: TrackerConfig) -> Result<Self, VisionError> {
        config.check()?;
        let k = config.open_kernel_px;
        let kernel = imgproc::get_structuring_element(
            imgproc::MORPH_RECT,
            Size::new(k, k),
            Point::new(-1, -1),
        )?;
        // Reach of the "touches the other colour" test: 2 px, across the darker, unsaturated
        // silhouette pixels that belong to neither mask.
        let near_kernel = imgproc::get_structuring_element(
            imgproc::MORPH_ELLIPSE,
            Size::new(5, 5),
            Point::new(-1, -1),
        )?;
        Ok(Tracker {
            config,
            kernel,
            near_kernel,
            raw: [Mat::default(), Mat::default()],
            opened: [Mat::default(), Mat::default()],
            blob_mask: Mat::default(),
            pixels: Mat::default(),
            near_other: Mat::default(),
            touching: Mat::default(),
            hull_mask: Mat::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// Finds the red and the blue blob in an RGB8 frame (row-major, top row first, no
    /// padding). The buffer is read in place, not copied.
    pub fn track_rgb(
        &mut self,
        rgb: &[u8],
        width: u32,
        height: u32,
    ) -> Result<Detections, VisionError> {
        crate::error::check_rgb_size(rgb.len(), width, height)?;
        self.threshold(rgb, width as i32, height as i32, [0, 1, 2])?;
        self.detect_both()
    }

    /// Finds the blobs in an OpenCV BGR image (as `VideoCapture` and `imread` return).
    pub fn track_bgr_mat(&mut self, bgr: &Mat) -> Result<Detections, VisionError> {
        if bgr.typ() != core::CV_8UC3 || bgr.empty() || !bgr.is_continuous() {
            return Err(VisionError::Config(format!(
                "expected a non-empty continuous 8-bit 3-channel BGR image, got type {} of {}x{}",
                bgr.typ(),
                bgr.cols(),
                bgr.rows()
            )));
        }
        let (w, h) = (bgr.cols(), bgr.rows());
        self.threshold(bgr.data_bytes()?, w, h, [2, 1, 0])?;
        self.detect_both()
    }

    /// The opened mask of one colour in the last frame (for debug overlays).
    pub fn mask_of_last_frame(&self, color: Color) -> &Mat {
        &self.opened[color as usize]
    }

    fn detect_both(&mut self) -> Result<Detections, VisionError> {
        let red = self.detect(Color::Red)?;
        let blue = self.detect(Color::Blue)?;
        Ok(Detections { red, blue })
    }

    /// Thresholds both colours in one pass over the pixels (`order` gives the byte offsets of
    /// R, G and B), then opens each mask into `self.opened`.
    fn threshold(
        &mut self,
        pixels: &[u8],
        width: i32,
        height: i32,
        order: [usize; 3],
    ) -> Result<(), VisionError> {
        for mask in &mut self.raw {
            if mask.rows() != height || mask.cols() != width {
                *mask = Mat::new_rows_cols_with_default(
                    height,
                    width,
                    core::CV_8UC1,
                    Scalar::all(0.0),
                )?;
            }
        }
        let [red_mask, blue_mask] = &mut self.raw;
        hsv_masks(
            pixels,
            order,
            [&self.config.red, &self.config.blue],
            [red_mask.data_bytes_mut()?, blue_mask.data_bytes_mut()?],
        );
        for c in 0..2 {
            if self.config.open_kernel_px > 1 {
                imgproc::morphology_ex_def(
                    &self.raw[c],
                    &mut self.opened[c],
                    imgproc::MORPH_OPEN,
                    &self.kernel,
                )?;
            } else {
                self.raw[c].copy_to(&mut self.opened[c])?;
            }
        }
        Ok(())
    }

    fn detect(&mut self, color: Color) -> Result<Option<BlobDetection>, VisionError> {
        let (range, own, other) = match color {
            Color::Red => (self.config.red, 0, 1),
            Color::Blue => (self.config.blue, 1, 0),
        };
        let total = core::count_non_zero(&self.opened[own])? as f64;
        if total < range.min_area_px {
            return Ok(None);
        }
        let mut contours = Vector::<Vector<Point>>::new();
        imgproc::find_contours_def(
            &self.opened[own],
            &mut contours,
            imgproc::RETR_EXTERNAL,
            imgproc::CHAIN_APPROX_SIMPLE,
        )?;
        let mut best: Option<(f64, usize)> = None;
        for (i, contour) in contours.iter().enumerate() {
            let area = imgproc::contour_area_def(&contour)?;
            if best.is_none_or(|(a, _)| area > a) {
                best = Some((area, i));
            }
        }
        let Some((_, index)) = best else {
            return Ok(None);
        };
        let contour = contours.get(index)?;
        let rect = imgproc::bounding_rect(&contour)?;
        let mut hull = Vector::<Point>::new();
        imgproc::convex_hull_def(&contour, &mut hull)?;
        let roi = Mat::roi(&self.opened[own], rect)?;
        let other_roi = Mat::roi(&self.opened[other], rect)?;
        // The other colour grown by 2 px (across the dark, unsaturated silhouette pixels that
        // belong to neither mask): where it touches this blob, it may be what hides part of it.
        imgproc::dilate_def(&other_roi, &mut self.near_other, &self.near_kernel)?;
        let fill = self.config.occlusion == Occlusion::PegInTube && color == Color::Blue;
        if fill {
            // The tube's top behind the peg: its mask and the (grown) red inside its hull.
            // `fill_convex_poly` has no offset: the hull is in image coordinates, so shift it.
            let shifted: Vector<Point> = hull
                .iter()
                .map(|p| Point::new(p.x - rect.x, p.y - rect.y))
                .collect();
            self.hull_mask = Mat::zeros(rect.height, rect.width, core::CV_8UC1)?.to_mat()?;
            imgproc::fill_convex_poly(
                &mut self.hull_mask,
                &shifted,
                Scalar::all(255.0),
                imgproc::LINE_8,
                0,
            )?;
            // The blob's own pixels in `blob_mask`, with the red added in `pixels`.
            core::bitwise_and_def(&roi, &self.hull_mask, &mut self.blob_mask)?;
            core::bitwise_or_def(&roi, &self.near_other, &mut self.touching)?;
            core::bitwise_and_def(&self.touching, &self.hull_mask, &mut self.pixels)?;
        } else {
            // The pixels of the opened mask inside the contour (not the contour polygon): draw
            // the filled contour in the bounding box and AND it with the mask.
            self.blob_mask = Mat::zeros(rect.height, rect.width, core::CV_8UC1)?.to_mat()?;
            imgproc::draw_contours(
                &mut self.blob_mask,
                &contours,
                index as i32,
                Scalar::all(255.0),
                imgproc::FILLED,
                imgproc::LINE_8,
                &core::no_array(),
                i32::MAX,
                Point::new(-rect.x, -rect.y),
            )?;
            core::bitwise_and_def(&roi, &self.blob_mask, &mut self.pixels)?;
        }
        let m = imgproc::moments(&self.pixels, true)?;
        if m.m00 < range.min_area_px {
            return Ok(None);
        }
        // Pixel count against the hull polygon's area through pixel centres: add half a pixel
        // of boundary (perimeter / 2) so that a full disc has a solidity close to 1.
        let hull_area = imgproc::contour_area_def(&hull)? + 0.5 * imgproc::arc_length(&hull, true)?;
        let solidity = if hull_area > 0.0 {
            (m.m00 / hull_area).min(1.0)
        } else {
            1.0
        };
        let (w, h) = (self.opened[own].cols(), self.opened[own].rows());
        let touches_border =
            rect.x <= 0 || rect.y <= 0 || rect.x + rect.width >= w || rect.y + rect.height >= h;
        // The blob's own pixels next to the other colour.
        let own = if fill { &self.blob_mask } else { &self.pixels };
        core::bitwise_and_def(own, &self.near_other, &mut self.touching)?;
        let shared_px = core::count_non_zero(&self.touching)? as f64;
        let touches_other = shared_px > 0.0;
        let shared_fraction = shared_px / imgproc::arc_length(&contour, true)?.max(1.0);
        let overlap_partial = match self.config.occlusion {
            Occlusion::PegInTube => false,
            Occlusion::Flag => {
                shared_fraction > range.max_shared_boundary
                    || (touches_other && solidity < range.min_solidity_touching)
            }
        };
        let partial = touches_border || solidity < range.min_solidity || overlap_partial;
        let size_factor = (m.m00 / (4.0 * range.min_area_px)).min(1.0);
        Ok(Some(BlobDetection {
            u_px: rect.x as f64 + m.m10 / m.m00,
            v_px: rect.y as f64 + m.m01 / m.m00,
            area_px: m.m00,
            solidity,
            touches_border,
            touches_other,
            confidence: ((m.m00 / total).min(1.0) * solidity * size_factor).clamp(0.0, 1.0),
            partial,
        }))
    }
}

/// OpenCV's 8-bit RGB to HSV conversion of one pixel: `(h, s, v)` with `h` in 0..180
/// (degrees / 2), `s` and `v` in 0..=255 (`cv::cvtColor(COLOR_RGB2HSV)`, up to rounding).
#[inline]
pub fn rgb_to_hsv8(r: u8, g: u8, b: u8) -> (u8, u8, u8) {
    let (r, g, b) = (r as i32, g as i32, b as i32);
    let v = r.max(g).max(b);
    let diff = v - r.min(g).min(b);
    let s = if v == 0 { 0 } else { (255 * diff + v / 2) / v };
    if diff == 0 {
        return (0, s as u8, v as u8);
    }
    let h = if v == r {
        60.0 * (g - b) as f32 / diff as f32
    } else if v == g {
        120.0 + 60.0 * (b - r) as f32 / diff as f32
    } else {
        240.0 + 60.0 * (r - g) as f32 / diff as f32
    };
    let h = if h < 0.0 { h + 360.0 } else { h };
    let h8 = (h * 0.5).round() as i32;
    (
        (if h8 >= 180 { h8 - 180 } else { h8 }) as u8,
        s as u8,
        v as u8,
    )
}

#[inline]
fn in_hue(range: &ColorRange, h: u8) -> bool {
    if range.h_min <= range.h_max {
        h >= range.h_min && h <= range.h_max
    } else {
        h >= range.h_min || h <= range.h_max
    }
}

/// One pass over the pixels: 255 where a pixel is in a colour's HSV box, 0 elsewhere.
fn hsv_masks(pixels: &[u8], order: [usize; 3], ranges: [&ColorRange; 2], masks: [&mut [u8]; 2]) {
    let [red, blue] = masks;
    let v_floor = ranges[0].v_min.min(ranges[1].v_min);
    let s_floor = ranges[0].s_min.min(ranges[1].s_min);
    for ((px, r_out), b_out) in pixels
        .chunks_exact(3)
        .zip(red.iter_mut())
        .zip(blue.iter_mut())
    {
        let (r, g, b) = (px[order[0]], px[order[1]], px[order[2]]);
        // Cheap rejection of dark or grey pixels before the hue.
        let v = r.max(g).max(b);
        let diff = v - r.min(g).min(b);
        if v < v_floor || (diff as u32 * 255) < (s_floor as u32 * v as u32).saturating_sub(v as u32)
        {
            *r_out = 0;
            *b_out = 0;
            continue;
        }
        let (h, s, v) = rgb_to_hsv8(r, g, b);
        let hit = |c: &ColorRange| s >= c.s_min && v >= c.v_min && in_hue(c, h);
        *r_out = if hit(ranges[0]) { 255 } else { 0 };
        *b_out = if hit(ranges[1]) { 255 } else { 0 };
    }
}
