//! `lfd run --deploy FILE [--host NAME]`: this machine's part of a launch descriptor (the
//! router if the host has one, its services, the supervision of the episodes if it is the
//! supervising host, an evaluation's worker pipelines).
//!
//! The descriptor itself (its types, parsing and checks) is the `lfd_deploy` crate; this module
//! is the running of it: sessions, processes and the episodes, through the supervisor.

use crate::pipeline::StageFiles;
use crate::router::{Router, RouterArgs};
use crate::run_args::{RunArgs, check_devices};
use crate::supervisor::{Customise, Spec, Stop, Supervisor, network, specs};
use anyhow::{Context, Result, anyhow, bail};
use lfd_deploy::{Clock, Controller, Deployment, RobotSource, Task, ZenohMode};
use std::process::ExitCode;

/// Runs this machine's part of the deployment `args.deploy` (`lfd run --deploy FILE
/// [--host NAME]`): the router if the host has one, its services, and the supervision of the
/// episodes if it is the supervising host; the exit code.
pub fn run(mut args: RunArgs) -> Result<ExitCode> {
    let path = args.deploy.clone().expect("called with --deploy");
    let dep = Deployment::load(&path)?;
    let (host_name, host) = dep.host(args.host.as_deref())?;
    let (host_name, host) = (host_name.to_owned(), host.clone());
    let d = dep.descriptor.clone();
    if !dep.workers.is_empty() && dep.supervisor == host_name {
        bail!(
            "host `{host_name}` is the evaluator of the evaluation descriptor {}: run `lfd eval \
             {} --deploy {} --host {host_name}` there (`lfd run --deploy` runs the parts of the \
             worker hosts, {}, and of a router host)",
            path.display(),
            d.task.name(),
            path.display(),
            dep.workers
                .iter()
                .map(|(h, _)| h.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    args.task = Some(d.task);
    args.robot = d.robot;
    args.robot_name = d.robot_name.clone();
    args.cameras = d.cameras;
    args.camera_sources = d.camera_sources.clone();
    if d.robot == RobotSource::External {
        // The driver keeps its own clock.
        (args.realtime, args.lockstep) = (false, false);
    } else {
        args.realtime = d.clock.as_ref().map(|c| *c.get_ref()) == Some(Clock::Realtime);
        args.lockstep = !args.realtime;
    }
    args.sup.bus.prefix = d.key_prefix.clone();
    let controller = dep.controller.clone();
    check_devices(&args, &controller).map_err(|e| anyhow!("{}: {e:#}", path.display()))?;
    let files = match (&controller, d.task.learned()) {
        (Controller::Policy(_), Some(task)) => Some(StageFiles::new(
            &crate::pipeline::cache_dir(host.cache.clone())?,
            task,
        )),
        _ => None,
    };
    let mut all = specs(&args.launch(), &controller, files.as_ref());
    for spec in &mut all {
        dep.customise(&host, spec);
    }
    let (local, remote): (Vec<Spec>, Vec<Spec>) = all
        .into_iter()
        .partition(|s| dep.host_of.get(s.name) == Some(&host_name));
    if let (Some(files), true) = (&files, local.iter().any(|s| s.name == "policy")) {
        let mut needed = vec![&files.model];
        if d.task == Task::PegInHole {
            needed.push(&files.calibration);
        }
        for f in needed {
            if !f.is_file() {
                bail!(
                    "host `{host_name}` runs the policy but {} does not exist: run `lfd run {}` \
                     once on a machine with the simulator (it calibrates, records and trains \
                     into its cache) and copy the files here, or set `cache` of \
                     [hosts.{host_name}] in {}",
                    f.display(),
                    d.task.name(),
                    path.display()
                );
            }
        }
    }
    let supervising = dep.supervisor == host_name;
    let runtime = crate::runtime()?;
    runtime.block_on(async move {
        let who = format!("lfd run [{host_name}]");
        let router = match &host.router {
            Some(r) => Some(
                Router::open(
                    &RouterArgs {
                        listen: r.listen.get_ref().clone(),
                        connect: r.connect.clone(),
                        zenoh_config: r.config.as_ref().map(|c| dep.resolve(c.get_ref())),
                    },
                    &who,
                )
                .await?,
            ),
            None => None,
        };
        if let Some(n) = host.workers.as_ref().map(|w| *w.get_ref()) {
            let code = crate::eval::hosts::serve(&dep, &host_name, &host, n, &args).await;
            if let Some(router) = router {
                router.close().await;
            }
            return code;
        }
        if local.is_empty() && !supervising {
            let router = router.expect("a host with nothing to run is rejected by the checks");
            println!("{who}: this host runs the router only; stop it with Ctrl-C");
            router.serve(&who).await?;
            return Ok(ExitCode::SUCCESS);
        }
        let network = network(&dep, &host, &args.sup.bus, supervising, &remote)?;
        let connect = network.bus.connect.clone();
        let mut sup = Supervisor::open_with(&args.sup, &who, d.task == Task::Smoke, Some(network))
            .await
            .with_context(|| match host.zenoh.mode {
                ZenohMode::Client => format!(
                    "host `{host_name}` reaches the others through the router at {}: is \
                         it running (`lfd run --deploy {} --host ROUTER-HOST`, or `lfd \
                         router --listen ...`) and reachable from here?",
                    connect.join(", "),
                    path.display()
                ),
                ZenohMode::Peer => format!("host `{host_name}`'s zenoh session"),
            })?;
        let result = async {
            sup.check_bins(&local)?;
            let names: Vec<&str> = local.iter().map(|s| s.name).collect();
            sup.line(&format!(
                "{who}: {} of {}: this host runs {}{}",
                d.name.as_deref().unwrap_or("the deployment"),
                path.display(),
                if names.is_empty() {
                    "no service".to_owned()
                } else {
                    names.join(", ")
                },
                if supervising {
                    " and supervises the episodes"
                } else {
                    ""
                }
            ));
            if supervising {
                crate::run::supervise(&mut sup, &args, &controller, &local).await
            } else {
                for spec in &local {
                    let smoke_sim = d.task == Task::Smoke && spec.name == "sim";
                    sup.start(spec, smoke_sim, !smoke_sim).await?;
                }
                sup.line(&format!(
                    "{who}: {} running; the supervising host `{}` runs the episodes; stop \
                     this part with Ctrl-C",
                    names.join(", "),
                    dep.supervisor
                ));
                // This host restarts its own services; the supervising host sees them out of
                // sight for less than its grace.
                sup.max_restarts = args.restarts;
                match sup.pump_until(None, "Ctrl-C", |_| false).await {
                    Err(Stop::Interrupted(sig)) => {
                        sup.line(&format!("{who}: {sig}: stopping this host's services"));
                        Ok(())
                    }
                    other => other,
                }
            }
        }
        .await;
        let code = sup.finish(result).await;
        if let Some(router) = router {
            router.close().await;
        }
        Ok(code)
    })
}
