#!/usr/bin/env bash
# Here, before a session's device run: builds the engine and the GPU-against-twin tests in
# release mode and packs them, with the Open3D fixtures the tests read (under their own
# licence: packed for the run, never committed), into .device/ (git-ignored), and fetches
# the Vulkan loader into .gl/ once (the device machine has the NVIDIA driver but no
# loader). Then: run `bash xtask/device/check.sh` there, carrying .device and .gl.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$PWD

# The test binaries that compare a WGSL stage with its CPU twin or an Open3D fixture.
tests=(cconv_gpu_vs_cpu backward_gpu gemm_dense dense_backward fixtures search sort scan
  transpose gpu_stages rest_column_gpu graph dlf_rollout train_step loss)

cargo build --release -p lf-cli
stage=$(mktemp -d)
mkdir -p "$stage/bin" "$stage/tests" "$stage/shared/fixtures"
cp target/release/lf "$stage/bin/"
cargo test --release --workspace --no-run --message-format=json 2>/dev/null |
  jq -r 'select(.reason == "compiler-artifact" and .target.kind == ["test"] and .executable != null)
         | "\(.target.name) \(.executable)"' |
  while read -r name exe; do
    for t in "${tests[@]}"; do
      if [ "$name" = "$t" ]; then cp "$exe" "$stage/tests/$name"; fi
    done
  done
missing=()
for t in "${tests[@]}"; do [ -f "$stage/tests/$t" ] || missing+=("$t"); done
if [ ${#missing[@]} -gt 0 ]; then
  echo "pack.sh: test binaries not found: ${missing[*]}" >&2
  exit 1
fi
strip "$stage"/bin/* "$stage"/tests/*
cp -r "$root/../shared/fixtures/dlf" "$stage/shared/fixtures/"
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
