//! Headless offscreen rendering on a dedicated thread.
//!
//! MuJoCo's `MjRenderer` owns an OpenGL (EGL pbuffer) context and is not `Send`, so a
//! [`RenderThread`] creates it on a thread of its own together with a private `MjData`.
//! A render request carries a [`StateSnapshot`] (positions and mocap poses), which the thread
//! copies into its data, runs the kinematics (`mj_forward`) and renders each requested camera.
//! The simulation thread is never blocked by OpenGL state and never shares its `MjData`.

use crate::SimError;
use crate::camera::camera_id;
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;
use mujoco_rs::wrappers::mj_model::traits::ModelType;
use std::sync::Arc;
use std::sync::mpsc::{self, Receiver, Sender, SyncSender};
use std::thread::JoinHandle;

/// The part of the simulation state that determines what the cameras see.
#[derive(Debug, Clone, PartialEq)]
pub struct StateSnapshot {
    /// Simulation time (seconds).
    pub time_secs: f64,
    /// Generalised positions (`nq`).
    pub qpos: Vec<f64>,
    /// Mocap body positions (`nmocap`).
    pub mocap_pos: Vec<[f64; 3]>,
    /// Mocap body orientations as quaternions `w, x, y, z` (`nmocap`).
    pub mocap_quat: Vec<[f64; 4]>,
}

impl StateSnapshot {
    /// Copies the render-relevant state out of `data`.
    pub fn of<M: ModelType>(data: &MjData<M>) -> Self {
        StateSnapshot {
            time_secs: data.time(),
            qpos: data.qpos().to_vec(),
            mocap_pos: data.mocap_pos().to_vec(),
            mocap_quat: data.mocap_quat().to_vec(),
        }
    }
}

/// One rendered image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// Camera name.
    pub camera: String,
    /// Width (pixels).
    pub width: u32,
    /// Height (pixels).
    pub height: u32,
    /// RGB8 pixels, row-major, top row first.
    pub rgb: Vec<u8>,
}

type Reply = SyncSender<Result<Vec<Image>, SimError>>;

struct Job {
    snapshot: StateSnapshot,
    reply: Reply,
}

/// A renderer for a fixed set of cameras, living on its own thread.
#[derive(Debug)]
pub struct RenderThread {
    jobs: Option<Sender<Job>>,
    handle: Option<JoinHandle<()>>,
    width: u32,
    height: u32,
    cameras: Vec<String>,
}

impl RenderThread {
    /// Starts the thread and opens the offscreen context; returns once the renderer is ready
    /// (or with the error that prevented it, e.g. no EGL).
    pub fn spawn(
        model: Arc<MjModel>,
        cameras: &[&str],
        width: u32,
        height: u32,
    ) -> Result<Self, SimError> {
        let global = &model.vis().global;
        let (max_width, max_height) = (global.offwidth as u32, global.offheight as u32);
        if width == 0 || height == 0 || width > max_width || height > max_height {
            return Err(SimError::RenderSize {
                width,
                height,
                max_width,
                max_height,
            });
        }
        let ids = cameras
            .iter()
            .map(|name| camera_id(&model, name).map(|id| (id, (*name).to_owned())))
            .collect::<Result<Vec<_>, _>>()?;
        let (jobs_tx, jobs_rx) = mpsc::channel::<Job>();
        let (ready_tx, ready_rx) = mpsc::sync_channel::<Result<(), SimError>>(1);
        let handle = std::thread::Builder::new()
            .name("mujoco-render".into())
            .spawn(move || render_loop(model, ids, width, height, jobs_rx, ready_tx))
            .map_err(|e| SimError::Render(format!("cannot start the render thread: {e}")))?;
        ready_rx.recv().map_err(|_| SimError::RenderThreadGone)??;
        Ok(RenderThread {
            jobs: Some(jobs_tx),
            handle: Some(handle),
            width,
            height,
            cameras: cameras.iter().map(|c| (*c).to_owned()).collect(),
        })
    }

    /// Renders every camera at the given state; images come back in the order the cameras were
    /// given to [`RenderThread::spawn`].
    pub fn render(&self, snapshot: StateSnapshot) -> Result<Vec<Image>, SimError> {
        let (reply, result) = mpsc::sync_channel(1);
        self.jobs
            .as_ref()
            .ok_or(SimError::RenderThreadGone)?
            .send(Job { snapshot, reply })
            .map_err(|_| SimError::RenderThreadGone)?;
        result.recv().map_err(|_| SimError::RenderThreadGone)?
    }

    /// Image size `(width, height)`.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The cameras this thread renders.
    pub fn cameras(&self) -> &[String] {
        &self.cameras
    }
}

impl Drop for RenderThread {
    fn drop(&mut self) {
        // Closing the channel ends the loop; the GL context is destroyed on its own thread.
        self.jobs.take();
        if let Some(handle) = self.handle.take() {
            let _ = handle.join();
        }
    }
}

fn render_loop(
    model: Arc<MjModel>,
    cameras: Vec<(usize, String)>,
    width: u32,
    height: u32,
    jobs: Receiver<Job>,
    ready: SyncSender<Result<(), SimError>>,
) {
    let mut renderer = match MjRenderer::builder()
        .width(width)
        .height(height)
        .rgb(true)
        .depth(false)
        .build(&model)
    {
        Ok(r) => r,
        Err(e) => {
            let _ = ready.send(Err(SimError::Render(format!("{e:?}"))));
            return;
        }
    };
    let mut data = MjData::new(model.clone());
    data.forward();
    let _ = ready.send(Ok(()));
    for job in jobs {
        let result = render_once(
            &mut renderer,
            &mut data,
            &cameras,
            width,
            height,
            &job.snapshot,
        );
        let _ = job.reply.send(result);
    }
}

fn render_once(
    renderer: &mut MjRenderer,
    data: &mut MjData<Arc<MjModel>>,
    cameras: &[(usize, String)],
    width: u32,
    height: u32,
    snapshot: &StateSnapshot,
) -> Result<Vec<Image>, SimError> {
    let check = |what, expected: usize, got: usize| {
        if expected == got {
            Ok(())
        } else {
            Err(SimError::StateSize {
                what,
                expected,
                got,
            })
        }
    };
    check("qpos", data.qpos().len(), snapshot.qpos.len())?;
    check(
        "mocap_pos",
        data.mocap_pos().len(),
        snapshot.mocap_pos.len(),
    )?;
    check(
        "mocap_quat",
        data.mocap_quat().len(),
        snapshot.mocap_quat.len(),
    )?;
    data.qpos_mut().copy_from_slice(&snapshot.qpos);
    data.mocap_pos_mut().copy_from_slice(&snapshot.mocap_pos);
    data.mocap_quat_mut().copy_from_slice(&snapshot.mocap_quat);
    data.set_time(snapshot.time_secs);
    data.forward();
    let mut images = Vec::with_capacity(cameras.len());
    for (id, name) in cameras {
        renderer.set_camera(MjvCamera::new_fixed(*id));
        renderer
            .sync_data(data)
            .map_err(|e| SimError::Render(format!("{e:?}")))?;
        renderer
            .render()
            .map_err(|e| SimError::Render(format!("{e:?}")))?;
        let rgb = renderer
            .rgb_flat()
            .ok_or_else(|| SimError::Render("RGB output is disabled".into()))?
            .to_vec();
        images.push(Image {
            camera: name.clone(),
            width,
            height,
            rgb,
        });
    }
    Ok(images)
}
