#!/usr/bin/env bash
# The vectorised MPC on a GPU machine: MPC steps per second for 1 to 256 instances in one program against the
# host MPC (Clarabel) one by one, and the jitted SQP step batched. Not needed by the tests.
#
#     bash benchmarks/gpu_mpc.sh [MODEL.h5 ...]    # default: one LSS-NL model identified on the machine
#
# Needs jbc installed with a CUDA jax (pip install -e ".[bench]" "jax[cuda12]"); refuses to run on a CPU
# backend, so that its figures are a GPU's. Prints markdown tables for BENCHMARKS.md.
set -euo pipefail
cd "$(dirname "$0")/.."
python -c "import jax, sys; b = jax.default_backend(); print(jax.devices()); sys.exit(b != 'gpu' and 'no GPU: ' + b)"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
models=("$@")
if [ ${#models[@]} -eq 0 ]; then
  python -c "
import jax; jax.config.update('jax_enable_x64', True)
import sys; sys.path.insert(0, 'benchmarks')
from bench_mpc import bench_model
from jbc.models import save_lss_nl
save_lss_nl(bench_model(None)[0], 'gpu_model.h5')"
  models=(gpu_model.h5)
fi
python benchmarks/bench_sqp_jit.py --model "${models[0]}" --batch 1 64 --repeats 1  # its host loop: 1.5 s an instance
python benchmarks/bench_mpc_batch.py --models "${models[@]}" --batch 1 8 64 256 --blocks 12
