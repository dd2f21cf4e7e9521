//! The safetensors file format every dpoom network uses: named f32 tensors plus one metadata
//! entry (JSON under a key of the model family, e.g. `dpoom.il`, `dpoom.value`) that says how to
//! feed the network. Bytes in, bytes out; the file edges are in `app`.

use std::collections::HashMap;

use candle_core::{Device, Tensor};

#[derive(Debug, thiserror::Error)]
pub enum TensorFileError {
    #[error("{0}")]
    Format(String),
    #[error("tensor `{name}`: {detail}")]
    Tensor { name: String, detail: String },
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
}

/// The safetensors bytes of `tensors` (sorted by name) with `meta_json` under `meta_key`.
pub fn encode(
    tensors: &HashMap<String, Tensor>,
    meta_key: &str,
    meta_json: String,
) -> Result<Vec<u8>, TensorFileError> {
    let mut raw: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for (name, t) in tensors {
        let v = t.flatten_all()?.to_vec1::<f32>()?;
        let bytes: Vec<u8> = v.iter().flat_map(|f| f.to_le_bytes()).collect();
        raw.push((name.clone(), t.dims().to_vec(), bytes));
    }
    raw.sort_by(|a, b| a.0.cmp(&b.0));
    let views = raw
        .iter()
        .map(|(n, shape, bytes)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), bytes).map(|v| (n.clone(), v))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| TensorFileError::Format(e.to_string()))?;
    let info = HashMap::from([(meta_key.to_string(), meta_json)]);
    safetensors::serialize(views, Some(info)).map_err(|e| TensorFileError::Format(e.to_string()))
}

/// The metadata JSON under `meta_key` and the f32 tensors of a safetensors file. `origin`
/// names the source in errors; `missing_hint` says what a file without the key probably is.
pub fn decode(
    bytes: &[u8],
    origin: &str,
    meta_key: &str,
    missing_hint: &str,
) -> Result<(String, HashMap<String, Tensor>), TensorFileError> {
    let st = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| TensorFileError::Format(format!("{origin} is not a safetensors file: {e}")))?;
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| TensorFileError::Format(format!("{origin}: {e}")))?;
    let meta_json = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get(meta_key))
        .ok_or_else(|| TensorFileError::Format(format!("{origin} has no `{meta_key}` metadata ({missing_hint})")))?
        .clone();
    let mut tensors = HashMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(TensorFileError::Tensor {
                name,
                detail: format!("dtype {:?}, expected F32", view.dtype()),
            });
        }
        let v: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        tensors.insert(name, Tensor::from_vec(v, view.shape(), &Device::Cpu)?);
    }
    Ok((meta_json, tensors))
}
