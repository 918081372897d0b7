//! `lfd_deploy`: the launch descriptors of deployments (`deploy/deployments/*.toml`, documented
//! in `deploy/DEPLOY.md`), which say which services of a task run on which machine, with which
//! arguments and zenoh settings.
//!
//! A descriptor is TOML, read strictly: an unknown field, a missing one or a value of the wrong
//! type is an error naming the file, the line and the field; so are the checks that need the
//! whole file (a service that is not one of the task's, a service on two hosts or on none, no
//! supervising host, a client without a router to connect to, a zenoh file that does not
//! exist). The files in `deploy/deployments/` are examples, checked by the tests.
//!
//! The descriptor says *what runs where*; how many episodes, from which seed, and the logs stay
//! flags of `lfd run` (the same deployment runs one episode or a thousand).
//!
//! What this crate is not: the running of a deployment. It opens no zenoh session and starts no
//! process (`lfd run --deploy` and `lfd eval --deploy`, in the `lfd` binary, do), so any tool
//! can read and check a descriptor with it.
//!
//! - [`task`]: the run vocabulary (task, robot and camera sources, controller);
//! - [`descriptor`]: the TOML tables as read;
//! - [`deployment`]: a descriptor read and checked ([`Deployment::parse`]).

pub mod deployment;
pub mod descriptor;
pub mod task;

pub use deployment::{Deployment, pipeline_prefix, task_services};
pub use descriptor::{
    Clock, Descriptor, Host, RouterSettings, ServiceSettings, ZenohMode, ZenohSettings,
};
pub use task::{CameraSource, Controller, RobotSource, Task, controller};

#[cfg(test)]
mod props;
#[cfg(test)]
mod tests;
