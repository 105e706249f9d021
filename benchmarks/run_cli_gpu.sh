#!/usr/bin/env bash
# End-to-end CLI runs on one GPU in one call: Fig. 7 (engine and fused) and Fig. 6, each cold (empty
# persistent compilation cache) and warm (same cache), with the wall time of every stage (results'
# timing_json, printed with -v). usage (repo root, device machine): bash benchmarks/run_cli_gpu.sh
set -u
export PYTHONUNBUFFERED=1 PYTHONPATH=${PYTHONPATH:-}:$PWD
OUT=${OUT:-/tmp/cli_out}; mkdir -p "$OUT"
export XDG_CACHE_HOME=$(mktemp -d /tmp/xdg.XXXX)   # mcdesign's persistent compilation cache lives here
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/cli_env.txt" 2>&1
run() {  # name, timeout, args...
  local name=$1 limit=$2; shift 2
  local t0=$(date +%s.%N)
  timeout "$limit" python3 -m mcdesign -v sweep "$@" > "$OUT/$name.log" 2>&1
  local rc=$? t1=$(date +%s.%N)
  python3 - "$name" "$rc" "$t0" "$t1" "$@" <<'PY' | tee -a "$OUT/cli_summary.txt"
import json, sys, xarray as xr
name, rc, t0, t1 = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
out = sys.argv[sys.argv.index("--out") + 1]
try:
    ds = xr.open_dataset(f"{out}/results.nc")
    t = json.loads(ds.attrs["timing_json"])
    stages = " ".join(f"{k}={v['wall_s']:.1f}({v['compile_s']:.1f})" for k, v in t.items())
except Exception as e:  # noqa: BLE001
    stages = f"no results ({type(e).__name__})"
print(f"{name:18} rc={rc} wall={t1 - t0:6.1f}s  {stages}")
PY
}
run fig7_fused_cold ${LIMIT:-240} configs/fig7_montecarlo.yaml --out /tmp/r/f7f --set montecarlo.implementation=fused
run fig7_fused_warm ${LIMIT:-240} configs/fig7_montecarlo.yaml --out /tmp/r/f7f2 --set montecarlo.implementation=fused
run fig6_cold ${LIMIT:-240} configs/fig6_saturation.yaml --out /tmp/r/f6
run fig6_warm ${LIMIT:-240} configs/fig6_saturation.yaml --out /tmp/r/f6b
run fig7_engine_cold ${LIMIT:-240} configs/fig7_montecarlo.yaml --out /tmp/r/f7e --set montecarlo.implementation=engine
run fig7_engine_warm ${LIMIT:-240} configs/fig7_montecarlo.yaml --out /tmp/r/f7e2 --set montecarlo.implementation=engine
python3 - <<'PY' | tee -a "$OUT/cli_summary.txt"
import numpy as np, xarray as xr
a, b = xr.open_dataset("/tmp/r/f7e/results.nc"), xr.open_dataset("/tmp/r/f7f/results.nc")
fa, fb = a["failures"].values.astype(float), b["failures"].values.astype(float)
ok = (fa >= 0) & (fb >= 0)
n = 200.0
p = (fa[ok] + fb[ok]) / (2 * n)
z = (fa[ok] - fb[ok]) / np.sqrt(np.maximum(2 * n * p * (1 - p), 1e-9))
print(f"fused vs engine Fig. 7: {ok.sum()} cells, rms z = {np.sqrt(np.mean(z ** 2)):.2f}, "
      f"chosen-cell failures engine/fused: {a.attrs.get('chosen_x')},{a.attrs.get('chosen_y')}")
PY
