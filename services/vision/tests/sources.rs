//! `lfd-vision --source CAMERA=images:DIR`: frames read in-process from a folder of PNGs are
//! tracked, published on the frame topic with wall-clock stamps, and give a pixel state.

mod common;

use common::*;
use lfd_msg::ClockKind;
use lfd_msg::camera::Frame;
use lfd_msg::topics;
use lfd_msg::vision::{BlobObservation, PixelState, PixelStatus};
use opencv::core::{Mat, Vec3b, Vector};

/// Writes `rgb` (320x240) as a PNG with OpenCV (which wants BGR).
fn write_png(path: &std::path::Path, rgb: &[u8]) {
    let mut bgr = rgb.to_vec();
    for px in bgr.chunks_exact_mut(3) {
        px.swap(0, 2);
    }
    let mat = Mat::new_rows_cols_with_bytes::<Vec3b>(H as i32, W as i32, &bgr).unwrap();
    assert!(opencv::imgcodecs::imwrite(path.to_str().unwrap(), &mat, &Vector::new()).unwrap());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_image_folder_gives_blobs_frames_and_a_pixel_state() {
    let dir = std::env::temp_dir().join(format!("lfd-vision-images-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let drawn = [((100, 80), (200, 150)), ((120, 90), (210, 60))];
    for (i, (red, blue)) in drawn.iter().enumerate() {
        write_png(
            &dir.join(format!("{i:03}.png")),
            &image(Some(*red), Some(*blue)),
        );
    }
    let spec1 = format!("cam1=images:{}", dir.display());
    let spec2 = format!("cam2=images:{}", dir.display());
    let prefix = "vt-images";
    let mut service = ServiceProcess::start(
        prefix,
        &[
            "--source",
            &spec1,
            "--source",
            &spec2,
            "--source-fps",
            "20",
            "--source-loop",
        ],
    );
    let session = connect(&service).await;
    let blobs = Sub::new(
        &session,
        topics::VISION_BLOBS.key(prefix, &["cam1"]).unwrap(),
    )
    .await;
    let frames = Sub::new(
        &session,
        topics::CAMERA_FRAME.key(prefix, &["cam2"]).unwrap(),
    )
    .await;
    let state = Sub::new(
        &session,
        topics::VISION_PIXEL_STATE.key(prefix, &[]).unwrap(),
    )
    .await;
    wait_alive(&session, &mut service).await;

    // Both images are seen (the folder loops), each blob within a pixel of its disc.
    let mut seen = [false; 2];
    for _ in 0..20 {
        let o: BlobObservation = blobs.next().await;
        assert_eq!(o.header.clock, ClockKind::Wall);
        let (red, blue) = (o.red.unwrap(), o.blue.unwrap());
        let i = drawn
            .iter()
            .position(|(r, b)| near((red.u_px, red.v_px), *r) && near((blue.u_px, blue.v_px), *b))
            .unwrap_or_else(|| panic!("blobs {red:?} {blue:?} match no drawn disc"));
        seen[i] = true;
        if seen == [true, true] {
            break;
        }
    }
    assert_eq!(seen, [true, true]);

    let f: Frame = frames.next().await;
    assert_eq!((f.camera.as_str(), f.width, f.height), ("cam2", W, H));
    assert_eq!(f.header.clock, ClockKind::Wall);
    assert_eq!(f.header.source, "vision");

    let s: PixelState = state
        .until(|s: &PixelState| s.pixels.iter().all(|p| p.status == PixelStatus::Fresh))
        .await;
    assert_eq!(s.header.clock, ClockKind::Wall);
    assert!(s.x_px.is_some());

    assert_eq!(
        service.terminate(std::time::Duration::from_secs(5)).code(),
        Some(0)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
