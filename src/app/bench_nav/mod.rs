//! `dpoom bench nav`: the crowd-navigation experiment (the paper's Table III) in our simulator.
//!
//! Each policy sees the world only through the depth camera. Decisions run at the rate their
//! compute allows: the measured compute time of each decision times the platform factor delays
//! its command in simulated time (see [`crate::app::episode`]). Outcomes per episode: success
//! (within 0.5 m of the goal before 120 s, no collision), collision (the footprint touches a
//! wall, an obstacle or a person, or a wheel meets a hazard it cannot cross), timeout.
//!
//! Policies: `rb` (MORP-RB, [`crate::app::autonomy`]) and `orca` (ORCA on depth obstacle
//! detection, [`crate::app::baselines`]). The `crowdnav-circle` and `crowdnav-square` suites
//! run in CrowdNav's own 2-D environment instead of the DPoom simulator ([`crowdnav`]), with
//! CrowdNav's outcome rules, `--holonomic` and `--perception perfect|depth`.

pub mod crowdnav;
pub mod mt19937;
pub mod suites;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use serde::Serialize;

use crate::app::autonomy::Autonomy;
use crate::app::baselines::DetectionRobot;
use crate::app::episode::{run_episode, EpisodeParams, EpisodeResult, Outcome};
use crate::app::telemetry::{Command, LocalPolicyKind};
use crate::app::train::expert::ExpertView;
use crate::config::Config;
use crate::hw::sim::simulator::Simulator;
use crate::nav::policy::il::{IlNet, MorpIl};
use crate::nav::policy::value::net::{Kind as ValueKind, ValueNet};
use crate::nav::policy::value::ValuePolicy;

use suites::{build_suite, Episode};

#[derive(Debug, Clone, Args)]
pub struct NavBenchArgs {
    /// The local policy: rb (MORP-RB), il (MORP-IL, native model), il-original (the original
    /// network, on the original Gazebo camera and MORP's compatibility mode), orca (ORCA on depth
    /// obstacle detection), cadrl or sarl (CrowdNav's value networks on the same detection;
    /// models from `dpoom train-rl`) or expert (the privileged expert that teaches MORP-IL: it
    /// sees the simulator's truth, an upper bound).
    #[arg(long, default_value = "rb")]
    pub policy: String,
    /// The MORP-IL model (safetensors, or the original `.pth`; default for `il`: `il.model`
    /// of the configuration) or the CADRL/SARL model (default `models/<policy>-crowdnav.safetensors`).
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
    /// paper-dynamic, paper-static, original, floor-hazards, crossing, crowdnav-circle or
    /// crowdnav-square.
    #[arg(long, default_value = "paper-dynamic")]
    pub suite: String,
    /// Run only the first N episodes of the suite.
    #[arg(long)]
    pub episodes: Option<usize>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Run the suite with each of these seeds and pool the episodes: a range `1-16` or a list
    /// `1,2,5` (overrides `--seed`). The DPoom suites draw ten scenarios a seed, so one seed's
    /// rate moves in steps of a tenth (in the CrowdNav suites the seed changes only the depth
    /// noise). The report gives each seed's rates too; episode names get an `s<seed>-` prefix.
    #[arg(long, value_name = "SEEDS")]
    pub seeds: Option<SeedList>,
    /// Compute-time multiplier standing for the target computer (0 = instantaneous decisions).
    #[arg(long, default_value_t = EpisodeParams::default().platform_factor)]
    pub platform_factor: f64,
    /// Render whole depth frames although the policy reads only MORP's lane samples (slower;
    /// adds the stereo shadow and edge dropout of the noise model).
    #[arg(long)]
    pub full_frames: bool,
    /// Folder for per-episode trajectory CSVs and the suite's SVG picture.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// The shared data folder (for the `original` suite).
    #[arg(long, default_value = "../shared/data")]
    pub data: PathBuf,
    #[arg(long)]
    pub json: bool,
    /// CrowdNav suites only: a holonomic robot (the action is a velocity) instead of a unicycle.
    #[arg(long)]
    pub holonomic: bool,
    /// CrowdNav suites only: `depth` (rendered frames through the obstacle pipeline, camera
    /// field of view) or `perfect` (every human's true state, 360 degrees).
    #[arg(long, default_value = "depth")]
    pub perception: String,
    /// Table III: every policy on every suite it can run (`--policy` and `--suite` ignored;
    /// the CrowdNav suites with CrowdNav's holonomic robot and perfect perception), as one
    /// markdown table or a JSON array; `--out` gets each run's files in `POLICY-SUITE/`.
    #[arg(long)]
    pub all: bool,
    /// With `--policy expert`: what the expert plans on, `truth` or `observed` (only the
    /// obstacles and people its camera has had in view in the last 5 s; `dpoom train
    /// --expert-view`).
    #[arg(long, value_enum, default_value_t = ExpertView::Truth)]
    pub expert_view: ExpertView,
}

/// The policies of Table III, in table order.
pub const TABLE_POLICIES: [&str; 5] = ["rb", "il", "orca", "cadrl", "sarl"];
/// The policies CrowdNav's environment runs.
pub const CROWDNAV_POLICIES: [&str; 3] = ["orca", "cadrl", "sarl"];

/// One cell of Table III: a report, or why the combination could not run.
#[derive(Debug, Clone, Serialize)]
pub struct TableEntry {
    pub policy: String,
    pub suite: String,
    pub report: Option<NavBenchReport>,
    pub error: Option<String>,
}

/// Runs each of `policies` on each of `suites` it can run; a policy whose model cannot be
/// loaded gets an error entry instead of stopping the table. `dpoom bench nav --all` passes
/// [`TABLE_POLICIES`] and every suite.
pub fn run_all(
    cfg: &Config,
    args: &NavBenchArgs,
    policies: &[&str],
    suites: &[&str],
) -> anyhow::Result<Vec<TableEntry>> {
    let mut out = Vec::new();
    for suite in suites {
        let is_crowdnav = crowdnav::Layout::from_suite(suite).is_some();
        for &policy in policies {
            if is_crowdnav && !CROWDNAV_POLICIES.contains(&policy) {
                continue;
            }
            let one = NavBenchArgs {
                policy: policy.into(),
                suite: (*suite).into(),
                model: None,
                all: false,
                holonomic: is_crowdnav,
                perception: if is_crowdnav { "perfect" } else { "depth" }.into(),
                out: args.out.as_ref().map(|d| d.join(format!("{policy}-{suite}"))),
                ..args.clone()
            };
            eprintln!("bench nav --all: {policy} on {suite}");
            let entry = match run_suite(cfg, &one) {
                Ok((report, results)) => {
                    if let Some(dir) = &one.out {
                        write_outputs(dir, &report, &results)?;
                    }
                    TableEntry {
                        policy: policy.into(),
                        suite: (*suite).into(),
                        report: Some(report),
                        error: None,
                    }
                }
                Err(e) => TableEntry {
                    policy: policy.into(),
                    suite: (*suite).into(),
                    report: None,
                    error: Some(format!("{e:#}")),
                },
            };
            out.push(entry);
        }
    }
    Ok(out)
}

/// One suite's summary as a markdown table row (the columns of [`markdown_table`]).
fn summary_row(r: &NavBenchReport) -> String {
    format!(
        "| {} | {} | {} | {:.2} | {:.2} | {:.2} | {} | {:.1} | {:.0} |\n",
        r.policy,
        r.suite,
        r.episodes,
        r.success_rate,
        r.collision_rate,
        r.timeout_rate,
        r.mean_time_s.map(|t| format!("{t:.1}")).unwrap_or_else(|| "-".into()),
        r.decision_hz,
        r.median_compute_us
    )
}

/// Table III as markdown: one row per policy and suite.
pub fn table_markdown(entries: &[TableEntry]) -> String {
    let mut s = String::from(
        "| policy | suite | episodes | success | collision | timeout | mean time (s) | decision Hz | median compute (us) |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    for e in entries {
        match &e.report {
            Some(r) => s.push_str(&summary_row(r)),
            None => {
                let why = e.error.as_deref().unwrap_or("").replace('|', "/");
                let _ = writeln!(s, "| {} | {} | not run: {why} | | | | | | |", e.policy, e.suite);
            }
        }
    }
    s
}

#[derive(Debug, Clone, Serialize)]
pub struct EpisodeRow {
    pub name: String,
    pub outcome: Outcome,
    pub contact: Option<String>,
    pub time_s: f64,
    pub path_length_m: f64,
    pub min_people_distance_m: f64,
    pub decision_hz: f64,
    pub median_compute_us: f64,
}

/// The seeds of `--seeds`: `A-B` (inclusive) or `A,B,C`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SeedList(pub Vec<u64>);

impl std::str::FromStr for SeedList {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let number = |t: &str| {
            t.trim()
                .parse::<u64>()
                .map_err(|_| format!("`{t}` in `{s}` is not a seed (a whole number)"))
        };
        let seeds: Vec<u64> = match s.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (number(a)?, number(b)?);
                if a > b {
                    return Err(format!("the range `{s}` is empty (write the smaller seed first)"));
                }
                if b - a >= 10_000 {
                    return Err(format!("the range `{s}` holds more than 10000 seeds"));
                }
                (a..=b).collect()
            }
            None => s.split(',').map(number).collect::<Result<_, _>>()?,
        };
        let mut unique = seeds.clone();
        unique.sort_unstable();
        unique.dedup();
        if unique.len() != seeds.len() {
            return Err(format!("`{s}` names a seed twice"));
        }
        Ok(Self(seeds))
    }
}

/// One seed's share of a pooled run.
#[derive(Debug, Clone, Serialize)]
pub struct SeedOutcome {
    pub seed: u64,
    pub episodes: usize,
    pub success_rate: f64,
    pub collision_rate: f64,
    pub timeout_rate: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct NavBenchReport {
    pub policy: String,
    pub suite: String,
    /// The first seed (`--seed`, or the first of `--seeds`).
    pub seed: u64,
    /// Every seed run, with its rates (one entry without `--seeds`).
    pub per_seed: Vec<SeedOutcome>,
    pub platform_factor: f64,
    pub episodes: usize,
    pub success_rate: f64,
    pub collision_rate: f64,
    pub timeout_rate: f64,
    /// Mean time to goal over the successes, seconds.
    pub mean_time_s: Option<f64>,
    pub mean_path_length_m: Option<f64>,
    pub min_people_distance_m: f64,
    pub decision_hz: f64,
    pub median_compute_us: f64,
    pub rows: Vec<EpisodeRow>,
}

/// The model a MORP-IL policy drives with, loaded once per suite.
#[derive(Debug, Clone)]
pub enum PolicyModel {
    None,
    Il(Box<IlNet>),
    Value(Box<ValueNet>),
}

/// Where the shipped CADRL and SARL models are (`--model` overrides).
pub fn default_value_model(kind: ValueKind) -> PathBuf {
    PathBuf::from(format!("models/{}-crowdnav.safetensors", kind.name()))
}

/// Loads the model `policy` needs (`.pth` files are imported on the fly).
/// `il` without `--model` takes the configuration's `il.model`, as the console and `run` do.
pub fn load_policy_model(cfg: &Config, policy: &str, model: Option<&Path>) -> anyhow::Result<PolicyModel> {
    let path = match (policy, model) {
        ("rb" | "expert" | "orca", _) => return Ok(PolicyModel::None),
        ("il", m) => m.map(Path::to_path_buf).unwrap_or_else(|| cfg.il.model.clone()),
        (name @ ("cadrl" | "sarl"), m) => {
            let kind = ValueKind::parse(name)?;
            let path = m.map(Path::to_path_buf).unwrap_or_else(|| default_value_model(kind));
            let net = crate::app::train::rl::load_value_model(&path)?;
            if net.meta().kind != kind {
                anyhow::bail!(
                    "{} holds a {} network, not {name}",
                    path.display(),
                    net.meta().kind.name()
                );
            }
            return Ok(PolicyModel::Value(Box::new(net)));
        }
        ("il-original", Some(m)) => m.to_path_buf(),
        ("il-original", None) => PathBuf::from("../shared/data/dpoom/models/history4.pth"),
        (other, _) => anyhow::bail!("unknown policy `{other}` (known: {})", POLICIES.join(", ")),
    };
    let net = if path.extension().is_some_and(|e| e == "pth") {
        crate::app::cmd_policy::import_pth(&path)?
    } else {
        crate::app::train::load_model(&path)?
    };
    Ok(PolicyModel::Il(Box::new(net)))
}

/// The policies `--policy` knows.
pub const POLICIES: [&str; 7] = ["rb", "il", "il-original", "orca", "cadrl", "sarl", "expert"];

/// Runs one episode with the named policy (the expert on the truth).
pub fn run_one(
    cfg: &Config,
    policy: &str,
    model: &PolicyModel,
    ep: &Episode,
    params: &EpisodeParams,
) -> anyhow::Result<EpisodeResult> {
    run_one_with_view(cfg, policy, model, ep, params, ExpertView::Truth)
}

/// Runs one episode with the named policy; `view` is what `expert` plans on.
pub fn run_one_with_view(
    cfg: &Config,
    policy: &str,
    model: &PolicyModel,
    ep: &Episode,
    params: &EpisodeParams,
    view: ExpertView,
) -> anyhow::Result<EpisodeResult> {
    let mut cfg = cfg.clone();
    cfg.sim.seed = ep.seed;
    match (policy, model) {
        ("rb", _) => {
            let mut sim = Simulator::new(&cfg, ep.scenario.clone()).context("building the simulator")?;
            let mut stack = Autonomy::new(&cfg)?;
            Ok(run_episode(&mut sim, &mut stack, Some(ep.goal), params))
        }
        ("il", PolicyModel::Il(net)) => {
            let mut sim = Simulator::new(&cfg, ep.scenario.clone()).context("building the simulator")?;
            let mut stack = Autonomy::new(&cfg)?;
            stack.set_il_policy(Box::new(MorpIl::new(
                (**net).clone(),
                cfg.robot.clone(),
                cfg.morp.lanes,
            )?));
            if let Some(refused) = stack.handle(&Command::SetLocalPolicy(LocalPolicyKind::Il), 0.0) {
                anyhow::bail!("{refused}");
            }
            Ok(run_episode(&mut sim, &mut stack, Some(ep.goal), params))
        }
        ("expert", _) => {
            let record = crate::nav::policy::il::LayoutSpec::native(1, cfg.morp.lanes);
            let labels = crate::app::train::dagger::Labels {
                view,
                ..Default::default()
            };
            Ok(crate::app::train::dagger::rollout(&cfg, ep, None, 1.0, params, &record, &labels)?.result)
        }
        ("il-original", PolicyModel::Il(net)) => {
            let cfg = crate::app::il_original::with_gazebo_camera(&cfg);
            let mut sim = Simulator::new(&cfg, ep.scenario.clone()).context("building the simulator")?;
            let mut ctl = crate::app::il_original::OriginalIl::new((**net).clone(), cfg.robot.clone())?;
            Ok(run_episode(&mut sim, &mut ctl, Some(ep.goal), params))
        }
        ("orca", _) => {
            let mut sim = Simulator::new(&cfg, ep.scenario.clone()).context("building the simulator")?;
            let mut orca = DetectionRobot::orca(&cfg.robot, &cfg.orca_robot, &cfg.obstacles)?;
            Ok(run_episode(&mut sim, &mut orca, Some(ep.goal), params))
        }
        ("cadrl" | "sarl", PolicyModel::Value(net)) => {
            let mut sim = Simulator::new(&cfg, ep.scenario.clone()).context("building the simulator")?;
            let policy = ValuePolicy::new((**net).clone(), net.meta().v_pref_mps);
            let mut robot = DetectionRobot::value(&cfg.robot, &cfg.orca_robot, &cfg.obstacles, policy)?;
            Ok(run_episode(&mut sim, &mut robot, Some(ep.goal), params))
        }
        (other, _) => anyhow::bail!("policy `{other}` has no model loaded (known: {})", POLICIES.join(", ")),
    }
}

/// Runs a whole suite and aggregates it.
pub fn run_suite(cfg: &Config, args: &NavBenchArgs) -> anyhow::Result<(NavBenchReport, Vec<(Episode, EpisodeResult)>)> {
    if !(args.platform_factor.is_finite() && args.platform_factor >= 0.0) {
        anyhow::bail!(
            "--platform-factor {} must be a non-negative number",
            args.platform_factor
        );
    }
    let perception = crowdnav::Perception::parse(&args.perception)?;
    if crowdnav::Layout::from_suite(&args.suite).is_none()
        && (args.holonomic || perception != crowdnav::Perception::Depth)
    {
        anyhow::bail!(
            "--holonomic and --perception perfect exist only in the CrowdNav suites ({}); `{}` runs the DPoom robot with its camera",
            crowdnav::CROWDNAV_SUITES.join(", "),
            args.suite
        );
    }
    // Loaded once for every seed.
    let model = load_policy_model(cfg, &args.policy, args.model.as_deref())?;
    let seeds = args.seeds.as_ref().map_or_else(|| vec![args.seed], |l| l.0.clone());
    let mut all = Vec::new();
    let mut per_seed = Vec::with_capacity(seeds.len());
    for &seed in &seeds {
        let mut results = run_suite_seed(cfg, args, &model, perception, seed)?;
        let one = aggregate(args, &results);
        per_seed.push(SeedOutcome {
            seed,
            episodes: one.episodes,
            success_rate: one.success_rate,
            collision_rate: one.collision_rate,
            timeout_rate: one.timeout_rate,
        });
        if seeds.len() > 1 {
            for (ep, _) in &mut results {
                ep.name = format!("s{seed}-{}", ep.name);
            }
        }
        all.extend(results);
    }
    let mut report = aggregate(args, &all);
    report.seed = seeds[0];
    report.per_seed = per_seed;
    Ok((report, all))
}

/// One seed of [`run_suite`].
fn run_suite_seed(
    cfg: &Config,
    args: &NavBenchArgs,
    model: &PolicyModel,
    perception: crowdnav::Perception,
    seed: u64,
) -> anyhow::Result<Vec<(Episode, EpisodeResult)>> {
    if crowdnav::Layout::from_suite(&args.suite).is_some() {
        let value_policy;
        let policy = match (args.policy.as_str(), model) {
            ("orca", _) => crowdnav::CrowdPolicy::Orca,
            (_, PolicyModel::Value(net)) => {
                value_policy = ValuePolicy::new((**net).clone(), crowdnav::CrowdNavParams::default().robot_v_pref_mps);
                crowdnav::CrowdPolicy::Value(&value_policy)
            }
            (other, _) => anyhow::bail!(
                "policy `{other}` does not run in the CrowdNav environment (known there: orca, cadrl, sarl)"
            ),
        };
        let results = crowdnav::run_suite(
            cfg,
            &args.suite,
            policy,
            args.episodes,
            args.holonomic,
            perception,
            seed,
        )?;
        return Ok(results);
    }
    let episodes = build_suite(&args.suite, seed, args.episodes, &args.data)?;
    let params = EpisodeParams {
        platform_factor: args.platform_factor,
        full_frames: args.full_frames,
        ..EpisodeParams::default()
    };
    let view = args.expert_view;
    let mut results = Vec::with_capacity(episodes.len());
    for ep in episodes {
        let r = run_one_with_view(cfg, &args.policy, model, &ep, &params, view)
            .with_context(|| format!("episode {}", ep.name))?;
        results.push((ep, r));
    }
    Ok(results)
}

fn aggregate(args: &NavBenchArgs, results: &[(Episode, EpisodeResult)]) -> NavBenchReport {
    let n = results.len().max(1) as f64;
    let count = |o: Outcome| results.iter().filter(|(_, r)| r.outcome == o).count() as f64;
    let successes: Vec<&EpisodeResult> = results
        .iter()
        .map(|(_, r)| r)
        .filter(|r| r.outcome == Outcome::Success)
        .collect();
    let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let total_decisions: u64 = results.iter().map(|(_, r)| r.decisions).sum();
    let total_s: f64 = results.iter().map(|(_, r)| r.sim_s).sum();
    let mut computes: Vec<f64> = results.iter().map(|(_, r)| r.median_compute_s).collect();
    computes.sort_by(|a, b| a.total_cmp(b));
    NavBenchReport {
        policy: args.policy.clone(),
        suite: args.suite.clone(),
        seed: args.seed,
        per_seed: Vec::new(),
        platform_factor: args.platform_factor,
        episodes: results.len(),
        success_rate: count(Outcome::Success) / n,
        collision_rate: count(Outcome::Collision) / n,
        timeout_rate: count(Outcome::Timeout) / n,
        mean_time_s: mean(successes.iter().map(|r| r.sim_s).collect()),
        mean_path_length_m: mean(successes.iter().map(|r| r.path_length_m).collect()),
        min_people_distance_m: results
            .iter()
            .map(|(_, r)| r.min_people_distance_m)
            .fold(f64::INFINITY, f64::min),
        decision_hz: if total_s > 0.0 {
            total_decisions as f64 / total_s
        } else {
            0.0
        },
        median_compute_us: computes.get(computes.len() / 2).copied().unwrap_or(0.0) * 1e6,
        rows: results
            .iter()
            .map(|(e, r)| EpisodeRow {
                name: e.name.clone(),
                outcome: r.outcome,
                contact: r.contact.map(|c| format!("{c:?}")),
                time_s: r.sim_s,
                path_length_m: r.path_length_m,
                min_people_distance_m: r.min_people_distance_m,
                decision_hz: r.decision_hz,
                median_compute_us: r.median_compute_s * 1e6,
            })
            .collect(),
    }
}

pub fn run(args: &NavBenchArgs, cfg: &Config) -> anyhow::Result<()> {
    if args.all {
        let suites: Vec<&str> = suites::SUITES
            .iter()
            .chain(&crowdnav::CROWDNAV_SUITES)
            .copied()
            .collect();
        let entries = run_all(cfg, args, &TABLE_POLICIES, &suites)?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&entries)?);
        } else {
            print!("{}", table_markdown(&entries));
        }
        return Ok(());
    }
    let (report, results) = run_suite(cfg, args)?;
    if let Some(dir) = &args.out {
        write_outputs(dir, &report, &results)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", markdown_table(&report));
    }
    Ok(())
}

/// The suite's summary as a markdown table.
pub fn markdown_table(r: &NavBenchReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| policy | suite | episodes | success | collision | timeout | mean time (s) | decision Hz | median compute (us) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
    s.push_str(&summary_row(r));
    if r.per_seed.len() > 1 {
        let _ = write!(s, "  success by seed:");
        for p in &r.per_seed {
            let _ = write!(s, " {}: {:.2}", p.seed, p.success_rate);
        }
        s.push('\n');
    }
    for row in &r.rows {
        if row.outcome != Outcome::Success {
            let _ = writeln!(
                s,
                "  {}: {:?} {} at {:.1} s",
                row.name,
                row.outcome,
                row.contact.clone().unwrap_or_default(),
                row.time_s
            );
        }
    }
    s
}

fn write_outputs(
    dir: &std::path::Path,
    report: &NavBenchReport,
    results: &[(Episode, EpisodeResult)],
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (ep, r) in results {
        let csv = crate::app::episode::trajectory_csv(&r.trajectory, ep.scenario.people.len());
        let path = dir.join(format!("{}-{}.csv", report.suite, ep.name));
        std::fs::write(&path, csv).with_context(|| format!("writing {}", path.display()))?;
    }
    let svg = trajectories_svg(report, results);
    let path = dir.join(format!("{}-{}.svg", report.suite, report.policy));
    std::fs::write(&path, svg).with_context(|| format!("writing {}", path.display()))?;
    let path = dir.join(format!("{}-{}.json", report.suite, report.policy));
    std::fs::write(&path, serde_json::to_string_pretty(report)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// A picture of every episode's trajectory over its world's obstacles (episodes overlaid when
/// they share a world), coloured by outcome.
pub fn trajectories_svg(report: &NavBenchReport, results: &[(Episode, EpisodeResult)]) -> String {
    let cols = 5usize;
    let cell = 240.0;
    let rows = results.len().div_ceil(cols).max(1);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{}" height="{}" font-family="sans-serif" font-size="11">"#,
        cols as f64 * cell,
        rows as f64 * cell + 24.0
    );
    let _ = writeln!(
        s,
        r#"<text x="4" y="16">{} on {}: success {:.2}, collision {:.2}, timeout {:.2}</text>"#,
        report.policy, report.suite, report.success_rate, report.collision_rate, report.timeout_rate
    );
    for (i, (ep, r)) in results.iter().enumerate() {
        let (ox, oy) = ((i % cols) as f64 * cell, (i / cols) as f64 * cell + 24.0);
        // World window: the bounding box of start, goal and trajectory, padded.
        let mut xs: Vec<f64> = r.trajectory.iter().map(|p| p.x_m).collect();
        let mut ys: Vec<f64> = r.trajectory.iter().map(|p| p.y_m).collect();
        xs.extend([ep.scenario.start.x_m, ep.goal.x_m]);
        ys.extend([ep.scenario.start.y_m, ep.goal.y_m]);
        let (x0, x1) = (
            xs.iter().cloned().fold(f64::INFINITY, f64::min) - 2.0,
            xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max) + 2.0,
        );
        let (y0, y1) = (
            ys.iter().cloned().fold(f64::INFINITY, f64::min) - 2.0,
            ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max) + 2.0,
        );
        let scale = (cell - 10.0) / (x1 - x0).max(y1 - y0);
        let tx = |x: f64| ox + 5.0 + (x - x0) * scale;
        let ty = |y: f64| oy + cell - 5.0 - (y - y0) * scale;
        let _ = writeln!(
            s,
            r##"<rect x="{ox}" y="{oy}" width="{cell}" height="{cell}" fill="#fafafa" stroke="#ccc"/>"##
        );
        for b in &ep.scenario.world.boxes {
            let _ = writeln!(
                s,
                r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="#888" transform="rotate({:.1} {:.1} {:.1})"/>"##,
                tx(b.center_x_m - b.size_x_m / 2.0),
                ty(b.center_y_m + b.size_y_m / 2.0),
                b.size_x_m * scale,
                b.size_y_m * scale,
                -b.yaw_rad.to_degrees(),
                tx(b.center_x_m),
                ty(b.center_y_m)
            );
        }
        for c in &ep.scenario.world.cylinders {
            let _ = writeln!(
                s,
                r##"<circle cx="{:.1}" cy="{:.1}" r="{:.1}" fill="#888"/>"##,
                tx(c.x_m),
                ty(c.y_m),
                c.radius_m * scale
            );
        }
        for h in &ep.scenario.world.hazards {
            let _ = writeln!(
                s,
                r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="#e9a" opacity="0.7"/>"##,
                tx(h.center_x_m - h.length_m / 2.0),
                ty(h.center_y_m + h.width_m / 2.0),
                h.length_m * scale,
                h.width_m * scale
            );
        }
        let colour = match r.outcome {
            Outcome::Success => "#2a7",
            Outcome::Collision => "#d33",
            Outcome::Timeout | Outcome::Finished => "#e90",
        };
        let pts: Vec<String> = r
            .trajectory
            .iter()
            .map(|p| format!("{:.1},{:.1}", tx(p.x_m), ty(p.y_m)))
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{colour}" stroke-width="1.5"/>"#,
            pts.join(" ")
        );
        let _ = writeln!(
            s,
            r##"<circle cx="{:.1}" cy="{:.1}" r="3" fill="#36c"/>"##,
            tx(ep.scenario.start.x_m),
            ty(ep.scenario.start.y_m)
        );
        let _ = writeln!(
            s,
            r##"<circle cx="{:.1}" cy="{:.1}" r="{:.1}" fill="none" stroke="#36c"/>"##,
            tx(ep.goal.x_m),
            ty(ep.goal.y_m),
            0.5 * scale
        );
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}">{} {:?}</text>"#,
            ox + 4.0,
            oy + 12.0,
            ep.name,
            r.outcome
        );
    }
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        bench: NavBenchArgs,
    }

    #[test]
    fn seed_lists_parse_as_ranges_or_lists_and_nonsense_is_named() {
        assert_eq!("1-4".parse::<SeedList>().unwrap().0, vec![1, 2, 3, 4]);
        assert_eq!("7".parse::<SeedList>().unwrap().0, vec![7]);
        assert_eq!("1, 2,5".parse::<SeedList>().unwrap().0, vec![1, 2, 5]);
        for (bad, says) in [
            ("4-1", "empty"),
            ("1,x", "`x`"),
            ("1,2,1", "twice"),
            ("", "not a seed"),
            ("0-99999", "more than"),
        ] {
            let e = bad.parse::<SeedList>().unwrap_err();
            assert!(e.contains(says) && e.contains(bad), "{bad}: {e}");
        }
        use clap::Parser;
        let a = Cli::try_parse_from(["b", "--seeds", "3-5"]).unwrap();
        assert_eq!(a.bench.seeds, Some(SeedList(vec![3, 4, 5])));
        assert!(Cli::try_parse_from(["b", "--seeds", "5-3"]).is_err());
    }

    /// `--seeds` pools whole single-seed runs: every episode is the one `--seed` runs, named
    /// by its seed, and the pooled rates are the episodes' over all seeds.
    #[test]
    fn several_seeds_pool_the_single_seed_runs() {
        use clap::Parser;
        let cfg = Config::default();
        let base = [
            "b",
            "--policy",
            "rb",
            "--suite",
            "paper-static",
            "--episodes",
            "2",
            "--platform-factor",
            "0",
        ];
        let pooled = Cli::try_parse_from(base.iter().copied().chain(["--seeds", "2,5"])).unwrap();
        let (report, results) = run_suite(&cfg, &pooled.bench).unwrap();
        assert_eq!(report.episodes, 4);
        assert_eq!(report.seed, 2);
        assert_eq!(report.per_seed.iter().map(|p| p.seed).collect::<Vec<_>>(), vec![2, 5]);
        let mut outcomes = Vec::new();
        for seed in ["2", "5"] {
            let one = Cli::try_parse_from(base.iter().copied().chain(["--seed", seed])).unwrap();
            let (r, res) = run_suite(&cfg, &one.bench).unwrap();
            assert_eq!(r.per_seed.len(), 1);
            let p = report.per_seed.iter().find(|p| p.seed.to_string() == seed).unwrap();
            assert_eq!((p.episodes, p.success_rate), (r.episodes, r.success_rate));
            for (ep, e) in res {
                outcomes.push((format!("s{seed}-{}", ep.name), e.outcome, e.sim_s));
            }
        }
        let got: Vec<_> = results
            .iter()
            .map(|(ep, e)| (ep.name.clone(), e.outcome, e.sim_s))
            .collect();
        assert_eq!(got, outcomes);
        let successes = outcomes.iter().filter(|o| o.1 == Outcome::Success).count();
        assert_eq!(report.success_rate, successes as f64 / 4.0);
        assert!(markdown_table(&report).contains("success by seed: 2:"));
    }

    #[test]
    fn the_expert_view_flag_parses_and_a_bad_one_is_refused() {
        crate::app::train::expert::check_the_expert_view_flag::<Cli>(&["b", "--policy", "expert"], |c| {
            c.bench.expert_view
        });
    }
}
