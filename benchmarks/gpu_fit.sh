#!/usr/bin/env bash
# fit on a GPU machine: full float32 products (cablecal's default) against JAX's default (TF32
# on recent NVIDIA GPUs), fit wall times on the GPU and on that host's CPU on the same data, and
# simulate wall times on the GPU.
# Usage: bash benchmarks/gpu_fit.sh DEMO_DIR OUT_DIR   (DEMO_DIR: a `make demo` output: sim/,
# test/, models/m17). Expects cablecal importable; prints one line per step.
set -euo pipefail
demo=${1:?demo dir}; out=${2:?out dir}
mkdir -p "$out"
cc="python3 -m cablecal.cli"
export CABLECAL_JAX_CACHE="$(mktemp -d)/jaxcache" PYTHONUNBUFFERED=1
data="$demo/sim/sim_33kg.csv"; test="$demo/test/test_33kg.csv"
step() {  # step NAME CMD...: wall seconds of one command
  local name=$1; shift
  local t0; t0=$(date +%s.%N)
  "$@" > "$out/$name.out" 2> "$out/$name.err" || { echo "FAILED $name"; tail -3 "$out/$name.err"; return 0; }
  echo "$name $(python3 -c "print(round($(date +%s.%N) - $t0, 2))") s"
}
mae() { python3 -c "import json; d = json.load(open('$1')); print('$2', 'model', round(d['model']['mae_mm'], 4), 'mm')"; }
python3 -c "import jax; print('jax', jax.__version__, jax.devices())"
for prec in highest default; do
  export JAX_DEFAULT_MATMUL_PRECISION=$prec
  step "fit2000_$prec" $cc fit "$data" --out "$out/m_$prec" --json
  step "eval_$prec" $cc evaluate "$out/m_$prec" "$test" --json
  mae "$out/eval_$prec.out" "2000 rows, precision $prec"
  step "fit20_$prec" $cc fit "$data" --out "$out/t_$prec" --init "$demo/models/m17" --samples 20 --seed 0
  step "evalt_$prec" $cc evaluate "$out/t_$prec" "$test" --json
  mae "$out/evalt_$prec.out" "20-row transfer, precision $prec"
done
unset JAX_DEFAULT_MATMUL_PRECISION
for dev in gpu cpu; do
  if [ "$dev" = cpu ]; then export JAX_PLATFORMS=cpu; fi
  step "${dev}_fill" $cc fit "$data" --out "$out/x" --samples 1200 --seed 0
  for rep in 1 2; do
    step "${dev}_scratch_n20_r$rep" $cc fit "$data" --out "$out/x" --samples 20 --seed 0
    step "${dev}_auto_n20_r$rep" $cc fit "$data" --out "$out/x" --init "$demo/models/m17" --samples 20 --seed 0
    step "${dev}_scratch_n1200_r$rep" $cc fit "$data" --out "$out/x" --samples 1200 --seed 0
  done
done
unset JAX_PLATFORMS
for n in 2000 65536; do  # compile-bound at 2,000 samples, one full GPU chunk at 65,536
  step "gpu_simulate_$n" $cc simulate --payload 33 --samples $n --seed 0 --out "$out/x" --json
done
rm -rf "$out/x" "$out"/m_* "$out"/t_*
