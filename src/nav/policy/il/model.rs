//! The MORP-IL network (a candle MLP) and its file format.
//!
//! [`IlNet`] is the original's `SimpleNet` generalised in H and lanes: `n -> n -> 2n -> 3n -> n -> 2`
//! for an input of `n = H * (lanes + 5)` values, ReLU on the four hidden layers, a linear output
//! (48 -> 48 -> 96 -> 144 -> 48 -> 2 for H = 4 and 7 lanes; ORIGINAL_CODE.md 4.1). Layers are named
//! `lin1` ... `linK` with PyTorch's `[out, in]` weights, so the original state dict maps one to one.
//!
//! Why candle: a small, maintained, pure-Rust tensor library with a CPU backend, autograd and
//! Adam (all that behaviour cloning needs), a reader for PyTorch `.pth` zips (the original model)
//! and safetensors I/O, and no C++ runtime (libtorch bindings would need one).
//!
//! Files are safetensors with one metadata entry, `dpoom.il`, holding [`ModelMeta`] as JSON: the
//! input layout, H, lanes, the hidden sizes and the per-input normalisation. Loading checks the
//! tensors against it, and the policy checks the layout against what MORP produces, so a model
//! cannot be fed the wrong inputs silently. [`IlNet::to_bytes`]/[`IlNet::from_bytes`] work on
//! bytes; the file edges are in `app`.
//!
//! Decisions run on the CPU in f32. [`IlNet::predict`] goes through candle; the weights are
//! also kept as plain row-major `f32` (refreshed when the network is rebuilt from trained
//! tensors) because a one-sample forward through candle's tensor machinery costs allocations
//! per layer; `predict` uses the plain path, and a test checks both agree.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::{Linear, Module};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::layout::LayoutSpec;
use crate::nav::policy::tensor_file::{self, TensorFileError};

/// The metadata key under which [`ModelMeta`] is stored.
pub const META_KEY: &str = "dpoom.il";
/// Version of the metadata format.
pub const FORMAT_VERSION: u32 = 1;

/// Everything needed to feed a network correctly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelMeta {
    pub format_version: u32,
    pub input: LayoutSpec,
    /// Hidden layer widths, input side first.
    pub hidden: Vec<usize>,
    /// Per-input normalisation: the network reads `(x - mean) / std`.
    pub input_mean: Vec<f32>,
    pub input_std: Vec<f32>,
    /// Where the weights came from (import, or the training run and its data).
    pub source: String,
    /// Best validation RMSE of (v, omega) when trained or as the original checkpoint recorded it.
    #[serde(default)]
    pub validation_rmse: Option<[f64; 2]>,
}

impl ModelMeta {
    /// The original's layer sizes for `spec`, with identity normalisation.
    pub fn original_shape(spec: LayoutSpec, source: &str) -> Self {
        let n = spec.input_len();
        Self {
            format_version: FORMAT_VERSION,
            hidden: vec![n, 2 * n, 3 * n, n],
            input_mean: vec![0.0; n],
            input_std: vec![1.0; n],
            input: spec,
            source: source.to_string(),
            validation_rmse: None,
        }
    }

    fn check(&self) -> Result<(), ModelError> {
        self.input.check().map_err(ModelError::Meta)?;
        let n = self.input.input_len();
        if self.format_version != FORMAT_VERSION {
            return Err(ModelError::Meta(format!(
                "format_version {} (this build reads {FORMAT_VERSION})",
                self.format_version
            )));
        }
        if self.input.history == 0 || self.input.lanes == 0 {
            return Err(ModelError::Meta(format!(
                "history {} and lanes {} must be at least 1",
                self.input.history, self.input.lanes
            )));
        }
        if self.input_mean.len() != n || self.input_std.len() != n {
            return Err(ModelError::Meta(format!(
                "normalisation has {} means and {} deviations for an input of {n}",
                self.input_mean.len(),
                self.input_std.len()
            )));
        }
        if let Some(bad) = self.input_std.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return Err(ModelError::Meta(format!(
                "input_std holds {bad}; every deviation must be > 0"
            )));
        }
        if self.input_mean.iter().any(|m| !m.is_finite()) {
            return Err(ModelError::Meta("input_mean holds a non-finite value".into()));
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return Err(ModelError::Meta(format!(
                "hidden sizes {:?} must be non-empty and > 0",
                self.hidden
            )));
        }
        Ok(())
    }

    /// (in, out) of every layer, input first.
    pub fn layer_dims(&self) -> Vec<(usize, usize)> {
        let mut dims = Vec::new();
        let mut prev = self.input.input_len();
        for &h in self.hidden.iter().chain(std::iter::once(&2)) {
            dims.push((prev, h));
            prev = h;
        }
        dims
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("model metadata: {0}")]
    Meta(String),
    #[error("model tensor `{name}`: {detail}")]
    Tensor { name: String, detail: String },
    #[error("model file: {0}")]
    Format(String),
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
}

impl From<TensorFileError> for ModelError {
    fn from(e: TensorFileError) -> Self {
        match e {
            TensorFileError::Format(m) => ModelError::Format(m),
            TensorFileError::Tensor { name, detail } => ModelError::Tensor { name, detail },
            TensorFileError::Candle(c) => ModelError::Candle(c),
        }
    }
}

#[derive(Debug, Clone)]
struct PlainLayer {
    /// Row-major `[out][in]`.
    weight: Vec<f32>,
    bias: Vec<f32>,
    inputs: usize,
}

/// The network with its metadata.
#[derive(Debug, Clone)]
pub struct IlNet {
    meta: ModelMeta,
    layers: Vec<Linear>,
    plain: Vec<PlainLayer>,
}

impl IlNet {
    /// Builds the network from named tensors (`linK.weight` `[out, in]`, `linK.bias` `[out]`).
    pub fn from_tensors(meta: ModelMeta, tensors: &HashMap<String, Tensor>) -> Result<Self, ModelError> {
        meta.check()?;
        let dims = meta.layer_dims();
        let mut layers = Vec::with_capacity(dims.len());
        for (k, &(inp, out)) in dims.iter().enumerate() {
            let get = |suffix: &str, shape: &[usize]| -> Result<Tensor, ModelError> {
                let name = format!("lin{}.{suffix}", k + 1);
                let t = tensors.get(&name).ok_or_else(|| ModelError::Tensor {
                    name: name.clone(),
                    detail: "missing".into(),
                })?;
                if t.dims() != shape {
                    return Err(ModelError::Tensor {
                        name,
                        detail: format!("shape {:?}, the metadata needs {shape:?}", t.dims()),
                    });
                }
                Ok(t.to_dtype(DType::F32)?)
            };
            layers.push(Linear::new(get("weight", &[out, inp])?, Some(get("bias", &[out])?)));
        }
        let extra: Vec<&String> = tensors
            .keys()
            .filter(|n| !(1..=dims.len()).any(|k| **n == format!("lin{k}.weight") || **n == format!("lin{k}.bias")))
            .collect();
        if let Some(name) = extra.first() {
            return Err(ModelError::Tensor {
                name: (*name).clone(),
                detail: format!("not part of a {}-layer network", dims.len()),
            });
        }
        let mut net = Self {
            meta,
            layers,
            plain: Vec::new(),
        };
        net.refresh_plain()?;
        if let Some(bad) = net
            .plain
            .iter()
            .flat_map(|l| l.weight.iter().chain(&l.bias))
            .find(|v| !v.is_finite())
        {
            return Err(ModelError::Tensor {
                name: "weights".into(),
                detail: format!("hold the non-finite value {bad}"),
            });
        }
        Ok(net)
    }

    /// A freshly initialised network (PyTorch's default `Linear` init: weights and biases
    /// uniform in +-1/sqrt(fan_in)), reproducible from `seed`.
    pub fn init_tensors(meta: &ModelMeta, seed: u64) -> Result<HashMap<String, Tensor>, ModelError> {
        meta.check()?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut out = HashMap::new();
        for (k, (inp, o)) in meta.layer_dims().into_iter().enumerate() {
            let bound = 1.0 / (inp as f32).sqrt();
            let w: Vec<f32> = (0..inp * o).map(|_| rng.random_range(-bound..bound)).collect();
            let b: Vec<f32> = (0..o).map(|_| rng.random_range(-bound..bound)).collect();
            out.insert(
                format!("lin{}.weight", k + 1),
                Tensor::from_vec(w, (o, inp), &Device::Cpu)?,
            );
            out.insert(format!("lin{}.bias", k + 1), Tensor::from_vec(b, o, &Device::Cpu)?);
        }
        Ok(out)
    }

    fn refresh_plain(&mut self) -> Result<(), ModelError> {
        self.plain = self
            .layers
            .iter()
            .map(|l| {
                let w = l.weight();
                let inputs = w.dims()[1];
                Ok(PlainLayer {
                    weight: w.flatten_all()?.to_vec1::<f32>()?,
                    bias: l.bias().map(|b| b.to_vec1::<f32>()).transpose()?.unwrap_or_default(),
                    inputs,
                })
            })
            .collect::<Result<_, candle_core::Error>>()?;
        Ok(())
    }

    pub fn meta(&self) -> &ModelMeta {
        &self.meta
    }

    pub fn meta_mut(&mut self) -> &mut ModelMeta {
        &mut self.meta
    }

    /// The forward pass on a batch of *normalised* inputs `[batch, n]` (differentiable).
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = x.clone();
        let last = self.layers.len() - 1;
        for (k, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h)?;
            if k < last {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    /// Normalises a raw input in place.
    pub fn normalise(&self, x: &mut [f32]) {
        for ((v, m), s) in x.iter_mut().zip(&self.meta.input_mean).zip(&self.meta.input_std) {
            *v = (*v - m) / s;
        }
    }

    /// One decision from a raw (un-normalised) input: `(v m/s, omega rad/s)`, unclamped.
    /// `scratch` avoids allocation across calls.
    pub fn predict(&self, raw: &[f32], scratch: &mut PredictScratch) -> Result<[f32; 2], ModelError> {
        let n = self.meta.input.input_len();
        if raw.len() != n {
            return Err(ModelError::Meta(format!(
                "input has {} values, the network reads {n}",
                raw.len()
            )));
        }
        scratch.a.clear();
        scratch.a.extend_from_slice(raw);
        self.normalise(&mut scratch.a);
        let last = self.plain.len() - 1;
        for (k, l) in self.plain.iter().enumerate() {
            scratch.b.clear();
            for (row, b) in l.weight.chunks_exact(l.inputs).zip(&l.bias) {
                let acc = *b + dot(row, &scratch.a);
                scratch.b.push(if k < last { acc.max(0.0) } else { acc });
            }
            std::mem::swap(&mut scratch.a, &mut scratch.b);
        }
        Ok([scratch.a[0], scratch.a[1]])
    }

    /// The same decision through candle (reference for tests and the benchmark).
    pub fn predict_candle(&self, raw: &[f32]) -> Result<[f32; 2], ModelError> {
        let mut x = raw.to_vec();
        self.normalise(&mut x);
        let t = Tensor::from_vec(x, (1, raw.len()), &Device::Cpu)?;
        let y = self.forward(&t)?.flatten_all()?.to_vec1::<f32>()?;
        Ok([y[0], y[1]])
    }

    /// Named tensors (for saving or continuing training).
    pub fn tensors(&self) -> HashMap<String, Tensor> {
        let mut out = HashMap::new();
        for (k, l) in self.layers.iter().enumerate() {
            out.insert(format!("lin{}.weight", k + 1), l.weight().clone());
            if let Some(b) = l.bias() {
                out.insert(format!("lin{}.bias", k + 1), b.clone());
            }
        }
        out
    }

    /// The safetensors bytes of this model, metadata included.
    pub fn to_bytes(&self) -> Result<Vec<u8>, ModelError> {
        let meta = serde_json::to_string(&self.meta).map_err(|e| ModelError::Meta(e.to_string()))?;
        Ok(tensor_file::encode(&self.tensors(), META_KEY, meta)?)
    }

    /// Reads a model written by [`IlNet::to_bytes`]; `origin` names the source in errors.
    pub fn from_bytes(bytes: &[u8], origin: &str) -> Result<Self, ModelError> {
        let (meta_json, tensors) = tensor_file::decode(
            bytes,
            origin,
            META_KEY,
            "not a dpoom MORP-IL model; import PyTorch files with `dpoom policy import`",
        )?;
        let meta: ModelMeta = serde_json::from_str(&meta_json)
            .map_err(|e| ModelError::Meta(format!("{origin}: `{META_KEY}` is not valid: {e}")))?;
        Self::from_tensors(meta, &tensors)
    }
}

/// Dot product with eight independent partial sums, so the compiler can keep them in one SIMD
/// register: a single running sum is a chain of dependent additions (latency-bound, several
/// times slower for a 144-wide row).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    acc.iter().sum::<f32>() + tail
}

/// Reusable buffers for [`IlNet::predict`].
#[derive(Debug, Clone, Default)]
pub struct PredictScratch {
    a: Vec<f32>,
    b: Vec<f32>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_meta() -> ModelMeta {
        ModelMeta::original_shape(LayoutSpec::native(2, 3), "test")
    }

    #[test]
    fn original_shape_matches_the_paper_network() {
        let meta = ModelMeta::original_shape(LayoutSpec::original(4), "x");
        assert_eq!(
            meta.layer_dims(),
            vec![(48, 48), (48, 96), (96, 144), (144, 48), (48, 2)]
        );
    }

    #[test]
    fn plain_and_candle_paths_agree_and_bytes_round_trip() {
        let meta = small_meta();
        let mut meta_n = meta.clone();
        meta_n.input_mean = (0..16).map(|i| i as f32 * 0.1).collect();
        meta_n.input_std = (0..16).map(|i| 1.0 + i as f32 * 0.05).collect();
        let net = IlNet::from_tensors(meta_n, &IlNet::init_tensors(&meta, 7).unwrap()).unwrap();
        let x: Vec<f32> = (0..16).map(|i| (i as f32 * 0.37).sin()).collect();
        let mut s = PredictScratch::default();
        let a = net.predict(&x, &mut s).unwrap();
        let b = net.predict_candle(&x).unwrap();
        assert!(
            (a[0] - b[0]).abs() < 1e-5 && (a[1] - b[1]).abs() < 1e-5,
            "{a:?} vs {b:?}"
        );
        let back = IlNet::from_bytes(&net.to_bytes().unwrap(), "mem").unwrap();
        assert_eq!(back.meta(), net.meta());
        assert_eq!(back.predict(&x, &mut s).unwrap(), a);
        assert!(net.predict(&x[..15], &mut s).is_err());
    }

    #[test]
    fn init_is_reproducible_from_the_seed() {
        let meta = small_meta();
        let a = IlNet::from_tensors(meta.clone(), &IlNet::init_tensors(&meta, 3).unwrap()).unwrap();
        let b = IlNet::from_tensors(meta.clone(), &IlNet::init_tensors(&meta, 3).unwrap()).unwrap();
        let c = IlNet::from_tensors(meta.clone(), &IlNet::init_tensors(&meta, 4).unwrap()).unwrap();
        let x = vec![0.5; 16];
        let mut s = PredictScratch::default();
        assert_eq!(a.predict(&x, &mut s).unwrap(), b.predict(&x, &mut s).unwrap());
        assert_ne!(a.predict(&x, &mut s).unwrap(), c.predict(&x, &mut s).unwrap());
    }

    #[test]
    fn bad_files_and_shapes_are_refused_with_the_reason() {
        let meta = small_meta();
        let mut t = IlNet::init_tensors(&meta, 1).unwrap();
        t.insert(
            "lin2.weight".into(),
            Tensor::zeros((3, 3), DType::F32, &Device::Cpu).unwrap(),
        );
        let e = IlNet::from_tensors(meta.clone(), &t).unwrap_err().to_string();
        assert!(e.contains("lin2.weight") && e.contains("shape"), "{e}");
        let mut t = IlNet::init_tensors(&meta, 1).unwrap();
        t.remove("lin5.bias");
        assert!(IlNet::from_tensors(meta.clone(), &t)
            .unwrap_err()
            .to_string()
            .contains("lin5.bias"));
        let e = IlNet::from_bytes(b"garbage", "x.safetensors").unwrap_err().to_string();
        assert!(e.contains("x.safetensors"), "{e}");
        let mut bad = meta.clone();
        bad.input_std[0] = 0.0;
        let e = IlNet::from_tensors(bad, &IlNet::init_tensors(&meta, 1).unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("input_std"), "{e}");
        // A safetensors file without our metadata.
        let plain = safetensors::serialize(
            vec![(
                "a",
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![1], &[0u8; 4]).unwrap(),
            )],
            None,
        )
        .unwrap();
        let e = IlNet::from_bytes(&plain, "p.safetensors").unwrap_err().to_string();
        assert!(e.contains("dpoom.il"), "{e}");
    }
}
