//! `dpoom train`: MORP-IL from demonstrations (behaviour cloning), then DAgger.
//!
//! - [`demos`]: the original CSVs and our native demonstration files.
//! - [`fit`]: behaviour cloning (Adam, MSE, validation split by file, early stopping, seed).
//! - [`expert`]: the privileged expert that labels states in the simulator.
//! - [`dagger`]: labelled rollouts (expert alone, or student + expert).
//!
//! A typical run, which is how `models/morp-il-native.safetensors` was made (session 11,
//! native-memory layout): `dpoom train --expert-episodes 60 --dagger --iterations 10
//! --episodes-per-iteration 30 --beta 0.2 --dagger-epochs 15 --patience 8 --batch 128
//! --rb-labels-near-m 100 --jobs 1 --out models/morp-il-native.safetensors` generates
//! demonstrations on training seeds of the paper suites (never the benchmark's seed), clones
//! them, then runs DAgger: each iteration rolls the current policy out (the teacher drives with
//! probability beta), labels every visited state (with `--rb-labels-near-m 100` MORP-RB labels
//! every state within 100 m of an obstacle, that is all of them, and drives the first stage),
//! aggregates and
//! retrains from the previous model. Loss curves go to `--curves DIR` as CSV and SVG.

pub mod dagger;
pub mod demos;
pub mod expert;
pub mod fit;
pub mod rl;

use std::fmt::Write as _;
use std::io::{IsTerminal, Write as _};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Args;

use crate::app::bench_nav::suites::{build_suite, Episode};
use crate::app::episode::{EpisodeParams, Outcome};
use crate::config::Config;
use crate::nav::policy::il::{IlNet, InputLayout, LayoutSpec, MemorySpec, ModelMeta};

use demos::{load_demos, parse_demo, Demo, Sample};
use expert::ExpertView;
use fit::{fit, EpochRow, FitParams, FitReport};

#[derive(Debug, Clone, Args)]
pub struct TrainArgs {
    /// Demonstration files or folders (original CSVs or dpoom native CSVs).
    #[arg(long, num_args = 1.., value_name = "PATH")]
    pub demos: Vec<PathBuf>,
    /// Generate this many expert demonstrations in the simulator first (native layout).
    #[arg(long, default_value_t = 0)]
    pub expert_episodes: usize,
    /// Suites the expert and DAgger episodes come from (comma-separated).
    #[arg(long, default_value = "paper-static,paper-dynamic")]
    pub suites: String,
    /// History length H.
    #[arg(long, default_value_t = 4)]
    pub history: usize,
    /// Input layout of a model trained on native demonstrations: `native-memory` (lanes with
    /// MORP-RB's obstacle memory folded in, plus side sectors; needs demonstrations recorded
    /// with the memory, as `--expert-episodes` and DAgger make them) or `native` (lanes only).
    #[arg(long, default_value = "native-memory")]
    pub layout: String,
    /// Where the model goes (safetensors).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue from this model instead of a fresh network (with `--epochs 0`, the behaviour
    /// cloning stage is skipped and DAgger starts from it as it is).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Run DAgger after behaviour cloning.
    #[arg(long)]
    pub dagger: bool,
    #[arg(long, default_value_t = 3)]
    pub iterations: usize,
    /// Rollouts per DAgger iteration.
    #[arg(long, default_value_t = 20)]
    pub episodes_per_iteration: usize,
    /// Probability that the expert's command is executed during DAgger rollouts.
    #[arg(long, default_value_t = 0.25)]
    pub beta: f64,
    /// Beta decays over DAgger iterations: iteration i (from 1) uses beta * decay^(i-1) (Ross
    /// et al.'s beta_i = p^i schedule with `--beta 1`), so late iterations roll the student out
    /// almost alone and the expert labels the states it gets itself into. 1 keeps beta fixed.
    #[arg(long, default_value_t = 1.0)]
    pub beta_decay: f64,
    /// Oversample training windows whose last step has a lane dead-end or side sector nearer
    /// than this (meters; 0 = off): each such window is trained on `--near-repeat` times
    /// (validation is never oversampled). The expert keeps its margin, so those states are rare
    /// and they are where the student errs.
    #[arg(long, default_value_t = 0.0)]
    pub near_m: f64,
    #[arg(long, default_value_t = 1)]
    pub near_repeat: usize,
    /// Also train on every training demonstration mirrored left to right (lanes reversed,
    /// side sectors swapped, turn rates and the goal bearing negated; validation is never
    /// mirrored). The task is symmetric, and a network trained without it can lean to one side:
    /// driving straight at a box, the session-12 model turned 0.005 rad/s left where MORP-RB
    /// held 0.001, and then went round the box the other way than its teacher would have.
    #[arg(long)]
    pub mirror: bool,
    /// Epochs of retraining per DAgger iteration (cap; early stopping applies).
    #[arg(long, default_value_t = 60)]
    pub dagger_epochs: usize,
    #[arg(long, default_value_t = FitParams::default().max_epochs)]
    pub epochs: usize,
    #[arg(long, default_value_t = FitParams::default().learning_rate)]
    pub lr: f64,
    #[arg(long, default_value_t = FitParams::default().batch)]
    pub batch: usize,
    #[arg(long, default_value_t = FitParams::default().patience)]
    pub patience: usize,
    #[arg(long, default_value_t = FitParams::default().seed)]
    pub seed: u64,
    /// Files held out for validation; by default every fifth file (by name order) is.
    #[arg(long, num_args = 1.., value_name = "FILE")]
    pub val_files: Vec<PathBuf>,
    /// Folder for the loss curves (CSV + SVG).
    #[arg(long)]
    pub curves: Option<PathBuf>,
    /// Folder where generated demonstrations are kept (native CSVs).
    #[arg(long)]
    pub save_demos: Option<PathBuf>,
    /// The shared data folder (for the `original` suite in `--suites`).
    #[arg(long, default_value = "../shared/data")]
    pub data: PathBuf,
    /// Rollout threads.
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// What the expert plans on when it labels and drives: `truth` (every obstacle and person)
    /// or `observed` (only those the camera has had in view in the last 5 s, so its labels
    /// depend on what the student can know).
    #[arg(long, value_enum, default_value_t = ExpertView::Truth)]
    pub expert_view: ExpertView,
    /// Label the expert and DAgger states nearer than this to an obstacle (meters, the nearest
    /// lane dead-end or side sector of the memory; 0 = off) by MORP-RB instead of the expert:
    /// RB's decisions there are a function of what the student sees. In the expert stage RB's
    /// command is then also the one executed there.
    #[arg(long, default_value_t = 0.0)]
    pub rb_labels_near_m: f64,
    /// The labelling MORP-RB's `blocked_range_m` (meters; default: the configuration's
    /// `rb.blocked_range_m`). The shipped model learnt from 0.9: a teacher that turns away
    /// earlier than the RB it is compared with leaves margin for the student's own errors.
    #[arg(long, value_name = "M")]
    pub rb_labels_blocked_range_m: Option<f64>,
    /// How long every decision of a rollout takes in simulated time, milliseconds. Fixed, so a
    /// run repeats exactly (the benchmark instead takes the measured compute time times its
    /// platform factor, which moves with the machine's load). The default is about 4 times a
    /// MORP-IL decision on a desktop core, under one simulator tick.
    #[arg(long, default_value_t = 0.1, value_name = "MS")]
    pub latency_ms: f64,
}

/// Episodes for training: the named suites on seeds far from the benchmark's (1), so the
/// policy is never trained on the scenarios it is scored on.
pub fn training_episodes(suites: &str, first_seed: u64, count: usize, data: &Path) -> anyhow::Result<Vec<Episode>> {
    let names: Vec<&str> = suites.split(',').map(str::trim).filter(|s| !s.is_empty()).collect();
    if names.is_empty() {
        bail!("--suites is empty");
    }
    let mut out: Vec<Episode> = Vec::new();
    let mut seed = first_seed;
    while out.len() < count {
        for name in &names {
            for ep in build_suite(name, seed, None, data)? {
                // The suites repeat each scenario (runs differ only in the seed of the sensor
                // noise): one run per scenario gives more varied demonstrations.
                let repeat = out
                    .iter()
                    .any(|o| o.scenario.start == ep.scenario.start && o.goal == ep.goal);
                if out.len() < count && !repeat {
                    out.push(ep);
                }
            }
        }
        seed += 1;
    }
    Ok(out)
}

/// How training windows near obstacles are oversampled (`--near-m`, `--near-repeat`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NearOversample {
    pub near_m: f32,
    pub repeat: usize,
}

impl NearOversample {
    pub const OFF: Self = Self { near_m: 0.0, repeat: 1 };

    /// Appends `repeat - 1` more copies of every window of `samples` nearer than `near_m`;
    /// returns how many windows were near.
    pub fn apply(&self, samples: &mut Vec<Sample>) -> usize {
        let near: Vec<usize> = (0..samples.len())
            .filter(|&i| samples[i].clearance_m < self.near_m)
            .collect();
        for _ in 1..self.repeat {
            for &i in &near {
                let s = samples[i].clone();
                samples.push(s);
            }
        }
        near.len()
    }
}

fn split(
    demos: &[Demo],
    val_files: &[PathBuf],
    spec: &LayoutSpec,
    near: NearOversample,
    mirror: bool,
) -> anyhow::Result<(Vec<Sample>, Vec<Sample>, usize)> {
    let (mut train, mut val) = (Vec::new(), Vec::new());
    let mut n_val = 0;
    for (i, d) in demos.iter().enumerate() {
        let is_val = if val_files.is_empty() {
            demos.len() >= 2 && i % 5 == 4
        } else {
            val_files.iter().any(|v| v == &d.path || d.path.ends_with(v))
        };
        let w = d.windows(spec)?;
        if is_val {
            n_val += 1;
            val.extend(w);
        } else {
            train.extend(w);
            if mirror {
                let m = d
                    .mirrored()
                    .with_context(|| format!("--mirror: {} holds original-layout rows", d.path.display()))?;
                train.extend(m.windows(spec)?);
            }
        }
    }
    let n_near = near.apply(&mut train);
    if near.repeat > 1 && near.near_m > 0.0 {
        eprintln!(
            "{n_near} training windows nearer than {} m, each trained on {} times",
            near.near_m, near.repeat
        );
    }
    Ok((train, val, n_val))
}

fn progress_printer(label: String) -> impl FnMut(&EpochRow, &FitParams) {
    let tty = std::io::stderr().is_terminal();
    move |row, p| {
        let frac = row.epoch as f64 / p.max_epochs.max(1) as f64;
        let bar: String = (0..30)
            .map(|i| if (i as f64) < frac * 30.0 { '#' } else { '.' })
            .collect();
        let line = format!(
            "{label} epoch {:>4}/{} [{bar}] train {:.4} val {:.4} (v {:.4}, omega {:.4}){}",
            row.epoch,
            p.max_epochs,
            row.train_rmse,
            row.val_rmse,
            row.val_rmse_v,
            row.val_rmse_omega,
            if row.best { " *" } else { "" }
        );
        if tty {
            eprint!("\r{line}\x1b[K");
        } else if row.epoch == 1 || row.epoch % 10 == 0 {
            eprintln!("{line}");
        }
    }
}

/// The loss curves as CSV, one row per epoch of each stage.
pub fn curves_csv(stages: &[(String, Vec<EpochRow>)]) -> String {
    let mut s = String::from("stage,epoch,train_rmse,val_rmse,val_rmse_v,val_rmse_omega,best\n");
    for (name, curve) in stages {
        for r in curve {
            let _ = writeln!(
                s,
                "{name},{},{:.6},{:.6},{:.6},{:.6},{}",
                r.epoch, r.train_rmse, r.val_rmse, r.val_rmse_v, r.val_rmse_omega, r.best as u8
            );
        }
    }
    s
}

/// The loss curves as an SVG line chart (train and validation RMSE per epoch, stages joined).
pub fn curves_svg(stages: &[(String, Vec<EpochRow>)]) -> String {
    let all: Vec<(f64, f64)> = stages
        .iter()
        .flat_map(|(_, c)| c.iter().map(|r| (r.train_rmse, r.val_rmse)))
        .collect();
    let n = all.len().max(2);
    let top = all
        .iter()
        .flat_map(|(a, b)| [*a, *b])
        .filter(|v| v.is_finite())
        .fold(1e-6, f64::max);
    let (w, h, pad) = (640.0, 320.0, 40.0);
    let x = |i: usize| pad + (w - 2.0 * pad) * i as f64 / (n - 1) as f64;
    let y = |v: f64| h - pad - (h - 2.0 * pad) * (v / top).clamp(0.0, 1.0);
    let line = |pick: &dyn Fn(&(f64, f64)) -> f64| {
        all.iter()
            .enumerate()
            .filter(|(_, p)| pick(p).is_finite())
            .map(|(i, p)| format!("{:.1},{:.1}", x(i), y(pick(p))))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"11\">\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\
         <text x=\"{pad}\" y=\"20\">MORP-IL training: RMSE per epoch (black train, red validation; max {top:.4})</text>\
         <polyline fill=\"none\" stroke=\"black\" points=\"{}\"/><polyline fill=\"none\" stroke=\"red\" points=\"{}\"/>",
        line(&|p| p.0),
        line(&|p| p.1)
    );
    let mut offset = 0;
    for (name, c) in stages {
        let _ = write!(
            s,
            "<line x1=\"{0:.1}\" x2=\"{0:.1}\" y1=\"{1}\" y2=\"{2}\" stroke=\"#999\" stroke-dasharray=\"3,3\"/>\
             <text x=\"{3:.1}\" y=\"{4}\">{name}</text>",
            x(offset),
            pad,
            h - pad,
            x(offset) + 3.0,
            h - pad + 14.0
        );
        offset += c.len();
    }
    s.push_str("</svg>\n");
    s
}

/// Writes a model file atomically (a `.part` file renamed into place).
pub fn save_model_file(net: &IlNet, path: &Path) -> anyhow::Result<()> {
    write_atomically(path, &net.to_bytes()?)
}

/// Writes `bytes` to `path` through a `.part` file renamed into place, so a reader never sees
/// half a model.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let tmp = part_path(path);
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming into {}", path.display()))?;
    Ok(())
}

/// Where [`write_atomically`] writes before the rename: the whole name plus `.part`, so a
/// model `X.safetensors` and its run's state `X.train-state` never share one.
fn part_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".part");
    PathBuf::from(name)
}

/// Loads a model file.
pub fn load_model(path: &Path) -> anyhow::Result<IlNet> {
    let bytes = std::fs::read(path).with_context(|| format!("reading the model {}", path.display()))?;
    Ok(IlNet::from_bytes(&bytes, &path.display().to_string())?)
}

/// The native MORP-IL policy for this configuration (`il.model`), ready to install in the
/// control stack; the error says why it cannot be (missing file, wrong layout or lane count).
pub fn load_il_policy(cfg: &Config) -> anyhow::Result<crate::nav::policy::il::MorpIl> {
    let net = load_model(&cfg.il.model)?;
    crate::nav::policy::il::MorpIl::new(net, cfg.robot.clone(), cfg.morp.lanes)
        .with_context(|| format!("model {}", cfg.il.model.display()))
}

/// Expert or DAgger rollouts turned into demonstrations (and saved when asked).
#[allow(clippy::too_many_arguments)]
fn rollouts_as_demos(
    cfg: &Config,
    episodes: &[Episode],
    student: Option<&IlNet>,
    beta: f64,
    jobs: usize,
    tag: &str,
    save: Option<&Path>,
    spec: &LayoutSpec,
    labels: &dagger::Labels,
    params: &EpisodeParams,
) -> anyhow::Result<(Vec<Demo>, f64)> {
    let done = std::sync::atomic::AtomicUsize::new(0);
    let total = episodes.len();
    let rs = dagger::rollouts(cfg, episodes, student, beta, params, jobs, spec, labels, &|_, r| {
        let k = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        eprintln!(
            "{tag}: rollout {k}/{total}: {:?} after {:.1} s, {} labelled states ({} by MORP-RB)",
            r.result.outcome,
            r.result.sim_s,
            r.demo.rows(),
            r.rb_labels
        );
    })?;
    let successes = rs.iter().filter(|r| r.result.outcome == Outcome::Success).count();
    let mut out = Vec::new();
    for (ep, r) in episodes.iter().zip(&rs) {
        // An expert run that failed is not a demonstration of the task; DAgger rollouts are kept
        // whatever their outcome (the expert labels every state they visit).
        if student.is_none() && r.result.outcome != Outcome::Success {
            eprintln!("{tag}: {} left out ({:?})", ep.name, r.result.outcome);
            continue;
        }
        // The seed too: one stage's episodes come from several seeds of the same suites and
        // share names (`static-w0-r0`), so without it `--save-demos` kept only the last of each.
        let name = format!("{tag}-{}-seed{}.csv", ep.name.replace(['/', ' '], "_"), ep.seed);
        let path = match save {
            Some(dir) => {
                std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
                let p = dir.join(&name);
                std::fs::write(&p, r.demo.text()).with_context(|| format!("writing {}", p.display()))?;
                p
            }
            None => PathBuf::from(name),
        };
        out.push(parse_demo(r.demo.text(), &path, Some(spec))?);
    }
    Ok((out, successes as f64 / total.max(1) as f64))
}

pub fn run(args: &TrainArgs, cfg: &Config) -> anyhow::Result<()> {
    if args.history == 0 {
        bail!("--history must be at least 1");
    }
    if !(0.0..=1.0).contains(&args.beta) {
        bail!("--beta {} must lie in [0, 1]", args.beta);
    }
    if !(0.0..=1.0).contains(&args.beta_decay) {
        bail!("--beta-decay {} must lie in [0, 1]", args.beta_decay);
    }
    if !(args.near_m.is_finite() && args.near_m >= 0.0) || args.near_repeat == 0 {
        bail!(
            "--near-m {} must be a distance >= 0 and --near-repeat {} at least 1",
            args.near_m,
            args.near_repeat
        );
    }
    if args.epochs == 0 && args.init.is_none() {
        bail!("--epochs 0 skips behaviour cloning, which needs a model to start from (--init)");
    }
    let labels = dagger::Labels {
        view: args.expert_view,
        rb_near_m: args.rb_labels_near_m,
        rb_blocked_range_m: args.rb_labels_blocked_range_m,
    };
    labels.rb_params(cfg).context("--rb-labels-blocked-range-m")?;
    if !(labels.rb_near_m.is_finite() && labels.rb_near_m >= 0.0) {
        bail!("--rb-labels-near-m {} must be a distance >= 0", labels.rb_near_m);
    }
    if !(args.latency_ms.is_finite() && (0.0..=1000.0).contains(&args.latency_ms)) {
        bail!("--latency-ms {} must be between 0 and 1000", args.latency_ms);
    }
    let episode_params = EpisodeParams {
        fixed_latency_s: Some(args.latency_ms / 1000.0),
        ..EpisodeParams::default()
    };
    let near = NearOversample {
        near_m: args.near_m as f32,
        repeat: args.near_repeat,
    };
    let data = args.data.clone();
    let native_spec = match args.layout.as_str() {
        "native" => LayoutSpec::native(args.history, cfg.morp.lanes),
        "native-memory" => LayoutSpec::native_memory(args.history, cfg.morp.lanes, MemorySpec::default()),
        other => bail!("--layout `{other}`: known layouts are native and native-memory"),
    };
    let mut demos = load_demos(&args.demos, Some(&native_spec))?;
    let mut next_seed = 1000 + args.seed * 100;
    if args.expert_episodes > 0 {
        let eps = training_episodes(&args.suites, next_seed, args.expert_episodes, &data)?;
        next_seed += 1 + args.expert_episodes as u64;
        let (d, rate) = rollouts_as_demos(
            cfg,
            &eps,
            None,
            1.0,
            args.jobs,
            "expert",
            args.save_demos.as_deref(),
            &native_spec,
            &labels,
            &episode_params,
        )?;
        eprintln!("expert: success rate {rate:.2} over {} episodes", eps.len());
        demos.extend(d);
    }
    if demos.is_empty() {
        bail!("no demonstrations: give --demos or --expert-episodes");
    }
    let layout = demos[0].layout;
    if let Some(d) = demos.iter().find(|d| d.layout != layout) {
        bail!(
            "{} holds {} demonstrations but {} holds {}: train on one layout at a time",
            d.path.display(),
            d.layout.as_str(),
            demos[0].path.display(),
            layout.as_str()
        );
    }
    if args.dagger && layout == InputLayout::OriginalGazebo {
        bail!("DAgger runs in our simulator and needs native demonstrations (use --expert-episodes)");
    }
    let spec = match layout {
        InputLayout::Native | InputLayout::NativeMemory => native_spec.clone(),
        InputLayout::OriginalGazebo => LayoutSpec::original(args.history),
    };
    let params = FitParams {
        max_epochs: args.epochs,
        learning_rate: args.lr,
        batch: args.batch,
        patience: args.patience,
        seed: args.seed,
    };
    let start = args.init.as_deref().map(load_model).transpose()?;
    let sources: Vec<String> = demos.iter().map(|d| d.path.display().to_string()).collect();
    let meta = ModelMeta::original_shape(
        spec.clone(),
        &format!(
            "dpoom train (seed {}, H {}, {} demonstration files{})",
            args.seed,
            args.history,
            sources.len(),
            if args.dagger { ", DAgger" } else { "" }
        ),
    );
    let (train, val, n_val) = split(&demos, &args.val_files, &spec, near, args.mirror)?;
    if train.is_empty() {
        bail!(
            "the {} demonstration files give no training windows of {} steps (too short, or all held out)",
            demos.len(),
            spec.history
        );
    }
    eprintln!(
        "behaviour cloning: {} training windows, {} validation windows ({n_val} of {} files held out)",
        train.len(),
        val.len(),
        demos.len()
    );
    let mut stages: Vec<(String, Vec<EpochRow>)> = Vec::new();
    let mut summary = Vec::new();
    let mut net = match (start, args.epochs) {
        (Some(net), 0) => {
            eprintln!("behaviour cloning skipped (--epochs 0): DAgger starts from the --init model");
            net
        }
        (start, _) => {
            let (net, report) = fit(
                start.as_ref(),
                meta,
                &train,
                &val,
                &params,
                &mut progress_printer("bc".into()),
            )?;
            eprintln!();
            stages.push(("bc".into(), report.curve.clone()));
            summary.push(stage_json("bc", &report, None));
            net
        }
    };
    if args.dagger {
        for it in 1..=args.iterations {
            let eps = training_episodes(&args.suites, next_seed, args.episodes_per_iteration, &data)?;
            next_seed += 1 + args.episodes_per_iteration as u64;
            let tag = format!("dagger{it}");
            let beta = dagger_beta(args.beta, args.beta_decay, it);
            eprintln!("{tag}: beta {beta:.3}");
            let (d, rate) = rollouts_as_demos(
                cfg,
                &eps,
                Some(&net),
                beta,
                args.jobs,
                &tag,
                args.save_demos.as_deref(),
                &native_spec,
                &labels,
                &episode_params,
            )?;
            eprintln!("{tag}: success rate of the mixed policy {rate:.2}");
            demos.extend(d);
            let (train, val, _) = split(&demos, &args.val_files, &spec, near, args.mirror)?;
            let p = FitParams {
                max_epochs: args.dagger_epochs,
                ..params.clone()
            };
            let (n, rep) = fit(
                Some(&net),
                net.meta().clone(),
                &train,
                &val,
                &p,
                &mut progress_printer(tag.clone()),
            )?;
            eprintln!();
            net = n;
            summary.push(stage_json(&tag, &rep, Some(rate)));
            stages.push((tag, rep.curve));
        }
    }
    save_model_file(&net, &args.out)?;
    if let Some(dir) = &args.curves {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let csv = curves_csv(&stages);
        std::fs::write(dir.join("loss.csv"), csv).with_context(|| format!("writing {}", dir.display()))?;
        std::fs::write(dir.join("loss.svg"), curves_svg(&stages))
            .with_context(|| format!("writing {}", dir.display()))?;
    }
    let out = serde_json::json!({
        "model": args.out.display().to_string(),
        "layout": spec.layout.as_str(),
        "history": spec.history,
        "lanes": spec.lanes,
        "validation_rmse": net.meta().validation_rmse,
        "stages": summary,
    });
    let mut stdout = std::io::stdout();
    writeln!(stdout, "{}", serde_json::to_string_pretty(&out)?)?;
    Ok(())
}

/// The expert's share in DAgger iteration `it` (from 1): `beta * decay^(it - 1)`.
pub fn dagger_beta(beta: f64, decay: f64, it: usize) -> f64 {
    beta * decay.powi(it.saturating_sub(1).min(i32::MAX as usize) as i32)
}

fn stage_json(name: &str, r: &FitReport, rollout_success: Option<f64>) -> serde_json::Value {
    serde_json::json!({
        "stage": name,
        "epochs": r.curve.len(),
        "best_epoch": r.best_epoch,
        "val_rmse_v": r.best_val_rmse[0],
        "val_rmse_omega": r.best_val_rmse[1],
        "train_samples": r.train_samples,
        "val_samples": r.val_samples,
        "rollout_success": rollout_success,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_model_and_its_run_state_are_written_through_different_part_files() {
        let (model, state) = (Path::new("m/cadrl.safetensors"), Path::new("m/cadrl.train-state"));
        assert_eq!(part_path(model), Path::new("m/cadrl.safetensors.part"));
        assert_eq!(part_path(state), Path::new("m/cadrl.train-state.part"));
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("x.train-state");
        write_atomically(&out, b"state").unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), b"state");
        assert!(!part_path(&out).exists());
    }

    fn sample(clearance_m: f32) -> Sample {
        Sample {
            x: vec![clearance_m],
            y: [0.0, 0.0],
            clearance_m,
        }
    }

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        train: TrainArgs,
    }

    #[test]
    fn expert_view_is_truth_by_default_and_a_bad_one_is_refused_by_the_parser() {
        expert::check_the_expert_view_flag::<Cli>(&["t", "--out", "/nonexistent/m.safetensors"], |c| {
            c.train.expert_view
        });
    }

    #[test]
    fn beta_decays_geometrically_from_the_first_iteration() {
        assert_eq!(dagger_beta(0.4, 1.0, 5), 0.4);
        assert_eq!(dagger_beta(0.4, 0.5, 1), 0.4);
        assert!((dagger_beta(0.4, 0.5, 3) - 0.1).abs() < 1e-12);
        assert_eq!(dagger_beta(1.0, 0.0, 2), 0.0);
    }

    #[test]
    fn only_windows_near_obstacles_are_repeated() {
        let mut s: Vec<Sample> = [0.3, 1.5, 0.79, 0.8, f32::INFINITY].into_iter().map(sample).collect();
        let near = NearOversample { near_m: 0.8, repeat: 3 }.apply(&mut s);
        assert_eq!(near, 2);
        let xs: Vec<f32> = s.iter().map(|s| s.x[0]).collect();
        assert_eq!(xs, [0.3, 1.5, 0.79, 0.8, f32::INFINITY, 0.3, 0.79, 0.3, 0.79]);
        let mut t: Vec<Sample> = [0.3, 1.5].into_iter().map(sample).collect();
        NearOversample::OFF.apply(&mut t);
        assert_eq!(t.len(), 2);
    }

    #[test]
    fn mirroring_doubles_the_training_windows_only() {
        use crate::nav::policy::il::{InputLayout, Step};
        let demo = |name: &str, layout: InputLayout, lanes: usize| Demo {
            path: PathBuf::from(name),
            layout,
            rows: (0..6)
                .map(|i| demos::DemoRow {
                    step: Step {
                        dead_ends: [3.0, 0.5 + 0.1 * i as f32]
                            .into_iter()
                            .chain(std::iter::repeat(1.0))
                            .take(lanes)
                            .collect(),
                        sectors: Vec::new(),
                        command: [0.1, 0.2],
                        state: [2.0, 0.3, 0.95],
                    },
                    label: [0.2, 0.3],
                })
                .collect(),
            label_next_row: false,
        };
        let spec = LayoutSpec::native(2, 3);
        let set = [
            demo("a.csv", InputLayout::Native, 3),
            demo("b.csv", InputLayout::Native, 3),
        ];
        let val = [PathBuf::from("b.csv")];
        let (train, v, _) = split(&set, &val, &spec, NearOversample::OFF, false).unwrap();
        let (mirrored, mv, _) = split(&set, &val, &spec, NearOversample::OFF, true).unwrap();
        assert_eq!((train.len(), v.len()), (5, 5));
        assert_eq!((mirrored.len(), mv.len()), (10, 5));
        assert!(mv.iter().zip(&v).all(|(a, b)| a.x == b.x));
        // The added windows turn the other way.
        assert_eq!(mirrored[5].y, [0.2, -0.3]);
        assert_eq!(mirrored[5].x[..3], [1.0, 0.5, 3.0]);
        // Original-layout demonstrations (7 lanes, which they train on unmirrored) cannot be
        // mirrored; the error names the flag and the file.
        let original = [demo("d3_s3.csv", InputLayout::OriginalGazebo, 7)];
        let spec = LayoutSpec::original(2);
        assert_eq!(
            split(&original, &[], &spec, NearOversample::OFF, false)
                .unwrap()
                .0
                .len(),
            5
        );
        let e = split(&original, &[], &spec, NearOversample::OFF, true).unwrap_err();
        let e = format!("{e:#}");
        assert!(e.contains("--mirror") && e.contains("d3_s3.csv"), "{e}");
    }

    #[test]
    fn the_clearance_is_the_nearest_lane_or_sector_of_the_last_step() {
        let step = crate::nav::policy::il::Step {
            dead_ends: vec![2.0, 0.9, 3.0],
            sectors: vec![1.5, 0.6],
            command: [0.0; 2],
            state: [0.0; 3],
        };
        assert_eq!(demos::step_clearance_m(&step), 0.6);
    }
}
