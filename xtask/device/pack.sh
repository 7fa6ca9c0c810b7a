#!/usr/bin/env bash
# Here, before a session's device run: builds the engine and the GPU-against-twin tests in
# release mode and packs them, with the Open3D fixtures the tests read (under their own
# licence: packed for the run, never committed), into .device/ (git-ignored), and fetches
# the Vulkan loader into .gl/ once (the device machine has the NVIDIA driver but no
# loader). Then: run `bash xtask/device/check.sh` there, carrying .device and .gl.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$PWD

# The test binaries that compare a WGSL stage with its CPU twin or a reference fixture,
# as <crate>_<test> (two crates have a `graph` test; the root package is `lfluids`).
tests=(nn_cconv_gpu_vs_cpu nn_backward_gpu nn_gemm_dense nn_dense_backward nn_fixtures
  nn_ascc nn_graph grid_search grid_sort grid_scan grid_transpose sph_gpu_stages
  sph_rest_column_gpu train_graph lfluids_dlf_rollout lfluids_train_step lfluids_loss
  lfluids_dmcf lfluids_gns render_twin nn_position_grads train_gns_train train_dmcf_train
  lfluids_boundary_guard interaction_gpu_twin train_diff_rollout train_diff_gns
  train_diff_dmcf train_parallel)

cargo build --release -p lf-cli
stage=$(mktemp -d)
mkdir -p "$stage/bin" "$stage/tests" "$stage/shared/fixtures"
cp target/release/lf "$stage/bin/"
cargo test --release --workspace --no-run --message-format=json 2>/dev/null |
  jq -r 'select(.reason == "compiler-artifact" and .target.kind == ["test"] and .executable != null)
         | "\(.target.name) \(.target.src_path) \(.executable)"' |
  while read -r name src exe; do
    crate=lfluids
    case "$src" in "$root"/crates/*) crate=$(echo "${src#"$root"/crates/}" | cut -d/ -f1) ;; esac
    for t in "${tests[@]}"; do
      if [ "${crate}_$name" = "$t" ]; then cp "$exe" "$stage/tests/$t"; fi
    done
  done
missing=()
for t in "${tests[@]}"; do [ -f "$stage/tests/$t" ] || missing+=("$t"); done
if [ ${#missing[@]} -gt 0 ]; then
  echo "pack.sh: test binaries not found: ${missing[*]}" >&2
  exit 1
fi
strip "$stage"/bin/* "$stage"/tests/*
cp -r "$root/../shared/fixtures/dlf" "$root/../shared/fixtures/dmcf" "$stage/shared/fixtures/"
# The binaries find the assets and fixtures by the paths they were built at.
echo "$root" >"$stage/build_root"
mkdir -p .device
tar -cJf .device/bundle.txz.tmp -C "$stage" bin tests shared build_root
mv .device/bundle.txz.tmp .device/bundle.txz
rm -rf "$stage"

if ! ls .gl/*.deb >/dev/null 2>&1; then
  lists=$(mktemp -d)
  mkdir -p .gl "$lists/partial"
  o="-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=$lists"
  # shellcheck disable=SC2086
  apt-get $o update -q
  # shellcheck disable=SC2086
  (cd .gl && apt-get $o download libvulkan1)
fi
du -sh .device/bundle.txz .gl
echo "pack.sh: ready; on the device: bash xtask/device/check.sh (carry .device and .gl)"
