//! `lfd eval peg-in-hole`: the paper's Table I (Pignat & Calinon, RA-L 2019, Sec. V-B)
//! through the services.
//!
//! The learned pipeline's stages come from the cache as for `lfd run` (calibrate, record and
//! train when missing). Then lfd-vision, lfd-policy and lfd-sim (lockstep) run once, and every
//! combination of `--policies` runs the same trials: trial `i` (from 0) starts from the
//! evaluation start posture of seed `S + i`, and every `K`-th trial (`--moving-every K`: trials
//! K, 2K, ... counted from 1) moves the receptacle: as soon as the reset is acknowledged a
//! `move_receptacle` request sends the carrier 3-6 cm from its start in a direction drawn from
//! the trial's seed (it moves at up to 0.2 m/s, so during the approach). The combination is
//! switched between blocks with the policy server's `set_combination` query.
//!
//! Outcome classes (the simulator's, Table I): `success_clean` (inserted without touching the
//! receptacle), `success_touch` (inserted after a touch, before insertion, that displaced or
//! tilted nothing beyond the criteria), `failure` (receptacle displaced or tilted, stuck, or
//! the time limit).
//!
//! Writes `DIR/results.json` (`{"<combo>": {"trials", "success_clean", "success_touch",
//! "failure"}}`), `DIR/trials.json` (every trial: seed, moving, outcome, reason),
//! `DIR/report.md` (the table with Wilson 95 % intervals and the paper's row beside each) and
//! one PNG per combination of the pixel-space trajectories in both cameras
//! (`DIR/pixels_<combo>.png`).

use crate::pipeline;
use crate::run::{
    self, Fifo, RunArgs, Stop, SuperviseArgs, Supervisor, Task as RunTask, outcome_name,
};
use anyhow::{Context, Result, anyhow, bail};
use lfd_msg::policy::{PolicyAction, PolicyRequest};
use lfd_msg::sim::{EpisodeAction, EpisodeRequest, OutcomeClass};
use lfd_msg::vision::PixelState;
use lfd_msg::{ClockKind, Header, topics};
use lfd_tasks::Combination;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The experiments `lfd eval` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Experiment {
    /// Vision-based peg-in-hole, the paper's Table I.
    PegInHole,
}

/// Arguments of `lfd eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The experiment.
    #[arg(value_enum)]
    pub experiment: Experiment,
    /// Trials per combination.
    #[arg(long, default_value_t = 30)]
    pub trials: u64,
    /// Seed of the first trial's start posture (trial i uses seed S + i, for every
    /// combination).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The combinations, comma-separated.
    #[arg(
        long,
        value_name = "COMBOS",
        value_delimiter = ',',
        default_value = "im,im+oc,im+cs,im+cs+oc,oc"
    )]
    pub policies: Vec<String>,
    /// Every K-th trial moves the receptacle during the episode (0: never).
    #[arg(long, value_name = "K", default_value_t = 2)]
    pub moving_every: u64,
    /// The output directory (created).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Calibrate, record and train again even when the cache has the files.
    #[arg(long)]
    pub retrain: bool,
    /// The stage files' directory (as `lfd run`).
    #[arg(long, value_name = "DIR")]
    pub cache: Option<PathBuf>,
    /// How long each episode may take (seconds of wall time; 0: no limit).
    #[arg(long, default_value_t = 600)]
    pub episode_timeout_secs: u64,
    #[command(flatten)]
    pub sup: SuperviseArgs,
}

/// The paper's Table I (real Panda, 10 trials each): no touch, touch, failure.
pub const PAPER_TABLE_I: [(&str, [f64; 3]); 5] = [
    ("im", [0.3, 0.1, 0.6]),
    ("im+oc", [0.4, 0.4, 0.2]),
    ("im+cs", [0.7, 0.1, 0.2]),
    ("im+cs+oc", [0.8, 0.1, 0.1]),
    ("oc", [0.0, 0.1, 0.9]),
];

/// One combination's counts (the `results.json` entry).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Counts {
    /// Trials run.
    pub trials: u64,
    /// Inserted without touching the receptacle.
    pub success_clean: u64,
    /// Inserted after a touch that displaced nothing.
    pub success_touch: u64,
    /// Everything else.
    pub failure: u64,
}

impl Counts {
    fn add(&mut self, outcome: Option<OutcomeClass>) {
        self.trials += 1;
        match outcome {
            Some(OutcomeClass::Success) => self.success_clean += 1,
            Some(OutcomeClass::SuccessTouch) => self.success_touch += 1,
            _ => self.failure += 1,
        }
    }
}

/// One trial (a `trials.json` entry).
#[derive(Debug, Clone, Serialize)]
pub struct Trial {
    /// The combination.
    pub combination: String,
    /// Trial index from 0.
    pub trial: u64,
    /// Start posture seed.
    pub seed: u64,
    /// The carrier target when the receptacle moved (world x, y, metres).
    pub moved_to_metres: Option<[f64; 2]>,
    /// The tick at which the move was applied.
    pub moved_at_tick: Option<u64>,
    /// The simulator's outcome (`Success`, `SuccessTouch`, `Failure`, `Timeout`, ...).
    pub outcome: String,
    /// The simulator's reason.
    pub reason: String,
    /// Ticks of the episode.
    pub ticks: u64,
    /// Simulated duration (seconds).
    pub time_secs: f64,
    /// The pixel states `[du1, dv1, du2, dv2]` of the episode (tracker values), in order.
    #[serde(skip)]
    pub pixels: Vec<[f64; 4]>,
}

/// The 95 % Wilson score interval of `k` successes in `n` trials.
pub fn wilson(k: u64, n: u64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let (k, n) = (k as f64, n as f64);
    let p = k / n;
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// A deterministic 64-bit mix of `x` (splitmix64), for the trial's receptacle motion.
fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// The carrier's start (world x, y; metres): robot_sim's `CARRIER_START_METRES`, as in the
/// contract's `move_receptacle`.
const CARRIER_START_METRES: [f64; 2] = [0.5, 0.0];

/// Where the receptacle of the trial with `seed` moves: 3-6 cm from the carrier's start in a
/// direction drawn from the seed.
pub fn receptacle_target(seed: u64) -> [f64; 2] {
    let a = mix(seed ^ 0x7ec3_a11e) as f64 / u64::MAX as f64;
    let b = mix(seed ^ 0x005e_ed0f_d157) as f64 / u64::MAX as f64;
    let angle = a * std::f64::consts::TAU;
    let dist = 0.03 + 0.03 * b;
    [
        CARRIER_START_METRES[0] + dist * angle.cos(),
        CARRIER_START_METRES[1] + dist * angle.sin(),
    ]
}

/// Checks and parses the combinations (peg-in-hole experts only, no repeats).
pub fn parse_policies(policies: &[String]) -> Result<Vec<Combination>> {
    if policies.is_empty() {
        bail!("--policies is empty: give e.g. im,im+cs+oc");
    }
    let mut out: Vec<Combination> = Vec::new();
    for p in policies {
        let c: Combination = p
            .trim()
            .parse()
            .map_err(|e| anyhow!("--policies: `{p}`: {e}"))?;
        c.check_for(lfd_tasks::Task::PegInHole)
            .map_err(|e| anyhow!("--policies: `{p}`: {e}"))?;
        if out.iter().any(|o| o.to_string() == c.to_string()) {
            bail!("--policies: `{p}` is given twice");
        }
        out.push(c);
    }
    Ok(out)
}

/// `lfd eval`.
pub fn run(args: EvalArgs) -> Result<std::process::ExitCode> {
    let combos = parse_policies(&args.policies)?;
    if args.trials == 0 {
        bail!("--trials 0: give at least one trial");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating the output directory {}", args.out.display()))?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(run_async(args, combos))
}

async fn run_async(args: EvalArgs, combos: Vec<Combination>) -> Result<std::process::ExitCode> {
    let cache = pipeline::cache_dir(args.cache.clone())?;
    let mut sup = Supervisor::open(&args.sup, "lfd eval", false).await?;
    let started = Instant::now();
    let result = async {
        let run_args = RunArgs {
            task: RunTask::PegInHole,
            policy: Some(combos[0].to_string()),
            retrain: args.retrain,
            cache: Some(cache.clone()),
            demos: None,
            recipe: None,
            seed: args.seed,
            episodes: args.trials,
            lockstep: true,
            realtime: false,
            frames: 0,
            episode_timeout_secs: args.episode_timeout_secs,
            sup: args.sup.clone(),
        };
        let files =
            pipeline::ensure_stages(&mut sup, lfd_tasks::Task::PegInHole, &cache, &run_args)
                .await?;
        let specs = [
            run::peg_vision_spec(),
            run::policy_spec(RunTask::PegInHole, &combos[0], &files),
            run::sim_spec("peg-in-hole", false),
        ];
        sup.check_bins(&specs)?;
        for spec in &specs {
            sup.start(spec, false, true).await?;
        }
        let pixels = sup.subscriber(topics::VISION_PIXEL_STATE, &[]).await?;
        sup.wait_edges(&run::required_edges(RunTask::PegInHole, "policy"))
            .await?;
        let trials_started = Instant::now();
        let trials = trials(&mut sup, &args, &combos, &pixels).await?;
        let wall = trials_started.elapsed();
        sup.line(&format!(
            "lfd eval: {} trials in {:.0} s ({:.0} s in all with the stages)",
            trials.len(),
            wall.as_secs_f64(),
            started.elapsed().as_secs_f64()
        ));
        let goal = lfd_tasks::TaskModel::load(&files.model)
            .ok()
            .and_then(|m| m.final_state)
            .map(|g| {
                let m = g.mean();
                [m[0], m[1], m[2], m[3]]
            });
        write_outputs(&args, &combos, &trials, wall, goal)
            .map_err(Stop::Error)
            .map(|written| {
                for w in written {
                    sup.line(&format!("lfd eval: wrote {}", w.display()));
                }
            })
    }
    .await;
    Ok(sup.finish(result).await)
}

/// Runs every trial of every combination.
async fn trials(
    sup: &mut Supervisor,
    args: &EvalArgs,
    combos: &[Combination],
    pixels: &Fifo,
) -> Result<Vec<Trial>, Stop> {
    let timeout =
        (args.episode_timeout_secs > 0).then(|| Duration::from_secs(args.episode_timeout_secs));
    let mut out = Vec::new();
    let total = combos.len() as u64 * args.trials;
    for combo in combos {
        let mut req = PolicyRequest {
            header: Header::new("lfd-eval", 0, lfd_msg::wall_clock_ns(), ClockKind::Wall),
            action: PolicyAction::SetCombination,
            combination: Some(combo.to_string()),
        };
        sup.policy_request(&req).await?;
        req.action = PolicyAction::Status;
        req.combination = None;
        let status = sup.policy_request(&req).await?;
        if status.combination != combo.to_string() {
            return Err(Stop::Error(anyhow!(
                "the policy server runs {} after set_combination {combo}",
                status.combination
            )));
        }
        let mut counts = Counts::default();
        for i in 0..args.trials {
            let seed = args.seed + i;
            let moving = args.moving_every > 0 && (i + 1).is_multiple_of(args.moving_every);
            let target = moving.then(|| receptacle_target(seed));
            let mv = target.map(|t| {
                let mut r = EpisodeRequest::new(
                    Header::new("lfd-eval", 0, lfd_msg::wall_clock_ns(), ClockKind::Wall),
                    EpisodeAction::MoveReceptacle,
                );
                r.target_xy_metres = Some(t);
                r
            });
            sup.episode_label = format!(
                "{combo} trial {}/{} (seed {seed}{}), {} of {total}",
                i + 1,
                args.trials,
                if moving { ", receptacle moving" } else { "" },
                out.len() + 1
            );
            // Every pixel state received while the episode runs, by stamp; those stamped
            // before its start (an earlier episode's, still in flight) are dropped below.
            let mut got: BTreeMap<u64, [f64; 4]> = BTreeMap::new();
            let take = |got: &mut BTreeMap<u64, [f64; 4]>| {
                while let Ok(Some(s)) = pixels.try_recv() {
                    if let Ok(p) = lfd_msg::decode::<PixelState>(&s.payload().to_bytes())
                        && let Some(x) = p.x_px
                    {
                        got.insert(p.header.stamp_ns, x);
                    }
                }
            };
            let run = sup
                .episode(seed, timeout, mv.as_ref(), || take(&mut got))
                .await?;
            take(&mut got);
            let start_ns = run.reset.status.header.stamp_ns;
            let xs: Vec<[f64; 4]> = got.range(start_ns..).map(|(_, x)| *x).collect();
            let (end, moved) = (run.end, run.after_reset);
            counts.add(end.outcome);
            sup.line(&format!(
                "lfd eval: {combo} trial {}/{} (seed {seed}{}): {} — {}",
                i + 1,
                args.trials,
                if moving { ", receptacle moving" } else { "" },
                outcome_name(end.outcome),
                end.reason
            ));
            out.push(Trial {
                combination: combo.to_string(),
                trial: i,
                seed,
                moved_to_metres: target,
                moved_at_tick: moved.map(|m| m.status.ticks),
                outcome: outcome_name(end.outcome).to_owned(),
                reason: end.reason.clone(),
                ticks: end.ticks,
                time_secs: end.time_secs,
                pixels: xs,
            });
        }
        sup.line(&format!(
            "lfd eval: {combo}: {} clean, {} touch, {} failure of {}",
            counts.success_clean, counts.success_touch, counts.failure, counts.trials
        ));
    }
    Ok(out)
}

/// Counts per combination, in `combos` order.
pub fn counts(combos: &[Combination], trials: &[Trial]) -> Vec<(String, Counts)> {
    combos
        .iter()
        .map(|c| {
            let name = c.to_string();
            let mut k = Counts::default();
            for t in trials.iter().filter(|t| t.combination == name) {
                k.add(match t.outcome.as_str() {
                    "Success" => Some(OutcomeClass::Success),
                    "SuccessTouch" => Some(OutcomeClass::SuccessTouch),
                    _ => Some(OutcomeClass::Failure),
                });
            }
            (name, k)
        })
        .collect()
}

fn write_outputs(
    args: &EvalArgs,
    combos: &[Combination],
    trials: &[Trial],
    wall: Duration,
    goal: Option<[f64; 4]>,
) -> Result<Vec<PathBuf>> {
    let counts = counts(combos, trials);
    let mut written = Vec::new();
    let results: BTreeMap<&str, &Counts> = counts.iter().map(|(n, c)| (n.as_str(), c)).collect();
    let path = args.out.join("results.json");
    write_atomic(&path, &serde_json::to_vec_pretty(&results)?)?;
    written.push(path);
    let path = args.out.join("trials.json");
    write_atomic(&path, &serde_json::to_vec_pretty(trials)?)?;
    written.push(path);
    let mut pngs = Vec::new();
    for (name, _) in &counts {
        let file = format!("pixels_{}.png", name.replace('+', "_"));
        let path = args.out.join(&file);
        let of: Vec<&Trial> = trials.iter().filter(|t| &t.combination == name).collect();
        plot_pixels(&path, name, &of, goal)?;
        pngs.push((name.clone(), file));
        written.push(path);
    }
    let ticks: u64 = trials.iter().map(|t| t.ticks).sum();
    let path = args.out.join("report.md");
    write_atomic(&path, report(args, &counts, &pngs, wall, ticks).as_bytes())?;
    written.push(path);
    Ok(written)
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
}

fn fraction(k: u64, n: u64) -> String {
    let (lo, hi) = wilson(k, n);
    format!(
        "{:.2} [{:.2}, {:.2}]",
        if n == 0 { 0.0 } else { k as f64 / n as f64 },
        lo,
        hi
    )
}

/// The markdown report: the settings, the table shaped like Table I with Wilson 95 %
/// intervals and the paper's row beside each, and the PNGs.
pub fn report(
    args: &EvalArgs,
    counts: &[(String, Counts)],
    pngs: &[(String, String)],
    wall: Duration,
    ticks: u64,
) -> String {
    let mut s = String::new();
    s += "# Peg-in-hole: the paper's Table I through the services\n\n";
    s += &format!(
        "{} trials per combination from the start postures of seeds {}-{} (the same for every \
         combination); {}. Lockstep simulation (lfd-sim), tracking (lfd-vision) and the fused \
         policy (lfd-policy), each its own process. The trials took {:.0} s of wall time for \
         {} ticks ({:.0} ticks/s).\n\n",
        args.trials,
        args.seed,
        args.seed + args.trials - 1,
        match args.moving_every {
            0 => "the receptacle never moves".to_owned(),
            1 => "every trial moves the receptacle 3-6 cm during the approach".to_owned(),
            2 => "every second trial moves the receptacle 3-6 cm during the approach".to_owned(),
            k => format!("every {k}th trial moves the receptacle 3-6 cm during the approach"),
        },
        wall.as_secs_f64(),
        ticks,
        ticks as f64 / wall.as_secs_f64().max(1e-9),
    );
    s += "Fractions with 95 % Wilson intervals; the paper's values (real Panda, 10 trials \
          each) beside them.\n\n";
    s += "| combination | no touch | touch | failure | success (either) | paper: no touch / touch / failure |\n";
    s += "|---|---|---|---|---|---|\n";
    for (name, c) in counts {
        let paper = PAPER_TABLE_I
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| format!("{:.1} / {:.1} / {:.1}", v[0], v[1], v[2]))
            .unwrap_or_else(|| "-".into());
        s += &format!(
            "| {name} | {} | {} | {} | {} | {paper} |\n",
            fraction(c.success_clean, c.trials),
            fraction(c.success_touch, c.trials),
            fraction(c.failure, c.trials),
            fraction(c.success_clean + c.success_touch, c.trials),
        );
    }
    s += "\nPer-trial outcomes and reasons: `trials.json`; counts: `results.json`.\n\n";
    s += "## Trajectories in pixel space\n\n";
    for (name, file) in pngs {
        s += &format!("### {name}\n\n![{name}]({file})\n\n");
    }
    s
}

/// One PNG: the trials' pixel-state trajectories in camera 1 (`du1, dv1`) and camera 2
/// (`du2, dv2`), coloured by outcome, each from a dot; a cross at the demonstrations' mean
/// final state (`goal`, the optimal-control expert's target).
fn plot_pixels(
    path: &Path,
    combination: &str,
    trials: &[&Trial],
    goal: Option<[f64; 4]>,
) -> Result<()> {
    use plotters::prelude::*;
    lfd_didactic::plot::register_font(Path::new(lfd_didactic::plot::DEFAULT_FONT))
        .map_err(|e| anyhow!("{e}"))?;
    let root = BitMapBackend::new(path, (1400, 700)).into_drawing_area();
    root.fill(&WHITE)
        .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
    let (title, body) = root.split_vertically(60);
    let (clean, touch, fail) = trials
        .iter()
        .fold((0, 0, 0), |a, t| match t.outcome.as_str() {
            "Success" => (a.0 + 1, a.1, a.2),
            "SuccessTouch" => (a.0, a.1 + 1, a.2),
            _ => (a.0, a.1, a.2 + 1),
        });
    title
        .draw_text(
            &format!(
                "peg-in-hole, {combination}: pixel state per camera ({} trials: {clean} clean \
                 (green), {touch} touch (orange), {fail} failure (red)); x: the demonstrations' mean \
                 final state",
                trials.len()
            ),
            &("sans-serif", 22).into_font().color(&BLACK),
            (20, 20),
        )
        .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
    let panels = body.split_evenly((1, 2));
    for (cam, panel) in panels.iter().enumerate() {
        let mut pts: Vec<(f64, f64)> = trials
            .iter()
            .flat_map(|t| t.pixels.iter().map(|x| (x[2 * cam], x[2 * cam + 1])))
            .collect();
        if let Some(g) = goal {
            pts.push((g[2 * cam], g[2 * cam + 1]));
        }
        let span = |f: fn(&(f64, f64)) -> f64| {
            let (lo, hi) = pts
                .iter()
                .map(f)
                .fold((0.0f64, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
            let pad = ((hi - lo) * 0.05).max(1.0);
            (lo - pad)..(hi + pad)
        };
        let mut chart = ChartBuilder::on(panel)
            .margin(20)
            .caption(
                format!("camera {}", cam + 1),
                ("sans-serif", 20).into_font(),
            )
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(span(|p| p.0), span(|p| p.1))
            .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
        chart
            .configure_mesh()
            .x_desc(format!("du{} (px, peg - hole)", cam + 1))
            .y_desc(format!("dv{} (px)", cam + 1))
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
        for t in trials {
            let colour = match t.outcome.as_str() {
                "Success" => RGBColor(44, 160, 44),
                "SuccessTouch" => RGBColor(230, 150, 20),
                _ => RGBColor(214, 39, 40),
            };
            let line: Vec<(f64, f64)> = t
                .pixels
                .iter()
                .map(|x| (x[2 * cam], x[2 * cam + 1]))
                .collect();
            chart
                .draw_series(LineSeries::new(
                    line.iter().copied(),
                    colour.stroke_width(2),
                ))
                .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
            if let Some(first) = line.first() {
                chart
                    .draw_series(std::iter::once(Circle::new(*first, 4, colour.filled())))
                    .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
            }
        }
        if let Some(g) = goal {
            chart
                .draw_series(std::iter::once(Cross::new(
                    (g[2 * cam], g[2 * cam + 1]),
                    8,
                    BLACK.stroke_width(2),
                )))
                .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
        }
    }
    root.present()
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_reference_values() {
        // Reference: Wilson (1927) score interval, z = 1.96 (e.g. statsmodels
        // proportion_confint(method="wilson")).
        let (lo, hi) = wilson(8, 10);
        assert!(
            (lo - 0.4902).abs() < 1e-3 && (hi - 0.9433).abs() < 1e-3,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson(0, 10);
        assert!(lo.abs() < 1e-12 && (hi - 0.2775).abs() < 1e-3, "{lo} {hi}");
        let (lo, hi) = wilson(30, 30);
        assert!(
            (lo - 0.8865).abs() < 1e-3 && (hi - 1.0).abs() < 1e-12,
            "{lo} {hi}"
        );
        assert_eq!(wilson(0, 0), (0.0, 1.0));
    }

    #[test]
    fn receptacle_targets_are_3_to_6_cm_away_and_seeded() {
        for seed in 0..200 {
            let t = receptacle_target(seed);
            let d = ((t[0] - CARRIER_START_METRES[0]).powi(2)
                + (t[1] - CARRIER_START_METRES[1]).powi(2))
            .sqrt();
            assert!(
                (0.03 - 1e-12..=0.06 + 1e-12).contains(&d),
                "seed {seed}: {d}"
            );
            assert_eq!(t, receptacle_target(seed));
        }
        assert_ne!(receptacle_target(1), receptacle_target(2));
    }

    #[test]
    fn policies_are_checked_for_the_task() {
        let ok = parse_policies(&["im".into(), "im+cs+oc".into()]).unwrap();
        assert_eq!(ok.len(), 2);
        let e = parse_policies(&["im+gmr".into()]).unwrap_err().to_string();
        assert!(e.contains("im+gmr"), "{e}");
        let e = parse_policies(&["im".into(), "im".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("twice"), "{e}");
    }
}
