//! Behaviour cloning: fitting an [`IlNet`] to labelled windows with Adam and MSE (as the
//! original `train_morp_bc.py`), with a validation set, early stopping and a seed.
//!
//! Departures from the original, on purpose: the inputs are normalised by the training set's
//! mean and deviation (stored in the model), so one learning rate suits meters, radians and
//! pixels alike; the default learning rate is 1e-3 with batches of 64 (the original's 1e-5 with
//! 32 needed ~1000 epochs); the validation files are never trained on (the original's leaked).

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::Serialize;

use crate::nav::policy::il::{IlNet, ModelMeta};

use super::demos::Sample;

#[derive(Debug, Clone)]
pub struct FitParams {
    pub max_epochs: usize,
    pub learning_rate: f64,
    pub batch: usize,
    /// Stop after this many epochs without a better validation RMSE.
    pub patience: usize,
    pub seed: u64,
}

impl Default for FitParams {
    fn default() -> Self {
        Self {
            max_epochs: 300,
            learning_rate: 1e-3,
            batch: 64,
            patience: 30,
            seed: 42,
        }
    }
}

/// One line of the loss curves.
#[derive(Debug, Clone, Serialize)]
pub struct EpochRow {
    pub epoch: usize,
    pub train_rmse: f64,
    pub val_rmse: f64,
    pub val_rmse_v: f64,
    pub val_rmse_omega: f64,
    pub best: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct FitReport {
    pub curve: Vec<EpochRow>,
    pub best_epoch: usize,
    pub best_val_rmse: [f64; 2],
    pub train_samples: usize,
    pub val_samples: usize,
}

/// Mean and deviation per input over `samples` (deviation floored so constant inputs pass
/// through unscaled).
pub fn normalisation(samples: &[Sample], n: usize) -> (Vec<f32>, Vec<f32>) {
    let mut mean = vec![0.0f64; n];
    let mut sq = vec![0.0f64; n];
    for s in samples {
        for (k, v) in s.x.iter().enumerate() {
            mean[k] += *v as f64;
            sq[k] += (*v as f64) * (*v as f64);
        }
    }
    let c = samples.len().max(1) as f64;
    let mut std = vec![1.0f32; n];
    for k in 0..n {
        mean[k] /= c;
        let var = (sq[k] / c - mean[k] * mean[k]).max(0.0);
        std[k] = if var.sqrt() > 1e-3 { var.sqrt() as f32 } else { 1.0 };
    }
    (mean.into_iter().map(|m| m as f32).collect(), std)
}

fn to_tensors(net_meta: &ModelMeta, samples: &[Sample]) -> candle_core::Result<(Tensor, Tensor)> {
    let n = net_meta.input.input_len();
    let mut x = Vec::with_capacity(samples.len() * n);
    let mut y = Vec::with_capacity(samples.len() * 2);
    for s in samples {
        x.extend(
            s.x.iter()
                .zip(&net_meta.input_mean)
                .zip(&net_meta.input_std)
                .map(|((v, m), sd)| (v - m) / sd),
        );
        y.extend_from_slice(&s.y);
    }
    Ok((
        Tensor::from_vec(x, (samples.len(), n), &Device::Cpu)?,
        Tensor::from_vec(y, (samples.len(), 2), &Device::Cpu)?,
    ))
}

fn forward(vars: &[(Var, Var)], x: &Tensor) -> candle_core::Result<Tensor> {
    let mut h = x.clone();
    for (k, (w, b)) in vars.iter().enumerate() {
        h = h.matmul(&w.as_tensor().t()?)?.broadcast_add(b.as_tensor())?;
        if k + 1 < vars.len() {
            h = h.relu()?;
        }
    }
    Ok(h)
}

/// Per-output RMSE of `vars` on `(x, y)`.
fn rmse(vars: &[(Var, Var)], x: &Tensor, y: &Tensor) -> candle_core::Result<[f64; 2]> {
    if x.dims()[0] == 0 {
        return Ok([f64::NAN; 2]);
    }
    let e = (forward(vars, x)? - y)?.sqr()?.mean(0)?.to_vec1::<f32>()?;
    Ok([(e[0] as f64).sqrt(), (e[1] as f64).sqrt()])
}

/// The best epoch so far: score, epoch, per-output RMSE, and a copy of its weights.
type Best = (f64, usize, [f64; 2], Vec<(Tensor, Tensor)>);

/// Fits a network. `start` continues from a model (its normalisation is kept, as DAgger
/// retrains from the previous policy); otherwise a fresh network of `meta`'s shape is
/// initialised from the seed and normalised on `train`. `progress` sees every epoch.
pub fn fit(
    start: Option<&IlNet>,
    meta: ModelMeta,
    train: &[Sample],
    val: &[Sample],
    p: &FitParams,
    progress: &mut dyn FnMut(&EpochRow, &FitParams),
) -> anyhow::Result<(IlNet, FitReport)> {
    if train.is_empty() {
        anyhow::bail!("no training samples");
    }
    let (mut meta, init) = match start {
        Some(net) => (net.meta().clone(), net.tensors()),
        None => {
            let mut meta = meta;
            let (m, s) = normalisation(train, meta.input.input_len());
            meta.input_mean = m;
            meta.input_std = s;
            let init = IlNet::init_tensors(&meta, p.seed)?;
            (meta, init)
        }
    };
    let dims = meta.layer_dims();
    let vars: Vec<(Var, Var)> = (1..=dims.len())
        .map(|k| {
            let w = init
                .get(&format!("lin{k}.weight"))
                .ok_or_else(|| anyhow::anyhow!("initial weights lack lin{k}.weight"))?;
            let b = init
                .get(&format!("lin{k}.bias"))
                .ok_or_else(|| anyhow::anyhow!("initial weights lack lin{k}.bias"))?;
            Ok((
                Var::from_tensor(&w.to_dtype(DType::F32)?)?,
                Var::from_tensor(&b.to_dtype(DType::F32)?)?,
            ))
        })
        .collect::<anyhow::Result<_>>()?;
    let mut opt = AdamW::new(
        vars.iter().flat_map(|(w, b)| [w.clone(), b.clone()]).collect(),
        ParamsAdamW {
            lr: p.learning_rate,
            weight_decay: 0.0, // plain Adam, as the original
            ..ParamsAdamW::default()
        },
    )?;
    let (xt, yt) = to_tensors(&meta, train)?;
    let (xv, yv) = to_tensors(&meta, val)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(p.seed);
    let mut order: Vec<u32> = (0..train.len() as u32).collect();
    let mut best: Option<Best> = None;
    let mut curve = Vec::new();
    let batch = p.batch.max(1);
    for epoch in 1..=p.max_epochs {
        order.shuffle(&mut rng);
        let mut sum = 0.0;
        for chunk in order.chunks(batch) {
            let idx = Tensor::from_slice(chunk, chunk.len(), &Device::Cpu)?;
            let xb = xt.index_select(&idx, 0)?;
            let yb = yt.index_select(&idx, 0)?;
            let loss = (forward(&vars, &xb)? - yb)?.sqr()?.mean_all()?;
            opt.backward_step(&loss)?;
            sum += loss.to_scalar::<f32>()? as f64 * chunk.len() as f64;
        }
        let train_rmse = (sum / train.len() as f64).sqrt();
        let [rv, rw] = if val.is_empty() {
            rmse(&vars, &xt, &yt)?
        } else {
            rmse(&vars, &xv, &yv)?
        };
        let score = ((rv * rv + rw * rw) / 2.0).sqrt();
        let improved = best.as_ref().is_none_or(|(s, ..)| score < *s);
        if improved {
            let snapshot = vars
                .iter()
                .map(|(w, b)| Ok((w.as_tensor().copy()?, b.as_tensor().copy()?)))
                .collect::<candle_core::Result<Vec<_>>>()?;
            best = Some((score, epoch, [rv, rw], snapshot));
        }
        let row = EpochRow {
            epoch,
            train_rmse,
            val_rmse: score,
            val_rmse_v: rv,
            val_rmse_omega: rw,
            best: improved,
        };
        progress(&row, p);
        curve.push(row);
        if best.as_ref().is_some_and(|(_, e, ..)| epoch - e >= p.patience) {
            break;
        }
    }
    let (_, best_epoch, best_val, weights) = best.ok_or_else(|| anyhow::anyhow!("no epoch ran (max_epochs is 0)"))?;
    let mut tensors = std::collections::HashMap::new();
    for (k, (w, b)) in weights.into_iter().enumerate() {
        tensors.insert(format!("lin{}.weight", k + 1), w);
        tensors.insert(format!("lin{}.bias", k + 1), b);
    }
    meta.validation_rmse = Some(best_val);
    let net = IlNet::from_tensors(meta, &tensors)?;
    Ok((
        net,
        FitReport {
            curve,
            best_epoch,
            best_val_rmse: best_val,
            train_samples: train.len(),
            val_samples: val.len(),
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::policy::il::{LayoutSpec, PredictScratch};
    use rand::Rng;

    /// A target the MLP can represent: v and omega linear in two of the inputs.
    fn samples(n: usize, seed: u64) -> Vec<Sample> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let x: Vec<f32> = (0..16).map(|_| rng.random_range(-1.0..1.0)).collect();
                let y = [0.1 + 0.05 * x[0], 0.3 * x[3] - 0.1 * x[5]];
                Sample {
                    x,
                    y,
                    clearance_m: f32::INFINITY,
                }
            })
            .collect()
    }

    #[test]
    fn fit_learns_a_known_function_and_is_reproducible() {
        let meta = ModelMeta::original_shape(LayoutSpec::native(2, 3), "test");
        let (train, val) = (samples(600, 1), samples(100, 2));
        let p = FitParams {
            max_epochs: 40,
            patience: 40,
            ..FitParams::default()
        };
        let (net, rep) = fit(None, meta.clone(), &train, &val, &p, &mut |_, _| {}).unwrap();
        let spread = 0.3f64 / 3f64.sqrt();
        assert!(rep.best_val_rmse[1] < 0.2 * spread, "{:?}", rep.best_val_rmse);
        assert!(rep.curve[0].val_rmse > rep.curve.last().unwrap().val_rmse);
        let (net2, _) = fit(None, meta, &train, &val, &p, &mut |_, _| {}).unwrap();
        let mut s = PredictScratch::default();
        assert_eq!(
            net.predict(&val[0].x, &mut s).unwrap(),
            net2.predict(&val[0].x, &mut s).unwrap()
        );
        // Continuing from the model keeps its normalisation.
        let (net3, _) = fit(
            Some(&net),
            net.meta().clone(),
            &train,
            &val,
            &FitParams {
                max_epochs: 1,
                ..p.clone()
            },
            &mut |_, _| {},
        )
        .unwrap();
        assert_eq!(net3.meta().input_mean, net.meta().input_mean);
    }

    #[test]
    fn early_stopping_stops() {
        let meta = ModelMeta::original_shape(LayoutSpec::native(2, 3), "test");
        let p = FitParams {
            max_epochs: 500,
            patience: 3,
            learning_rate: 0.0, // never improves after the first epoch
            ..FitParams::default()
        };
        let (_, rep) = fit(None, meta, &samples(64, 1), &samples(16, 2), &p, &mut |_, _| {}).unwrap();
        assert_eq!(rep.curve.len(), 4);
        assert_eq!(rep.best_epoch, 1);
    }
}
