//! The checkpoint file every network's trainer writes: one safetensors file with every
//! parameter by name (so a checkpoint is also a model file), the Adam moments `adam.m`,
//! `adam.v` (flat, in the network's parameter order), the run's settings as u64 words in
//! `checkpoint.state` (what each word means is the trainer's), and the model file's one
//! metadata entry. Written to a temporary name and renamed, so a kill leaves the previous
//! one intact.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::TensorView;

use crate::{AdamState, TrainError};

/// The tensor of the run's settings.
pub const STATE: &str = "checkpoint.state";

fn f32s<'a>(name: &str, shape: Vec<usize>, data: &'a [f32]) -> (String, TensorView<'a>) {
    let v = TensorView::new(safetensors::Dtype::F32, shape, bytemuck::cast_slice(data))
        .expect("shape matches data");
    (name.to_string(), v)
}

/// Writes `params` (name, shape, values), the Adam state and `state` with `metadata`.
pub fn write(
    path: &Path,
    params: &[(String, Vec<usize>, &[f32])],
    adam: &AdamState,
    state: &[u64],
    metadata: HashMap<String, String>,
) -> Result<(), TrainError> {
    let bytes = serialize(params, adam, state, metadata)?;
    Ok(lf_data::atomic::write(path, &bytes)?)
}

/// The bytes [`write`] writes (a data-parallel run sends them from rank 0 to the others).
pub fn serialize(
    params: &[(String, Vec<usize>, &[f32])],
    adam: &AdamState,
    state: &[u64],
    metadata: HashMap<String, String>,
) -> Result<Vec<u8>, TrainError> {
    let mut views: Vec<(String, TensorView<'_>)> = params
        .iter()
        .map(|(n, s, d)| f32s(n, s.clone(), d))
        .collect();
    views.push(f32s("adam.m", vec![adam.m.len()], &adam.m));
    views.push(f32s("adam.v", vec![adam.v.len()], &adam.v));
    let sv = TensorView::new(
        safetensors::Dtype::U64,
        vec![state.len()],
        bytemuck::cast_slice(state),
    )
    .expect("shape matches data");
    views.push((STATE.to_string(), sv));
    safetensors::serialize(views, Some(metadata)).map_err(TrainError::Serialize)
}

/// What [`read_state`] gives: the Adam moments `m`, `v` and the state words.
pub type SavedState = (Vec<f32>, Vec<f32>, Vec<u64>);

/// The optimiser's part of a checkpoint: the Adam moments of `n` parameters (their step
/// is the trainer's state word) and the state words, whose count must be one of `lens`.
pub fn read_state(
    bytes: &[u8],
    path: &Path,
    n: usize,
    lens: &[usize],
) -> Result<SavedState, TrainError> {
    let st =
        safetensors::SafeTensors::deserialize(bytes).map_err(|source| TrainError::Safetensors {
            path: path.to_owned(),
            source,
        })?;
    let tensor = |name: &str, dtype, lens: &[usize]| -> Result<&[u8], TrainError> {
        let t = st.tensor(name).map_err(|_| TrainError::MissingTensor {
            path: path.to_owned(),
            name: name.to_owned(),
        })?;
        if t.dtype() != dtype || !lens.iter().any(|&l| t.shape() == [l]) {
            return Err(TrainError::Tensor {
                path: path.to_owned(),
                name: name.to_owned(),
                expected: format!(
                    "expected {dtype:?} {lens:?}, found {:?} {:?}",
                    t.dtype(),
                    t.shape()
                ),
            });
        }
        Ok(t.data())
    };
    let f32s_of = |name| -> Result<Vec<f32>, TrainError> {
        Ok(bytemuck::pod_collect_to_vec(tensor(
            name,
            safetensors::Dtype::F32,
            &[n],
        )?))
    };
    let (m, v) = (f32s_of("adam.m")?, f32s_of("adam.v")?);
    let s = bytemuck::pod_collect_to_vec(tensor(STATE, safetensors::Dtype::U64, lens)?);
    Ok((m, v, s))
}
