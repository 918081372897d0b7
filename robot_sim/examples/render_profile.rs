//! Where a two-camera render's time goes (peg-in-hole scene, 320x240, Mesa llvmpipe):
//!
//! ```text
//! cargo run --release -p robot_sim --example render_profile
//! ```
//!
//! For the scene's multisampling and without it, the median per tick of each stage: the
//! kinematics (`mj_forward`, or `mj_kinematics` + `mj_camlight`, all the renderer needs), the
//! scene update of each camera, the draw of each camera, and the read-back (one per camera, or
//! one for both cameras drawn side by side).

use robot_sim::camera::camera_id;
use robot_sim::mujoco_rs::prelude::*;
use robot_sim::mujoco_rs::renderer::MjRenderer;
use robot_sim::panda::{Command, PandaSim};
use robot_sim::scenes::{Scene, load_mjcf};
use std::time::Instant;

const W: i32 = 320;
const H: i32 = 240;
const FRAMES: usize = 100;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let base = Scene::PegInHole.mjcf().into_owned();
    for (samples, slices) in [(4, 28), (0, 28), (0, 12)] {
        let xml = base.replace(
            "<quality shadowsize=\"0\"/>",
            &format!("<quality shadowsize=\"0\" offsamples=\"{samples}\" numslices=\"{slices}\"/>"),
        );
        assert_ne!(xml, base, "the scene's <quality> element changed");
        let model = load_mjcf("peg_in_hole", &xml).unwrap();
        // The renderer only to hold a current GL context on this thread.
        let _gl = MjRenderer::builder()
            .width(W as u32)
            .height(H as u32)
            .rgb(true)
            .depth(false)
            .build(&model)
            .unwrap();
        // SAFETY: the renderer above made its EGL context current on this thread and outlives
        // the context (dropped first, at the end of this scope).
        #[allow(unsafe_code)]
        let mut ctx = unsafe { MjrContext::new(&model) };
        ctx.offscreen();
        let mut scene = MjvScene::new(&model, model.ffi().ngeom as usize + 50);
        let opt = MjvOption::default();
        let pert = MjvPerturb::default();
        let mut cams: Vec<MjvCamera> = ["cam1", "cam2"]
            .iter()
            .map(|c| MjvCamera::new_fixed(camera_id(&model, c).unwrap()))
            .collect();
        let mut sim = PandaSim::new(Scene::PegInHole, 1).unwrap();
        let mut data = MjData::new(model.clone());
        sim.command(Command::CartesianVelocity {
            v_metres_per_sec: [0.0, 0.02, -0.02],
        })
        .unwrap();
        let mut rgb_one = vec![0u8; (3 * W * H) as usize];
        let mut rgb_both = vec![0u8; (6 * W * H) as usize];
        let (mut fwd, mut kin, mut upd, mut draw, mut read2, mut read1) =
            (vec![], vec![], vec![], vec![], vec![], vec![]);
        let (mut seq, mut batch) = (vec![], vec![]);
        for frame in 0..FRAMES + 5 {
            sim.step(0.02).unwrap();
            data.qpos_mut().copy_from_slice(sim.data().qpos());
            data.mocap_pos_mut().copy_from_slice(sim.data().mocap_pos());
            data.mocap_quat_mut()
                .copy_from_slice(sim.data().mocap_quat());
            let t0 = Instant::now();
            data.forward();
            let t1 = Instant::now();
            data.kinematics();
            data.camlight();
            let t2 = Instant::now();
            let (mut u, mut d) = (0.0, 0.0);
            for (i, cam) in cams.iter_mut().enumerate() {
                let a = Instant::now();
                scene.update(&mut data, &opt, &pert, cam);
                let b = Instant::now();
                scene.render(&MjrRectangle::new(i as i32 * W, 0, W, H), &ctx);
                let c = Instant::now();
                u += (b - a).as_secs_f64();
                d += (c - b).as_secs_f64();
            }
            let t3 = Instant::now();
            for i in 0..2 {
                ctx.read_pixels(Some(&mut rgb_one), None, &MjrRectangle::new(i * W, 0, W, H))
                    .unwrap();
            }
            let t4 = Instant::now();
            ctx.read_pixels(
                Some(&mut rgb_both),
                None,
                &MjrRectangle::new(0, 0, 2 * W, H),
            )
            .unwrap();
            let t5 = Instant::now();
            // Per camera: update, draw, read back (as RenderThread did); then both drawn side
            // by side and read back once.
            for (i, cam) in cams.iter_mut().enumerate() {
                scene.update(&mut data, &opt, &pert, cam);
                scene.render(&MjrRectangle::new(i as i32 * W, 0, W, H), &ctx);
                ctx.read_pixels(
                    Some(&mut rgb_one),
                    None,
                    &MjrRectangle::new(i as i32 * W, 0, W, H),
                )
                .unwrap();
            }
            let t6 = Instant::now();
            for (i, cam) in cams.iter_mut().enumerate() {
                scene.update(&mut data, &opt, &pert, cam);
                scene.render(&MjrRectangle::new(i as i32 * W, 0, W, H), &ctx);
            }
            ctx.read_pixels(
                Some(&mut rgb_both),
                None,
                &MjrRectangle::new(0, 0, 2 * W, H),
            )
            .unwrap();
            let t7 = Instant::now();
            if frame >= 5 {
                seq.push((t6 - t5).as_secs_f64() * 1e3);
                batch.push((t7 - t6).as_secs_f64() * 1e3);
            }
            if frame >= 5 {
                fwd.push((t1 - t0).as_secs_f64() * 1e3);
                kin.push((t2 - t1).as_secs_f64() * 1e3);
                upd.push(u * 1e3);
                draw.push(d * 1e3);
                read2.push((t4 - t3).as_secs_f64() * 1e3);
                read1.push((t5 - t4).as_secs_f64() * 1e3);
            }
        }
        println!(
            "offsamples {samples}, numslices {slices}: mj_forward {:.3} ms, kinematics+camlight {:.3}, scene update x2 \
             {:.3}, draw x2 {:.3}, read-back 2 x 320x240 {:.3}, 1 x 640x240 {:.3} (medians of \
             {FRAMES} ticks)",
            median(&mut fwd),
            median(&mut kin),
            median(&mut upd),
            median(&mut draw),
            median(&mut read2),
            median(&mut read1)
        );
        println!(
            "  whole two-camera render: per camera (update, draw, read) {:.3} ms; both drawn \
             then one read-back {:.3} ms",
            median(&mut seq),
            median(&mut batch)
        );
    }
}
