//! The CADRL and SARL value networks (CrowdNav's `cadrl.py` and `sarl.py`) in candle, for
//! both training (the parameters are `Var`s, so autograd reaches them) and decisions.
//!
//! - **CADRL**: an MLP over one rotated joint state, 13 -> 150 -> 100 -> 100 -> 1 (ReLU between
//!   layers). With several humans the crowd's value is the minimum over the humans (CrowdNav's
//!   `predict`: the most dangerous one decides).
//! - **SARL**: per human, `e = mlp1(joint)` (13 -> 150 -> 100, ReLU after both) and
//!   `h = mlp2(e)` (100 -> 100 -> 50); attention scores `attention([e, mean(e)])`
//!   (200 -> 100 -> 100 -> 1), softmax over the humans; the crowd feature is the weighted sum
//!   of `h`; the value is `mlp3([self state (6), feature (50)])` (56 -> 150 -> 100 -> 100 -> 1).
//!
//! Inputs are `[batch, humans, 13]` rotated joint states ([`super::rotate`]), unnormalised as
//! in CrowdNav. Files are safetensors (see [`crate::nav::policy::tensor_file`]) with
//! [`ValueMeta`] under `dpoom.value`; tensors are `{part}.{layer}.weight|bias` with PyTorch's
//! `[out, in]` weights.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor, Var, D};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::{JOINT_DIM, SELF_DIM};
use crate::nav::policy::tensor_file::{self, TensorFileError};

/// The metadata key of value-network files.
pub const META_KEY: &str = "dpoom.value";
/// Version of the metadata format.
pub const FORMAT_VERSION: u32 = 1;

/// Which network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    Cadrl,
    Sarl,
}

impl Kind {
    pub fn parse(s: &str) -> Result<Self, NetError> {
        match s {
            "cadrl" => Ok(Kind::Cadrl),
            "sarl" => Ok(Kind::Sarl),
            other => Err(NetError::Meta(format!(
                "unknown value network `{other}` (known: cadrl, sarl)"
            ))),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Kind::Cadrl => "cadrl",
            Kind::Sarl => "sarl",
        }
    }

    /// The parts and their layer widths (input first), and whether the last layer has a ReLU.
    pub fn parts(self) -> Vec<(&'static str, Vec<usize>, bool)> {
        match self {
            Kind::Cadrl => vec![("value", vec![JOINT_DIM, 150, 100, 100, 1], false)],
            Kind::Sarl => vec![
                ("mlp1", vec![JOINT_DIM, 150, 100], true),
                ("mlp2", vec![100, 100, 50], false),
                ("attention", vec![200, 100, 100, 1], false),
                ("mlp3", vec![SELF_DIM + 50, 150, 100, 100, 1], false),
            ],
        }
    }
}

/// What a value-network file says about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValueMeta {
    pub format_version: u32,
    pub kind: Kind,
    /// The action space it was trained with (holonomic velocities or unicycle rotations).
    pub holonomic: bool,
    /// The robot's preferred speed in training, m/s (the action space's top speed).
    pub v_pref_mps: f64,
    /// How the weights were made (command, episodes, seed, commit).
    pub source: String,
}

impl ValueMeta {
    /// A network for CrowdNav's training robot: holonomic, preferred speed 1 m/s.
    pub fn crowdnav(kind: Kind, source: &str) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            kind,
            holonomic: true,
            v_pref_mps: 1.0,
            source: source.to_string(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum NetError {
    #[error("value network metadata: {0}")]
    Meta(String),
    #[error("value network tensor `{name}`: {detail}")]
    Tensor { name: String, detail: String },
    #[error("value network input: {0}")]
    Input(String),
    #[error("value network file: {0}")]
    Format(String),
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
}

impl From<TensorFileError> for NetError {
    fn from(e: TensorFileError) -> Self {
        match e {
            TensorFileError::Format(m) => NetError::Format(m),
            TensorFileError::Tensor { name, detail } => NetError::Tensor { name, detail },
            TensorFileError::Candle(c) => NetError::Candle(c),
        }
    }
}

/// One MLP: `(weight [out, in], bias [out])` per layer.
#[derive(Debug, Clone)]
struct Mlp {
    layers: Vec<(Var, Var)>,
    last_relu: bool,
}

impl Mlp {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = x.clone();
        let last = self.layers.len() - 1;
        for (k, (w, b)) in self.layers.iter().enumerate() {
            h = h.matmul(&w.as_tensor().t()?)?.broadcast_add(b.as_tensor())?;
            if k < last || self.last_relu {
                h = h.relu()?;
            }
        }
        Ok(h)
    }
}

impl Mlp {
    /// SARL's attention scores `mlp([e_i, mean_j e_j])` for `b` crowds of `n` embeddings
    /// `e` (`[b*n, 100]`) -> `[b, n]`. The first layer's weight `[100, 200]` is applied as its
    /// two halves: the embedding half per human, the mean half once per crowd and broadcast.
    /// The same sums as multiplying the concatenation, in a sixth fewer multiply-adds and
    /// without building the `[b*n, 200]` input.
    fn forward_attention(&self, e: &Tensor, b: usize, n: usize) -> candle_core::Result<Tensor> {
        let (w, bias) = &self.layers[0];
        let w = w.as_tensor();
        let dim = e.dim(1)?;
        let global = e.reshape((b, n, dim))?.mean(1)?; // [b, dim]
        let per_human = e.matmul(&w.narrow(1, 0, dim)?.t()?)?; // [b*n, out]
        let per_crowd = global
            .matmul(&w.narrow(1, dim, dim)?.t()?)?
            .broadcast_add(bias.as_tensor())?; // [b, out]
        let out = per_human.dim(1)?;
        let mut h = per_human
            .reshape((b, n, out))?
            .broadcast_add(&per_crowd.unsqueeze(1)?)?
            .reshape((b * n, out))?;
        let last = self.layers.len() - 1;
        if last > 0 || self.last_relu {
            h = h.relu()?;
        }
        for (k, (w, b)) in self.layers.iter().enumerate().skip(1) {
            h = h.matmul(&w.as_tensor().t()?)?.broadcast_add(b.as_tensor())?;
            if k < last || self.last_relu {
                h = h.relu()?;
            }
        }
        h.reshape((b, n))
    }
}

/// A CADRL or SARL value network with its metadata.
#[derive(Debug, Clone)]
pub struct ValueNet {
    meta: ValueMeta,
    /// In the order of [`Kind::parts`].
    parts: Vec<Mlp>,
}

impl ValueNet {
    /// A fresh network (PyTorch's default `Linear` init: uniform in +-1/sqrt(fan_in)),
    /// reproducible from `seed`.
    pub fn init(meta: ValueMeta, seed: u64) -> Result<Self, NetError> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut tensors = HashMap::new();
        for (name, dims, _) in meta.kind.parts() {
            for (k, w) in dims.windows(2).enumerate() {
                let (inp, out) = (w[0], w[1]);
                let bound = 1.0 / (inp as f32).sqrt();
                let wv: Vec<f32> = (0..inp * out).map(|_| rng.random_range(-bound..bound)).collect();
                let bv: Vec<f32> = (0..out).map(|_| rng.random_range(-bound..bound)).collect();
                tensors.insert(
                    format!("{name}.{k}.weight"),
                    Tensor::from_vec(wv, (out, inp), &Device::Cpu)?,
                );
                tensors.insert(format!("{name}.{k}.bias"), Tensor::from_vec(bv, out, &Device::Cpu)?);
            }
        }
        Self::from_tensors(meta, &tensors)
    }

    /// Builds the network from named tensors, checking every name and shape.
    pub fn from_tensors(meta: ValueMeta, tensors: &HashMap<String, Tensor>) -> Result<Self, NetError> {
        if meta.format_version != FORMAT_VERSION {
            return Err(NetError::Meta(format!(
                "format_version {} (this build reads {FORMAT_VERSION})",
                meta.format_version
            )));
        }
        if !(meta.v_pref_mps.is_finite() && meta.v_pref_mps > 0.0) {
            return Err(NetError::Meta(format!(
                "v_pref_mps {} must be positive",
                meta.v_pref_mps
            )));
        }
        let mut expected = 0;
        let mut parts = Vec::new();
        for (name, dims, last_relu) in meta.kind.parts() {
            let mut layers = Vec::new();
            for (k, w) in dims.windows(2).enumerate() {
                let get = |suffix: &str, shape: &[usize]| -> Result<Var, NetError> {
                    let n = format!("{name}.{k}.{suffix}");
                    let t = tensors.get(&n).ok_or_else(|| NetError::Tensor {
                        name: n.clone(),
                        detail: format!("missing (a {} network needs it)", meta.kind.name()),
                    })?;
                    if t.dims() != shape {
                        return Err(NetError::Tensor {
                            name: n,
                            detail: format!("shape {:?}, a {} network needs {shape:?}", t.dims(), meta.kind.name()),
                        });
                    }
                    let v = t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
                    if let Some(bad) = v.iter().find(|x| !x.is_finite()) {
                        return Err(NetError::Tensor {
                            name: n,
                            detail: format!("holds the non-finite value {bad}"),
                        });
                    }
                    Ok(Var::from_tensor(&Tensor::from_vec(v, shape, &Device::Cpu)?)?)
                };
                layers.push((get("weight", &[w[1], w[0]])?, get("bias", &[w[1]])?));
                expected += 2;
            }
            parts.push(Mlp { layers, last_relu });
        }
        if tensors.len() != expected {
            let known: Vec<String> = Self::tensor_names(meta.kind);
            if let Some(extra) = tensors.keys().find(|n| !known.contains(n)) {
                return Err(NetError::Tensor {
                    name: extra.clone(),
                    detail: format!("not part of a {} network", meta.kind.name()),
                });
            }
        }
        Ok(Self { meta, parts })
    }

    fn tensor_names(kind: Kind) -> Vec<String> {
        kind.parts()
            .into_iter()
            .flat_map(|(name, dims, _)| {
                (0..dims.len() - 1).flat_map(move |k| [format!("{name}.{k}.weight"), format!("{name}.{k}.bias")])
            })
            .collect()
    }

    pub fn meta(&self) -> &ValueMeta {
        &self.meta
    }

    pub fn meta_mut(&mut self) -> &mut ValueMeta {
        &mut self.meta
    }

    /// Every trainable parameter (for the optimiser).
    pub fn vars(&self) -> Vec<Var> {
        self.parts
            .iter()
            .flat_map(|m| m.layers.iter().flat_map(|(w, b)| [w.clone(), b.clone()]))
            .collect()
    }

    /// An independent copy (the target network of DQN-style training); `Clone` shares the
    /// parameters.
    pub fn deep_copy(&self) -> Result<Self, NetError> {
        Self::from_tensors(self.meta.clone(), &self.tensors())
    }

    /// Copies `other`'s parameters into this network's (same kind).
    pub fn load_from(&self, other: &ValueNet) -> Result<(), NetError> {
        if other.meta.kind != self.meta.kind {
            return Err(NetError::Meta("cannot copy between network kinds".into()));
        }
        for (a, b) in self.vars().iter().zip(other.vars()) {
            a.set(&b.as_tensor().copy()?)?;
        }
        Ok(())
    }

    /// The named tensors (a snapshot).
    pub fn tensors(&self) -> HashMap<String, Tensor> {
        let mut out = HashMap::new();
        for ((name, _, _), m) in self.meta.kind.parts().into_iter().zip(&self.parts) {
            for (k, (w, b)) in m.layers.iter().enumerate() {
                out.insert(format!("{name}.{k}.weight"), w.as_tensor().clone());
                out.insert(format!("{name}.{k}.bias"), b.as_tensor().clone());
            }
        }
        out
    }

    /// The values of a batch of crowds `[batch, humans, 13]` -> `[batch]` (differentiable).
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (b, n, d) = x.dims3()?;
        match self.meta.kind {
            Kind::Cadrl => {
                let v = self.parts[0].forward(&x.reshape((b * n, d))?)?;
                v.reshape((b, n))?.min(D::Minus1)
            }
            Kind::Sarl => {
                let flat = x.reshape((b * n, d))?;
                let e = self.parts[0].forward(&flat)?; // [b*n, 100]
                let h = self.parts[1].forward(&e)?; // [b*n, 50]
                let scores = self.parts[2].forward_attention(&e, b, n)?; // [b, n]
                let weights = candle_nn::ops::softmax(&scores, D::Minus1)?; // [b, n]
                let feature = h.reshape((b, n, 50))?.broadcast_mul(&weights.unsqueeze(2)?)?.sum(1)?; // [b, 50]
                let self_state = x.narrow(1, 0, 1)?.narrow(2, 0, SELF_DIM)?.reshape((b, SELF_DIM))?;
                let joint = Tensor::cat(&[&self_state, &feature], 1)?;
                self.parts[3].forward(&joint)?.reshape(b)
            }
        }
    }

    /// The values of `batch` crowds of `humans` rotated joint states each, flat row-major.
    pub fn values(&self, flat: &[f32], batch: usize, humans: usize) -> Result<Vec<f32>, NetError> {
        if humans == 0 || batch == 0 || flat.len() != batch * humans * JOINT_DIM {
            return Err(NetError::Input(format!(
                "{} values for {batch} crowds of {humans} humans (need {} and at least one human)",
                flat.len(),
                batch * humans * JOINT_DIM
            )));
        }
        if let Some(bad) = flat.iter().find(|v| !v.is_finite()) {
            return Err(NetError::Input(format!("non-finite joint state value {bad}")));
        }
        let x = Tensor::from_slice(flat, (batch, humans, JOINT_DIM), &Device::Cpu)?;
        Ok(self.forward(&x)?.to_vec1::<f32>()?)
    }

    /// The safetensors bytes, metadata included.
    pub fn to_bytes(&self) -> Result<Vec<u8>, NetError> {
        let meta = serde_json::to_string(&self.meta).map_err(|e| NetError::Meta(e.to_string()))?;
        Ok(tensor_file::encode(&self.tensors(), META_KEY, meta)?)
    }

    /// Reads a network written by [`ValueNet::to_bytes`]; `origin` names the source in errors.
    pub fn from_bytes(bytes: &[u8], origin: &str) -> Result<Self, NetError> {
        let (meta_json, tensors) = tensor_file::decode(
            bytes,
            origin,
            META_KEY,
            "not a dpoom CADRL/SARL model; train one with `dpoom train-rl`",
        )?;
        let meta: ValueMeta = serde_json::from_str(&meta_json)
            .map_err(|e| NetError::Meta(format!("{origin}: `{META_KEY}` is not valid: {e}")))?;
        Self::from_tensors(meta, &tensors)
    }
}
