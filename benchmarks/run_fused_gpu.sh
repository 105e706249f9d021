#!/usr/bin/env bash
# The fused-kernel benchmark on one GPU in one call (< 8 min): cold compile (empty persistent cache), warm
# compile (second process, same cache), a Pallas-vs-scan check, an Nsight Compute profile of the new kernel.
# usage (repo root, device machine): bash benchmarks/run_fused_gpu.sh      logs: $OUT/ (6 files)
set -u
export PYTHONUNBUFFERED=1 PYTHONPATH=${PYTHONPATH:-}:$PWD  # carried wheels (pydantic, h5netcdf) first
OUT=${OUT:-/tmp/fused_out}; mkdir -p "$OUT"
export JAX_COMPILATION_CACHE_DIR=$(mktemp -d /tmp/jaxcache.XXXX)
V="new:f32:64:2:reload base:f32:64:2 new:f32:64:2:hoist new:f32:32:1:reload new:f32:128:4:reload new:f64:64:2:reload base:f64:64:2 engine:f32"
{ nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.sm --format=csv; python3 -c "import jax, sys; print(sys.version.split()[0], jax.__version__, jax.devices())"; } > "$OUT/env.txt" 2>&1
echo "=== cold ($(date -u +%T))"
timeout 300 python3 benchmarks/bench_fused.py --variants $V --repeats 5 --check --json "$OUT/cold.json" 2>&1 | tee "$OUT/cold.log" | grep -v Warning
echo "=== warm ($(date -u +%T))"
timeout 120 python3 benchmarks/bench_fused.py --variants $V --repeats 5 --json "$OUT/warm.json" 2>&1 | tee "$OUT/warm.log" | grep -v Warning
echo "=== ncu ($(date -u +%T))"
if command -v ncu >/dev/null; then
  timeout 90 ncu --target-processes all -k regex:_kernel -c 1 --section LaunchStats --section Occupancy \
    --section SpeedOfLight --section SchedulerStats --section WarpStateStats --section ComputeWorkloadAnalysis \
    python3 benchmarks/bench_fused.py --variants new:f32:64:2:reload --repeats 0 > "$OUT/ncu.txt" 2>&1
  grep -E "Registers Per Thread|Local|Achieved Occupancy|Theoretical Occupancy|Issue Slots|Issued Ipc|No Eligible|Compute \(SM\) Throughput|Duration|Block Limit Registers" "$OUT/ncu.txt" | head -30
else
  echo "no ncu"
fi
echo "=== summary (first_s: first call = trace + compile + run; warm = load from the persistent cache)"
python3 - "$OUT" <<'PY'
import json, sys
d = sys.argv[1]
def load(n):
    try:
        return json.load(open(f"{d}/{n}.json"))
    except Exception:
        return {"rows": []}
cold, warm = load("cold"), load("warm")
w = {r["variant"]: r for r in warm["rows"]}
print(f"{'variant':24} {'cold_first_s':>12} {'warm_first_s':>12} {'run_s':>8} {'veh-steps/s':>12} {'%peak':>6}")
for r in cold["rows"] or warm["rows"]:
    if "error" in r:
        print(f"{r['variant']:24} FAILED {r['error'][:80]}"); continue
    wr = w.get(r["variant"], {})
    print(f"{r['variant']:24} {r['first_s']:12.1f} {wr.get('first_s', float('nan')):12.1f} "
          f"{wr.get('run_s', r['run_s']):8.4f} {wr.get('rate', r['rate']):12.3e} {wr.get('pct_peak', r['pct_peak']):6.1f}")
print("check:", cold.get("check"))
PY
rm -rf "$JAX_COMPILATION_CACHE_DIR"
