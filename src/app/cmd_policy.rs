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
        PolicyCmd::Info(a) => {
            let net = load_model(&a.model)?;
            println!("{}", serde_json::to_string_pretty(net.meta())?);
            Ok(())
        }
    }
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
