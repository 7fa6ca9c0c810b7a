#!/bin/bash
# Makes the Python venv that runs LagrangeBench's GNS (PyPI lagrangebench 0.2.0, JAX on
# the CPU): ./setup.sh [VENV_DIR] (default: peers/gns/.venv, git-ignored).
#
# lagrangebench 0.2.0 declares Requires-Python <=3.11 (so pip on 3.11.7 offers only 0.0.1)
# and pins torch 2.3.1+cpu, wandb, pyvista, ott-jax... for its trainer and data loaders.
# gns_reference.py loads only the model, its MLP helper, the feature transform and the
# case set-up, so lagrangebench goes in without its dependencies and the modules those
# parts import go in by name (torch is stubbed by the script: lagrangebench.utils imports
# it only to seed its data loaders).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
venv=${1:-$here/.venv}
if [ -e "$venv" ]; then
  [ -f "$venv/pyvenv.cfg" ] || { echo "$venv exists and is not a venv" >&2; exit 1; }
  rm -rf "$venv"
fi
python3.11 -m venv "$venv"
pip="$venv/bin/pip"
"$pip" install -q --upgrade pip
"$pip" install -q --no-deps --ignore-requires-python lagrangebench==0.2.0
"$pip" install -q "jax[cpu]==0.4.29" jaxlib==0.4.29 "numpy<2" "scipy<1.14" \
  "dm-haiku==0.0.12" jraph==0.0.6.dev0 e3nn-jax==0.20.3 optax==0.1.7 absl-py omegaconf \
  cloudpickle safetensors
# jax-sph (same Requires-Python) for its copy of jax_md (space, partition, dataclasses),
# which is all LagrangeBench imports of it; its other pins (pyvista, pandas) are not needed.
"$pip" install -q --no-deps --ignore-requires-python jax-sph==0.0.3
"$venv/bin/python" -c "import jax, haiku, jraph, e3nn_jax; print('jax', jax.__version__, 'haiku', haiku.__version__)"
echo "ready: $venv/bin/python $here/gns_reference.py"
