//! Shared by the integration tests: the adapter (`lf-test-support`) and the shared fixtures
//! beside the checkout.
#![allow(dead_code)]

use std::path::PathBuf;

pub use lf_test_support::gpu;

/// `../shared/fixtures/dlf/<name>` relative to the workspace root (or under `$LF_SHARED`),
/// for a test that starts with `require_shared!` on it (skipped, saying so, without it).
pub fn fixture(name: &str) -> PathBuf {
    lf_test_support::shared_path("fixtures/dlf").join(name)
}
