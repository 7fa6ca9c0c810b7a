#!/usr/bin/env bash
# On the device machine (a real GPU; see xtask/device/pack.sh, run here first): the
# checks that need one, in one run. Prints and writes to $OUT/check.log:
# - the adapters, then the network step on the example scene and on 100,000 fluid
#   particles (issue 2's target: under 20 ms), with each stage's time;
# - the training sample (the paper's two-step unroll, forward and backward);
# - the GPU DFSPH on the example scene and on 100,000 particles (issue 3's target: faster
#   than real time at dt 0.001);
# - one step of DMCF's published network on the example scene;
# - every packed GPU-against-twin and reference-fixture test on that adapter (CConv,
#   DMCF, GNS, the graph and grid stages, DFSPH, the renderer).
# QUICK=1 shrinks the sizes and lists most tests instead of running them: a dry run of
# the plumbing on the software adapter.
set -uo pipefail
cd "$(dirname "$0")/../.."
for f in .gl/*.deb; do [ -f "$f" ] && dpkg -x "$f" /; done
ldconfig 2>/dev/null || true
icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
[ -f "$icd" ] && export VK_DRIVER_FILES=$icd
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-/tmp} LF_ADAPTER=${LF_ADAPTER:-gpu}
out=${OUT:-/tmp/lf-device-check}
mkdir -p "$out"
dev=$(mktemp -d)
trap 'rm -rf "$dev"' EXIT
tar -xJf .device/bundle.txz -C "$dev"
# The binaries read the assets and fixtures where they were built: the checkout at
# build_root, the fixtures beside it in ../shared.
build=$(cat "$dev/build_root")
mkdir -p "$(dirname "$build")"
[ -e "$build" ] || ln -s "$PWD" "$build"
[ -e "$(dirname "$build")/shared" ] || ln -s "$dev/shared" "$(dirname "$build")/shared"
log() {
  echo "== $*" | tee -a "$out/check.log"
  "$@" 2>&1 | tee -a "$out/check.log"
  echo "== exit ${PIPESTATUS[0]}" | tee -a "$out/check.log"
}
lf=$dev/bin/lf
if [ "${QUICK:-0}" = 1 ]; then
  large=2000 sph_seconds=0.002 big_seconds=0.001 steps=2
else
  large=100000 sph_seconds=1 big_seconds=0.5 steps=10
fi
log "$lf" adapters
log "$lf" bench --steps "$steps" --no-containers --large "$large" --profile
log "$lf" bench --train --steps 3 --profile
log "$lf" bench --model "$dev/shared/fixtures/dmcf/dmcf_liquid3d.safetensors" --steps 3
log "$lf" bench-sph --solvers gpu --seconds "$sph_seconds"
log "$lf" bench-sph --solvers gpu --scene assets/scenes/dam_break_100k.json --seconds "$big_seconds"
for t in "$dev"/tests/*; do
  if [ "${QUICK:-0}" = 1 ] && [ "$(basename "$t")" != nn_fixtures ]; then
    log "$t" --list
  else
    log "$t" --test-threads 4
  fi
done
grep -E "^== exit [^0]" "$out/check.log" && echo "some checks failed" || echo "every check passed"
