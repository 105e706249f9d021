#!/usr/bin/env bash
# The end-to-end GPU measurements in one call (< 10 min): the CLI's cold and warm wall for Fig. 6, Fig. 7 with
# `implementation: auto` and with the engine, each with its stage table (wall, compile, device peak memory from
# the results' timing_json), then configs/fig7_fine.yaml, then the fused kernel's rates (new kernel beside the
# frozen baseline, same process) and its cold compile.
# usage (repo root, device machine, wheels carried in .whl): bash benchmarks/run_gpu_e2e.sh    logs: $OUT/
set -u
source benchmarks/device_env.sh || exit 1
export XLA_PYTHON_CLIENT_PREALLOCATE=false
OUT=${OUT:-/tmp/e2e_out}; mkdir -p "$OUT"
export XDG_CACHE_HOME=$(mktemp -d /tmp/xdg.XXXX)   # empty: the first run of each config is cold
{ nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.sm --format=csv
  python3 -c "import jax, sys; print(sys.version.split()[0], 'jax', jax.__version__, jax.devices())"
  git log -1 --format='commit %h %cd' 2>/dev/null; } > "$OUT/env.txt" 2>&1
cat "$OUT/env.txt"
run() {  # name, timeout, config, args...
  local name=$1 limit=$2 cfg=$3; shift 3
  local t0=$(date +%s.%N)
  timeout "$limit" python3 -m mcdesign -v sweep "configs/$cfg.yaml" --out "/tmp/r/$name" "$@" > "$OUT/$name.log" 2>&1
  local rc=$? t1=$(date +%s.%N)
  python3 - "$name" "$rc" "$t0" "$t1" <<'PY' | tee -a "$OUT/summary.txt"
import json, sys
import xarray as xr
name, rc, t0, t1 = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
try:
    ds = xr.open_dataset(f"/tmp/r/{name}/results.nc")
    t = json.loads(ds.attrs["timing_json"])
    stages = " ".join(f"{k}={v['wall_s']:.2f}s(c{v['compile_s']:.2f}"
                      + (f",{v['peak_bytes'] / 2**30:.2f}GiB" if "peak_bytes" in v else "") + ")"
                      for k, v in t.items())
    extra = ""
    if "failures" in ds:
        f = ds["failures"].values.astype(float)
        extra = f" failures={int(f[f >= 0].sum())} mc_cells={int((f >= 0).sum())}"
except Exception as e:  # noqa: BLE001
    stages, extra = f"no results ({type(e).__name__}: {e})", ""
print(f"{name:18} rc={rc} wall={t1 - t0:6.1f}s {stages}{extra}", flush=True)
PY
}
echo "=== CLI walls ($(date -u +%T))"
run fig6_cold 150 fig6_saturation
run fig6_warm 90 fig6_saturation
run fig7_auto_cold 200 fig7_montecarlo
run fig7_auto_warm 90 fig7_montecarlo
run fig7_engine_cold 150 fig7_montecarlo --set montecarlo.implementation=engine
run fig7_engine_warm 90 fig7_montecarlo --set montecarlo.implementation=engine
echo "=== fig7_fine ($(date -u +%T))"
run fig7_fine 170 fig7_fine
cp /tmp/r/fig7_fine/fig7_montecarlo.png "$OUT/fig7_fine.png" 2>/dev/null
cp /tmp/r/fig6_warm/fig6_saturation.png "$OUT/fig6.png" 2>/dev/null
echo "=== kernel rates, new beside the baseline ($(date -u +%T))"
export JAX_COMPILATION_CACHE_DIR=$(mktemp -d /tmp/jaxcache.XXXX)
timeout 150 python3 benchmarks/bench_fused.py --variants new:f32:64:2:reload base:f32:64:2 new:f64:64:2:reload \
  base:f64:64:2 --repeats 3 --json "$OUT/kernel.json" > "$OUT/kernel.log" 2>&1
python3 - "$OUT/kernel.json" <<'PY' | tee -a "$OUT/summary.txt"
import json, sys
try:
    rows = json.load(open(sys.argv[1]))["rows"]
except Exception as e:  # noqa: BLE001
    print("kernel: no results", type(e).__name__, e); sys.exit()
for r in rows:
    if "error" in r:
        print(f"kernel {r['variant']:22} FAILED {r['error'][:100]}")
    else:
        print(f"kernel {r['variant']:22} first_s={r['first_s']:.1f} run_s={r['run_s']:.4f} rate={r['rate']:.3e}")
PY
echo "=== done ($(date -u +%T))"
