//! Shared by the integration tests: the adapter and the shared fixtures beside the checkout.
#![allow(dead_code)]

use std::path::PathBuf;

use lfluids::gpu::{AdapterChoice, Gpu};

/// `../shared/fixtures/dlf/<name>` relative to the workspace root.
pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/fixtures/dlf")
        .join(name)
}

pub fn gpu() -> Gpu {
    let gpu = Gpu::new(&AdapterChoice::resolve(None))
        .expect("a wgpu adapter (install mesa-vulkan-drivers)");
    eprintln!("adapter: {}", gpu.describe());
    gpu
}
