#!/usr/bin/env bash
# The demo pipeline and fit / curve timings on a GPU machine, beside the same commands forced
# onto its CPU (JAX_PLATFORMS=cpu). Usage: bash benchmarks/gpu_demo.sh OUT_DIR
# Expects cablecal importable (e.g. PYTHONPATH with carried wheels); prints one line per step
# and leaves every command's output under OUT_DIR/run/.
set -euo pipefail
out=${1:?out dir}
mkdir -p "$out"
cc="python3 -m cablecal.cli"
d="$out/run"  # every command's output lands under OUT_DIR as it is written
mkdir -p "$d"
export CABLECAL_JAX_CACHE="$(mktemp -d)/jaxcache" PYTHONUNBUFFERED=1
step() {  # step NAME CMD...: wall seconds of one command
  local name=$1; shift
  local t0; t0=$(date +%s.%N)
  "$@" > "$d/$name.out" 2> "$d/$name.err" || { echo "FAILED $name"; tail -5 "$d/$name.err"; return 0; }
  echo "$name $(python3 -c "print(round($(date +%s.%N) - $t0, 2))") s"
}
python3 -c "import jax, flax, optax, mujoco; print('jax', jax.__version__, 'flax', flax.__version__, 'devices', jax.devices())"
step sim3 $cc simulate --config default --payload 5 --payload 17 --payload 33 --samples 2000 --sampling sobol --seed 0 --out "$d/sim"
step simtest $cc simulate --config default --payload 33 --samples 1000 --sampling uniform --seed 1 --out "$d/test" --prefix test
step fit_m17_2000 $cc fit "$d/sim/sim_17kg.csv" --out "$d/m17" --json
step fit_transfer_n20 $cc fit "$d/sim/sim_33kg.csv" --out "$d/m33t" --init "$d/m17" --samples 20 --seed 0 --json
step fit_scratch_n20 $cc fit "$d/sim/sim_33kg.csv" --out "$d/m33s" --samples 20 --seed 0 --json
step fit_full_2000 $cc fit "$d/sim/sim_33kg.csv" --out "$d/m33" --json
for m in m33t m33s m33; do step "eval_$m" $cc evaluate "$d/$m" "$d/test/test_33kg.csv" --json; cp "$d/eval_$m.out" "$d/eval_$m.json"; done
step export $cc export "$d/m33" --out "$d/table.csv" --config default
step verify $cc verify "$d/table.csv" --config default --payload 33 --model "$d/m33" --samples 1000 --seed 2 --json
cp "$d/verify.out" "$d/verify.json"
step summary $cc summary "$d"/eval_*.json "$d/verify.json"
cat "$d/summary.out"
step curve_gpu $cc curve "$d/sim/sim_33kg.csv" --init "$d/m17" --sizes 10,20,50 --seeds 2 --out "$d/curve.json"
for dev in gpu cpu; do
  if [ "$dev" = cpu ]; then export JAX_PLATFORMS=cpu; fi
  for rep in 1 2; do
    step "${dev}_scratch_n20_r$rep" $cc fit "$d/sim/sim_33kg.csv" --out "$d/x" --samples 20 --seed 0
    step "${dev}_auto_n20_r$rep" $cc fit "$d/sim/sim_33kg.csv" --out "$d/x" --init "$d/m17" --samples 20 --seed 0
  done
  step "${dev}_scratch_n1200" $cc fit "$d/sim/sim_33kg.csv" --out "$d/x" --samples 1200 --seed 0
done
step curve_cpu $cc curve "$d/sim/sim_33kg.csv" --init "$d/m17" --sizes 10,20,50 --seeds 2 --out "$d/curve_cpu.json"
step identify $cc identify "$d/sim/sim_33kg.csv" --config default --frame none --samples 300 --out "$d/robot.toml" --folds 0 --json
step eval_physics $cc evaluate "$d/robot.toml" "$d/test/test_33kg.csv" --json; cp "$d/eval_physics.out" "$d/eval_physics.json"
step fit_physics_n20 $cc fit "$d/sim/sim_33kg.csv" --out "$d/m33p" --physics "$d/robot.toml" --samples 20 --seed 0 --json
step eval_m33p $cc evaluate "$d/m33p" "$d/test/test_33kg.csv" --json; cp "$d/eval_m33p.out" "$d/eval_m33p.json"
step fit_payload_aware $cc fit "$d/sim/sim_5kg.csv" "$d/sim/sim_17kg.csv" "$d/sim/sim_33kg.csv" --out "$d/mp" --json
step export4 $cc export "$d/mp" --payloads 5,17,33 --out "$d/table4.csv" --config default --grid 9,5,4
step summary2 $cc summary "$d"/eval_*.json "$d/verify.json"
cat "$d/summary2.out"
rm -rf "$d/sim" "$d/test" "$d/x"  # datasets and scratch models do not travel back
