//! Paths of the shared reference data (the original implementations' fixtures, under
//! their own licences): `$LF_SHARED`, else `shared/` beside the project's root.

use std::path::PathBuf;

use crate::workspace_path;

pub fn shared(rel: &str) -> PathBuf {
    match std::env::var_os("LF_SHARED") {
        Some(dir) => PathBuf::from(dir).join(rel),
        None => workspace_path("../shared").join(rel),
    }
}

pub fn pretrained() -> PathBuf {
    shared("fixtures/dlf/dlf_pretrained.safetensors")
}

pub fn rollout_full() -> PathBuf {
    shared("fixtures/dlf/dlf_rollout_full.safetensors")
}
