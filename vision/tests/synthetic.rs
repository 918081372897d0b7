//! The tracker on synthetic frames: discs drawn at known sub-pixel centres with OpenCV, with
//! seeded sensor noise; hue wrap-around of red; partial and missing blobs; bad input; the
//! frame sources (image folder, video file, missing camera) and the TOML configuration.

use opencv::core::{self, Mat, Point, Scalar};
use opencv::imgproc;
use opencv::prelude::*;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use vision::source::{CaptureSource, FrameSource, ImageSequence, PushedFrames};
use vision::{Occlusion, Tracker, TrackerConfig, VisionError};

const W: i32 = 320;
const H: i32 = 240;

/// An RGB canvas (grey table).
fn canvas() -> Mat {
    Mat::new_rows_cols_with_default(H, W, core::CV_8UC3, Scalar::new(150.0, 150.0, 145.0, 0.0))
        .unwrap()
}

/// A filled disc with a sub-pixel centre (8 fractional bits), `rgb` in the buffer's order.
fn disc(img: &mut Mat, u: f64, v: f64, r: f64, rgb: [f64; 3]) {
    let s = 256.0;
    imgproc::circle(
        img,
        Point::new((u * s).round() as i32, (v * s).round() as i32),
        (r * s).round() as i32,
        Scalar::new(rgb[0], rgb[1], rgb[2], 0.0),
        imgproc::FILLED,
        imgproc::LINE_AA,
        8,
    )
    .unwrap();
}

/// A filled axis-aligned rectangle, `rgb` in the buffer's order.
fn rect(img: &mut Mat, r: core::Rect, rgb: [f64; 3]) {
    imgproc::rectangle(
        img,
        r,
        Scalar::new(rgb[0], rgb[1], rgb[2], 0.0),
        imgproc::FILLED,
        imgproc::LINE_8,
        0,
    )
    .unwrap();
}

fn bytes(img: &Mat) -> Vec<u8> {
    img.data_bytes().unwrap().to_vec()
}

fn add_noise(rgb: &mut [u8], sigma: f64, seed: u64) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let normal = Normal::new(0.0, sigma).unwrap();
    for b in rgb {
        *b = (*b as f64 + normal.sample(&mut rng))
            .round()
            .clamp(0.0, 255.0) as u8;
    }
}

fn track(rgb: &[u8]) -> vision::Detections {
    track_with(rgb, TrackerConfig::default())
}

fn track_with(rgb: &[u8], config: TrackerConfig) -> vision::Detections {
    Tracker::new(config)
        .unwrap()
        .track_rgb(rgb, W as u32, H as u32)
        .unwrap()
}

/// The tracker that flags every overlap ([`Occlusion::Flag`]).
fn flagging() -> TrackerConfig {
    TrackerConfig {
        occlusion: Occlusion::Flag,
        ..TrackerConfig::default()
    }
}

const RED: [f64; 3] = [220.0, 20.0, 20.0];
const BLUE: [f64; 3] = [20.0, 30.0, 220.0];

#[test]
fn noisy_discs_are_found_at_their_sub_pixel_centres() {
    let cases = [
        (100.25, 80.5, 9.0, 200.75, 150.125, 12.0),
        (40.6, 200.3, 6.0, 280.1, 30.9, 7.5),
    ];
    for (seed, (ru, rv, rr, bu, bv, br)) in cases.into_iter().enumerate() {
        let mut img = canvas();
        disc(&mut img, ru, rv, rr, RED);
        disc(&mut img, bu, bv, br, BLUE);
        let mut rgb = bytes(&img);
        add_noise(&mut rgb, 8.0, seed as u64);
        let seen = track(&rgb);
        let red = seen.red.expect("red");
        let blue = seen.blue.expect("blue");
        assert!(
            (red.u_px - ru).abs() < 0.25 && (red.v_px - rv).abs() < 0.25,
            "{red:?}"
        );
        assert!(
            (blue.u_px - bu).abs() < 0.25 && (blue.v_px - bv).abs() < 0.25,
            "{blue:?}"
        );
        // Within a one-pixel ring of the disc's area (antialiased edge pixels count or not).
        let area = std::f64::consts::PI * rr * rr;
        let ring = 2.0 * std::f64::consts::PI * rr;
        assert!(
            (red.area_px - area).abs() < ring,
            "{} vs {area}",
            red.area_px
        );
        assert!(red.is_valid() && blue.is_valid());
        assert!(red.solidity > 0.9 && red.confidence > 0.8, "{red:?}");
    }
}

#[test]
fn red_is_found_on_both_sides_of_the_hue_wrap() {
    // Hue 5 (orange-red) and hue 175 (magenta-red) in OpenCV's 0..180 scale.
    for rgb in [[230.0, 40.0, 10.0], [230.0, 10.0, 50.0]] {
        let mut img = canvas();
        disc(&mut img, 160.0, 120.0, 10.0, rgb);
        let seen = track(&bytes(&img));
        let red = seen.red.unwrap_or_else(|| panic!("no red for {rgb:?}"));
        assert!((red.u_px - 160.0).abs() < 0.2 && (red.v_px - 120.0).abs() < 0.2);
        assert!(seen.blue.is_none());
    }
}

#[test]
fn the_largest_blob_wins_and_specks_are_removed() {
    let mut img = canvas();
    disc(&mut img, 60.0, 60.0, 5.0, RED);
    disc(&mut img, 220.0, 140.0, 11.0, RED);
    let mut rgb = bytes(&img);
    // Isolated red pixels (salt noise) must not matter.
    for i in 0..40 {
        let p = ((i * 7919) % (W * H) as usize) * 3;
        rgb[p..p + 3].copy_from_slice(&[230, 10, 10]);
    }
    let red = track(&rgb).red.unwrap();
    assert!(
        (red.u_px - 220.0).abs() < 0.3 && (red.v_px - 140.0).abs() < 0.3,
        "{red:?}"
    );
    assert!(
        red.confidence < 0.95,
        "two red blobs lower the confidence: {red:?}"
    );
}

#[test]
fn a_notched_blob_is_partial_and_a_border_blob_too() {
    // The peg (red) covering part of the tube's top (blue) from the camera's view.
    let mut img = canvas();
    disc(&mut img, 160.0, 120.0, 14.0, BLUE);
    rect(&mut img, core::Rect::new(155, 95, 10, 30), RED);
    let seen = track_with(&bytes(&img), flagging());
    let blue = seen.blue.expect("the blue top is still seen");
    assert!(blue.partial && !blue.is_valid(), "{blue:?}");
    // The flagging tracker cannot tell which of two overlapping blobs is in front: the peg,
    // whose long sides run along the blue, is flagged too.
    let red = seen.red.unwrap();
    assert!(red.touches_other && red.partial, "{red:?}");

    let mut img = canvas();
    disc(&mut img, 2.0, 120.0, 10.0, RED);
    let red = track(&bytes(&img)).red.expect("a half disc at the border");
    assert!(red.touches_border && red.partial, "{red:?}");
}

#[test]
fn the_peg_in_tube_tracker_measures_the_tube_behind_the_peg_and_the_pegs_visible_part() {
    // The peg (red, in front) crosses the tube's top (blue) from above and ends inside it: the
    // default tracker counts the red inside the blue's hull as blue, so the blue centroid is the
    // whole disc's; the red blob is what is visible of the peg.
    let mut img = canvas();
    disc(&mut img, 160.3, 120.6, 14.0, BLUE);
    rect(&mut img, core::Rect::new(155, 95, 10, 30), RED);
    let seen = track(&bytes(&img));
    let (red, blue) = (seen.red.unwrap(), seen.blue.unwrap());
    assert!(red.is_valid() && blue.is_valid(), "{red:?} {blue:?}");
    assert!(blue.touches_other && red.touches_other);
    // Within half a pixel: the peg hides the disc's top, where the hull's chord between the
    // visible arcs cuts off a cap about 1 px high.
    assert!(
        (blue.u_px - 160.3).abs() < 0.2 && (blue.v_px - 120.6).abs() < 0.5,
        "the whole tube top's centre: {blue:?}"
    );
    // The red rectangle: columns 155..=164, rows 95..=124, all of it in front.
    assert!(
        (red.u_px - 159.5).abs() < 0.1 && (red.v_px - 109.5).abs() < 0.1,
        "{red:?}"
    );

    // The blue in front of the peg's lower part (the tube's front wall): the red blob is the
    // visible part above it, still valid, and its centroid moves up by half the part hidden.
    let mut img = canvas();
    rect(&mut img, core::Rect::new(155, 95, 10, 30), RED);
    rect(&mut img, core::Rect::new(140, 115, 40, 20), BLUE);
    let seen = track(&bytes(&img));
    let (red, blue) = (seen.red.unwrap(), seen.blue.unwrap());
    assert!(red.is_valid() && blue.is_valid(), "{red:?} {blue:?}");
    assert!(
        (red.u_px - 159.5).abs() < 0.1 && (red.v_px - 104.5).abs() < 0.1,
        "rows 95..=114 visible: {red:?}"
    );
    assert!(
        (blue.u_px - 159.5).abs() < 0.1 && (blue.v_px - 124.5).abs() < 0.1,
        "{blue:?}"
    );
    // The flagging tracker calls both partial.
    let seen = track_with(&bytes(&img), flagging());
    assert!(seen.red.unwrap().partial || seen.blue.unwrap().partial);
}

#[test]
fn nothing_or_too_little_is_none() {
    let seen = track(&bytes(&canvas()));
    assert!(seen.red.is_none() && seen.blue.is_none());
    let mut img = canvas();
    disc(&mut img, 100.0, 100.0, 1.5, RED);
    assert!(
        track(&bytes(&img)).red.is_none(),
        "a blob below min_area_px is not reported"
    );
}

#[test]
fn wrong_buffer_size_is_an_error() {
    let mut t = Tracker::new(TrackerConfig::default()).unwrap();
    let err = t.track_rgb(&[0; 100], 10, 10).unwrap_err();
    assert!(
        matches!(
            err,
            VisionError::FrameSize {
                expected: 300,
                got: 100,
                ..
            }
        ),
        "{err}"
    );
    let mut src = PushedFrames::new("sim cam1");
    assert!(src.push(vec![0; 5], 2, 2, 0).is_err());
}

#[test]
fn toml_configuration_round_trips_and_rejects_bad_values() {
    let config = TrackerConfig::default();
    let text = config.to_toml_string();
    assert_eq!(TrackerConfig::from_toml_str(&text).unwrap(), config);
    // The occlusion model: the default written out, the other one read, a typo refused.
    assert!(text.contains("occlusion = \"peg_in_tube\""), "{text}");
    let flag = TrackerConfig::from_toml_str(&text.replace("peg_in_tube", "flag")).unwrap();
    assert_eq!(flag.occlusion, Occlusion::Flag);
    let err = TrackerConfig::from_toml_str(&text.replace("peg_in_tube", "peg_in_hole"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("peg_in_hole"), "{err}");
    let bad = text.replace("open_kernel_px = 3", "open_kernel_px = 4");
    let err = TrackerConfig::from_toml_str(&bad).unwrap_err().to_string();
    assert!(err.contains("open_kernel_px must be odd"), "{err}");
    let bad = text.replacen("h_max = 10", "h_max = 200", 1);
    assert!(TrackerConfig::from_toml_str(&bad).is_err());
    let unknown = format!("{text}\ncolour = 3\n");
    let err = TrackerConfig::from_toml_str(&unknown)
        .unwrap_err()
        .to_string();
    assert!(err.contains("colour"), "{err}");
    let err = TrackerConfig::from_toml_file("/nonexistent/tracker.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("/nonexistent/tracker.toml"), "{err}");
}

#[test]
fn pushed_frames_are_lent_without_a_copy() {
    let mut img = canvas();
    disc(&mut img, 50.0, 60.0, 8.0, RED);
    let rgb = bytes(&img);
    let ptr = rgb.as_ptr();
    let mut src = PushedFrames::new("sim cam1");
    src.push(rgb, W as u32, H as u32, 42).unwrap();
    let frame = src.next_frame().unwrap().unwrap();
    assert_eq!(frame.data.as_ptr(), ptr, "the same buffer, not a copy");
    assert_eq!((frame.stamp_ns, frame.seq), (42, 0));
    let mut t = Tracker::new(TrackerConfig::default()).unwrap();
    let red = t
        .track_rgb(frame.data, frame.width, frame.height)
        .unwrap()
        .red
        .unwrap();
    assert!((red.u_px - 50.0).abs() < 0.2);
    assert!(src.next_frame().unwrap().is_none());
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("lfd-vision-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Frames with the red disc moving right by 10 px per frame, as BGR images.
fn moving_frames(n: usize) -> Vec<Mat> {
    (0..n)
        .map(|i| {
            let mut img = canvas();
            disc(&mut img, 60.0 + 10.0 * i as f64, 100.0, 9.0, RED);
            disc(&mut img, 200.0, 150.0, 10.0, BLUE);
            let mut bgr = Mat::default();
            imgproc::cvt_color_def(&img, &mut bgr, imgproc::COLOR_RGB2BGR).unwrap();
            bgr
        })
        .collect()
}

#[test]
fn an_image_folder_is_read_in_order() {
    let dir = temp_dir("seq");
    for (i, bgr) in moving_frames(4).iter().enumerate() {
        let path = dir.join(format!("frame_{i:03}.png"));
        assert!(opencv::imgcodecs::imwrite_def(path.to_str().unwrap(), bgr).unwrap());
    }
    std::fs::write(dir.join("notes.txt"), "not an image").unwrap();
    let mut src = ImageSequence::open(&dir, 100_000_000).unwrap();
    assert_eq!(src.len(), 4);
    let mut t = Tracker::new(TrackerConfig::default()).unwrap();
    let mut i = 0;
    while let Some(frame) = src.next_frame().unwrap() {
        assert_eq!(frame.stamp_ns, i * 100_000_000);
        let red = t
            .track_rgb(frame.data, frame.width, frame.height)
            .unwrap()
            .red
            .unwrap();
        assert!(
            (red.u_px - (60.0 + 10.0 * i as f64)).abs() < 0.2,
            "frame {i}: {red:?}"
        );
        i += 1;
    }
    assert_eq!(i, 4);
    let empty = temp_dir("empty");
    let err = ImageSequence::open(&empty, 1).unwrap_err().to_string();
    assert!(err.contains("no .png"), "{err}");
    assert!(ImageSequence::open("/nonexistent/frames", 1).is_err());
}

#[test]
fn a_video_file_is_read_frame_by_frame() {
    let dir = temp_dir("video");
    let path = dir.join("demo.avi");
    let frames = moving_frames(5);
    let fourcc = opencv::videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let mut writer = opencv::videoio::VideoWriter::new(
        path.to_str().unwrap(),
        fourcc,
        10.0,
        core::Size::new(W, H),
        true,
    )
    .unwrap();
    assert!(writer.is_opened().unwrap(), "OpenCV's MJPEG writer");
    for f in &frames {
        writer.write(f).unwrap();
    }
    writer.release().unwrap();
    let mut src = CaptureSource::video_file(&path).unwrap();
    let mut t = Tracker::new(TrackerConfig::default()).unwrap();
    let mut us = Vec::new();
    while let Some(frame) = src.next_frame().unwrap() {
        assert_eq!((frame.width, frame.height), (W as u32, H as u32));
        us.push(
            t.track_rgb(frame.data, frame.width, frame.height)
                .unwrap()
                .red
                .unwrap()
                .u_px,
        );
    }
    assert_eq!(us.len(), 5);
    for (i, u) in us.iter().enumerate() {
        // JPEG compression moves edges a little.
        assert!((u - (60.0 + 10.0 * i as f64)).abs() < 0.5, "frame {i}: {u}");
    }
    let err = CaptureSource::video_file(dir.join("missing.avi"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("missing.avi") && err.contains("no such file"),
        "{err}"
    );
}

#[test]
fn a_missing_camera_device_is_a_clear_error() {
    let err = CaptureSource::camera(63, None).unwrap_err();
    match &err {
        VisionError::SourceUnavailable { source_name, .. } => {
            assert!(source_name.contains("/dev/video63"), "{err}")
        }
        other => panic!("expected SourceUnavailable, got {other}"),
    }
    assert!(err.to_string().contains("no such device"), "{err}");
}

#[test]
fn the_fused_hsv_threshold_agrees_with_opencv_cvtcolor() {
    use rand::Rng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let n = 64 * 64;
    let rgb: Vec<u8> = (0..n * 3).map(|_| rng.random()).collect();
    let mat = Mat::new_rows_cols_with_bytes::<core::Vec3b>(64, 64, &rgb).unwrap();
    let mut hsv = Mat::default();
    imgproc::cvt_color_def(&mat, &mut hsv, imgproc::COLOR_RGB2HSV).unwrap();
    let reference = hsv.data_bytes().unwrap();
    let mut worst = (0i32, 0i32, 0i32);
    for i in 0..n {
        let (h, s, v) = vision::tracker::rgb_to_hsv8(rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]);
        let dh = (h as i32 - reference[3 * i] as i32).abs();
        let dh = dh.min(180 - dh);
        worst.0 = worst.0.max(dh);
        worst.1 = worst.1.max((s as i32 - reference[3 * i + 1] as i32).abs());
        worst.2 = worst.2.max((v as i32 - reference[3 * i + 2] as i32).abs());
    }
    assert!(
        worst.0 <= 1 && worst.1 <= 1 && worst.2 == 0,
        "max |dh|, |ds|, |dv| = {worst:?}"
    );
}

#[test]
fn bgr_images_give_the_same_detections_as_rgb() {
    let mut img = canvas();
    disc(&mut img, 100.3, 80.7, 9.0, RED);
    disc(&mut img, 200.0, 150.0, 12.0, BLUE);
    let rgb = bytes(&img);
    let mut bgr = Mat::default();
    imgproc::cvt_color_def(&img, &mut bgr, imgproc::COLOR_RGB2BGR).unwrap();
    let mut t = Tracker::new(TrackerConfig::default()).unwrap();
    assert_eq!(t.track_bgr_mat(&bgr).unwrap(), track(&rgb));
}

#[test]
fn overlapping_blobs_are_partial_but_tangent_ones_are_not() {
    // Tangent: the discs' edges meet at one point.
    let mut img = canvas();
    disc(&mut img, 100.0, 120.0, 12.0, BLUE);
    disc(&mut img, 124.5, 120.0, 12.0, RED);
    let seen = track(&bytes(&img));
    let (r, b) = (seen.red.unwrap(), seen.blue.unwrap());
    assert!(r.is_valid() && b.is_valid(), "{r:?} {b:?}");
    // Overlapping: the red disc in front hides a shallow cap of the blue one.
    let mut img = canvas();
    disc(&mut img, 100.0, 120.0, 12.0, BLUE);
    disc(&mut img, 118.0, 120.0, 10.0, RED);
    let seen = track_with(&bytes(&img), flagging());
    let b = seen.blue.unwrap();
    assert!(b.touches_other && b.partial, "{b:?}");
}
