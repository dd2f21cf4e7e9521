//! `dpoom policy`: MORP-IL models: import the original PyTorch network, evaluate a model on
//! demonstrations, describe a model file.
//!
//! `policy import history4.pth --out models/dpoom-history4.safetensors` reads the original state
//! dict (a PyTorch zip, through candle's pickle reader), checks its shapes against the original
//! layout (48 -> 48 -> 96 -> 144 -> 48 -> 2 for H = 4), and writes our format with that layout and
//! identity normalisation. `policy eval` reports the RMSE of v and omega against the recorded
//! next command, the check that the input layout is right (the imported original reproduces
//! `d3_s3.csv` to 0.0109 m/s and 0.0213 rad/s; an independent numpy forward gives the same to
//! 1e-6, and a wrong input order is far worse).

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::{Args, Subcommand};

use crate::app::train::demos::load_demos;
use crate::app::train::{load_model, save_model_file};
use crate::config::Config;
use crate::nav::policy::il::{IlNet, LayoutSpec, ModelMeta, PredictScratch};

#[derive(Debug, Clone, Args)]
pub struct PolicyArgs {
    #[command(subcommand)]
    pub command: PolicyCmd,
}

#[derive(Debug, Clone, Subcommand)]
pub enum PolicyCmd {
    /// Convert the original PyTorch MORP-IL network (.pth) to a dpoom model.
    Import(ImportArgs),
    /// RMSE of a model's (v, omega) against demonstrations' next command.
    Eval(EvalArgs),
    /// Print a model's metadata (layout, sizes, source).
    Info(InfoArgs),
    /// Time one MORP-IL decision (plain forward and through candle) beside one MORP-RB decision.
    Bench(PolicyBenchArgs),
}

#[derive(Debug, Clone, Args)]
pub struct PolicyBenchArgs {
    /// A native model (default: `il.model` of the config).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Timed batches of 200 decisions each.
    #[arg(long, default_value_t = 200)]
    pub batches: usize,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Args)]
pub struct ImportArgs {
    /// The PyTorch file (a zip state dict, optionally under a `model` key).
    pub pth: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Clone, Args)]
pub struct EvalArgs {
    #[arg(long)]
    pub model: PathBuf,
    #[arg(long, num_args = 1.., required = true, value_name = "CSV")]
    pub demos: Vec<PathBuf>,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Args)]
pub struct InfoArgs {
    pub model: PathBuf,
}

/// Reads the original network from a `.pth` file.
pub fn import_pth(path: &std::path::Path) -> anyhow::Result<IlNet> {
    let origin = path.display().to_string();
    // The original checkpoint stores the state dict under `model`; a bare state dict works too.
    let tensors = candle_core::pickle::read_all_with_key(path, Some("model"))
        .or_else(|_| candle_core::pickle::read_all(path))
        .with_context(|| format!("{origin} is not a readable PyTorch file"))?;
    let tensors: HashMap<String, candle_core::Tensor> = tensors.into_iter().collect();
    let w1 = tensors
        .get("lin1.weight")
        .with_context(|| format!("{origin} has no `lin1.weight`: not the MORP-IL SimpleNet"))?;
    let n = w1.dims().get(1).copied().unwrap_or(0);
    let step = 7 + 2 + 3;
    if n == 0 || n % step != 0 {
        bail!(
            "{origin}: lin1 reads {n} inputs, not a multiple of {step} (7 dead-ends, 2 commands, 3 state values) \
             per history step; `history_10.pth` (92 inputs) uses an older layout that is not supported"
        );
    }
    let spec = LayoutSpec::original(n / step);
    let meta = ModelMeta::original_shape(
        spec,
        &format!(
            "imported from {} (original Dpoom_gazebo MORP-IL, H = {})",
            path.file_name()
                .map(|f| f.to_string_lossy().into_owned())
                .unwrap_or(origin.clone()),
            n / step
        ),
    );
    IlNet::from_tensors(meta, &tensors)
        .with_context(|| format!("{origin}: the network does not have the original shape"))
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalReport {
    pub model: String,
    pub samples: usize,
    pub rmse_v: f64,
    pub rmse_omega: f64,
    pub max_err_v: f64,
    pub max_err_omega: f64,
    pub per_file: Vec<(String, usize, f64, f64)>,
}

/// Runs `net` over the demonstrations' windows.
pub fn evaluate(net: &IlNet, demos: &[PathBuf]) -> anyhow::Result<EvalReport> {
    let spec = net.meta().input.clone();
    let demos = load_demos(demos, Some(&spec))?;
    let mut scratch = PredictScratch::default();
    let (mut sv, mut sw, mut n, mut mv, mut mw) = (0.0, 0.0, 0usize, 0.0f64, 0.0f64);
    let mut per_file = Vec::new();
    for d in &demos {
        let (mut fv, mut fw, mut fnum) = (0.0, 0.0, 0usize);
        for s in d.windows(&spec)? {
            let [v, w] = net.predict(&s.x, &mut scratch)?;
            let (ev, ew) = ((v - s.y[0]) as f64, (w - s.y[1]) as f64);
            fv += ev * ev;
            fw += ew * ew;
            fnum += 1;
            mv = mv.max(ev.abs());
            mw = mw.max(ew.abs());
        }
        sv += fv;
        sw += fw;
        n += fnum;
        let k = fnum.max(1) as f64;
        per_file.push((d.path.display().to_string(), fnum, (fv / k).sqrt(), (fw / k).sqrt()));
    }
    if n == 0 {
        bail!("the demonstrations give no windows of {} steps", spec.history);
    }
    Ok(EvalReport {
        model: net.meta().source.clone(),
        samples: n,
        rmse_v: (sv / n as f64).sqrt(),
        rmse_omega: (sw / n as f64).sqrt(),
        max_err_v: mv,
        max_err_omega: mw,
        per_file,
    })
}

pub fn run(args: &PolicyArgs, _cfg: &Config) -> anyhow::Result<()> {
    match &args.command {
        PolicyCmd::Import(a) => {
            let net = import_pth(&a.pth)?;
            save_model_file(&net, &a.out)?;
            let m = net.meta();
            println!(
                "wrote {}: {} layout, H = {}, {} lanes, layers {:?}",
                a.out.display(),
                m.input.layout.as_str(),
                m.input.history,
                m.input.lanes,
                m.layer_dims()
            );
            Ok(())
        }
        PolicyCmd::Eval(a) => {
            let net = load_model(&a.model)?;
            let r = evaluate(&net, &a.demos)?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                for (f, k, v, w) in &r.per_file {
                    println!("{f}: {k} samples, rmse v {v:.4} m/s, omega {w:.4} rad/s");
                }
                println!(
                    "all: {} samples, rmse v {:.4} m/s, omega {:.4} rad/s (max error {:.3} m/s, {:.3} rad/s)",
                    r.samples, r.rmse_v, r.rmse_omega, r.max_err_v, r.max_err_omega
                );
            }
            Ok(())
        }
        PolicyCmd::Bench(a) => bench(a, _cfg),
        PolicyCmd::Info(a) => {
            let net = load_model(&a.model)?;
            println!("{}", serde_json::to_string_pretty(net.meta())?);
            Ok(())
        }
    }
}

/// Median seconds per call of `f`, over `batches` batches of 200 calls.
fn median_per_call(batches: usize, mut f: impl FnMut()) -> f64 {
    const PER: usize = 200;
    for _ in 0..PER {
        f();
    }
    let mut t: Vec<f64> = (0..batches.max(1))
        .map(|_| {
            let t0 = std::time::Instant::now();
            for _ in 0..PER {
                f();
            }
            t0.elapsed().as_secs_f64() / PER as f64
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[t.len() / 2]
}

fn bench(a: &PolicyBenchArgs, cfg: &Config) -> anyhow::Result<()> {
    use crate::hw::VelocityCommand;
    use crate::nav::geom::Point2;
    use crate::nav::morp::{DeadEnd, LaneResult, LaneStop};
    use crate::nav::policy::il::MorpIl;
    use crate::nav::policy::rb::MorpRb;
    use crate::nav::policy::{LocalPolicy, PolicyInput};
    use std::hint::black_box;
    let path = a.model.clone().unwrap_or_else(|| cfg.il.model.clone());
    let net = load_model(&path)?;
    let lanes_n = net.meta().input.lanes;
    let lanes: Vec<LaneResult> = (0..lanes_n)
        .map(|i| LaneResult {
            offset_m: i as f64 * 0.1,
            dead_end: DeadEnd {
                range_m: 1.0 + 0.2 * i as f64,
                lateral_m: 0.0,
                row: Some(300),
                reason: LaneStop::ObstacleRising,
                ground_samples: 20,
            },
        })
        .collect();
    let input = PolicyInput {
        lanes: &lanes,
        goal_in_robot: Point2::new(4.0, 1.0),
        velocity_now: VelocityCommand::new(0.2, 0.0),
        last_command: VelocityCommand::new(0.2, 0.0),
        dt_s: 1.0 / 30.0,
    };
    let mut il =
        MorpIl::new(net.clone(), cfg.robot.clone(), lanes_n).with_context(|| format!("model {}", path.display()))?;
    let il_s = median_per_call(a.batches, || {
        black_box(il.decide(black_box(&input)));
    });
    let x = vec![0.3f32; net.meta().input.input_len()];
    let candle_s = median_per_call(a.batches / 4 + 1, || {
        black_box(net.predict_candle(black_box(&x)).ok());
    });
    let mut rb = MorpRb::new(cfg.rb.clone(), cfg.robot.clone())?;
    let rb_s = median_per_call(a.batches, || {
        black_box(rb.decide(black_box(&input)));
    });
    let out = serde_json::json!({
        "model": path.display().to_string(),
        "layers": net.meta().layer_dims(),
        "il_decision_us": il_s * 1e6,
        "il_forward_candle_us": candle_s * 1e6,
        "rb_decision_us": rb_s * 1e6,
        "il_over_rb": il_s / rb_s,
        "candle_over_plain": candle_s / il_s,
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "MORP-IL decision {:.2} us (forward through candle {:.1} us, {:.0}x), MORP-RB decision {:.3} us; medians of batches of 200",
            il_s * 1e6,
            candle_s * 1e6,
            candle_s / il_s,
            rb_s * 1e6
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn the_imported_original_reproduces_d3_s3() {
        let pth = Path::new("../shared/data/dpoom/models/history4.pth");
        let csv = Path::new("../shared/data/dpoom/demos/d3_s3.csv");
        if !pth.is_file() || !csv.is_file() {
            eprintln!("skipped: the original model or demonstrations are absent");
            return;
        }
        let net = import_pth(pth).unwrap();
        assert_eq!(
            net.meta().layer_dims(),
            vec![(48, 48), (48, 96), (96, 144), (144, 48), (48, 2)]
        );
        // Round trip through our format, then evaluate.
        let net = IlNet::from_bytes(&net.to_bytes().unwrap(), "mem").unwrap();
        let r = evaluate(&net, &[csv.to_path_buf()]).unwrap();
        // An independent numpy forward of the same state dict with the documented layout gives
        // 0.010901 m/s and 0.021278 rad/s on these windows. The v error is mostly three samples
        // (file rows 475-488) where the operator let go of the trigger and pressed it again,
        // which no policy can foresee; omega matches the documented 0.0214 rad/s.
        assert!((r.rmse_v - 0.010901).abs() < 2e-4, "rmse v {}", r.rmse_v);
        assert!((r.rmse_omega - 0.021278).abs() < 2e-4, "rmse omega {}", r.rmse_omega);
        assert_eq!(r.samples, 1181);
        // A wrong input order (state block swapped with commands) is far off: the check has teeth.
        let spec = net.meta().input.clone();
        let demos = load_demos(&[csv.to_path_buf()], None).unwrap();
        let mut scratch = PredictScratch::default();
        let mut se = 0.0;
        let w = demos[0].windows(&spec).unwrap();
        for s in &w {
            let mut x = s.x.clone();
            x[28..36].rotate_left(2);
            x.swap(36, 40);
            let [_, om] = net.predict(&x, &mut scratch).unwrap();
            se += ((om - s.y[1]) as f64).powi(2);
        }
        assert!((se / w.len() as f64).sqrt() > 2.0 * r.rmse_omega);
    }

    #[test]
    fn import_refuses_files_that_are_not_the_network() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.pth");
        std::fs::write(&p, b"not a zip").unwrap();
        let e = format!("{:#}", import_pth(&p).unwrap_err());
        assert!(e.contains("x.pth"), "{e}");
    }
}
