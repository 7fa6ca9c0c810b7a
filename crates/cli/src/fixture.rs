//! Paths of the shared reference data beside the checkout.

use std::path::PathBuf;

use crate::workspace_path;

pub fn shared(rel: &str) -> PathBuf {
    workspace_path("../shared").join(rel)
}

pub fn pretrained() -> PathBuf {
    shared("fixtures/dlf/dlf_pretrained.safetensors")
}

pub fn rollout_full() -> PathBuf {
    shared("fixtures/dlf/dlf_rollout_full.safetensors")
}
