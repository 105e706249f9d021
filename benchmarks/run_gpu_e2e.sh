#!/usr/bin/env bash
# Every GPU measurement of the end-to-end study in one call (< 9 min, each part under its own timeout and the
# whole under a deadline; a part that fails or times out is logged and the next one runs):
#   1. the CLI's cold and warm wall for Fig. 6, Fig. 7 with `implementation: auto` and Fig. 7 with the engine:
#      each config gets an empty persistent cache (XDG_CACHE_HOME) for its cold run, which its warm run reuses;
#      each with its stage table (wall, compile, device peak memory at the end of each stage, from the results'
#      timing_json; XLA_PYTHON_CLIENT_PREALLOCATE=false, so the peak is what the programs used);
#   2. configs/fig7_fine.yaml (0.001 m, ~1.8e11 vehicle-steps), on the warm cache of Fig. 7 auto;
#   3. the fused kernel's rates, the new kernel beside the frozen baseline (benchmarks/fused_baseline.py) in the
#      same process (benchmarks/bench_fused.py, through its CLI), cold compile included;
#   4. an Nsight Compute profile of one launch of the new kernel (small bench invocation, its compile cached by 3):
#      achieved and theoretical occupancy, registers per thread, local-memory traffic (spills), the top
#      issue-stall reasons; the report and its CSV pages in $OUT.
# usage (repo root, device machine, wheels carried in .whl): bash benchmarks/run_gpu_e2e.sh    logs: $OUT/
# DEADLINE (s, default 510) bounds the whole (a part gets SIGTERM at its limit, SIGKILL 15 s later: a compile does
# not stop on SIGTERM); PY (default python3); DRY=1 runs tiny sizes to check the script itself, e.g.
# DRY=1 JAX_PLATFORMS=cpu LIMIT_SCALE=4 DEADLINE=2000 (LIMIT_SCALE multiplies every part's limit).
set -u
source benchmarks/device_env.sh || exit 1
export XLA_PYTHON_CLIENT_PREALLOCATE=false
OUT=${OUT:-/tmp/e2e_out}; mkdir -p "$OUT"
PY=${PY:-python3}
DEADLINE=${DEADLINE:-510}
RUNS=${RUNS:-/tmp/r}; mkdir -p "$RUNS"
T0=$(date +%s)
: > "$OUT/summary.txt"
note() { echo "$*" | tee -a "$OUT/summary.txt"; }
left() { echo $((DEADLINE - ($(date +%s) - T0))); }
# limit NAME SECONDS: the part's timeout, cut to the time left before the deadline; 0 (skip) under 20 s left
limit() {
  local want=$(($2 * ${LIMIT_SCALE:-1})) rest; rest=$(left)
  if [ "$rest" -lt 20 ]; then echo "$1: SKIPPED (deadline: ${rest}s left)" | tee -a "$OUT/summary.txt" >&2; echo 0; return; fi
  [ "$want" -gt "$rest" ] && want=$rest
  echo "$want"
}
{ nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.sm --format=csv 2>&1
  "$PY" -c "import jax, sys; print(sys.version.split()[0], 'jax', jax.__version__, jax.devices())" 2>&1
  git log -1 --format='commit %h %cd' 2>/dev/null; command -v ncu || echo "no ncu"; } > "$OUT/env.txt"
cat "$OUT/env.txt"

CACHES=$(mktemp -d /tmp/e2e_caches.XXXX)   # one persistent cache per config (cold, then warm)
# sweep NAME CACHE TIMEOUT CONFIG [--set ...]: one CLI run (fresh --out), its wall and stage table
sweep() {
  local name=$1 cache=$2 want=$3 cfg=$4; shift 4
  local lim; lim=$(limit "$name" "$want"); [ "$lim" -eq 0 ] && return
  rm -rf "$RUNS/$name"
  local t0; t0=$(date +%s.%N)
  XDG_CACHE_HOME="$CACHES/$cache" timeout -k 15 "$lim" "$PY" -m mcdesign -v sweep "configs/$cfg.yaml" --out "$RUNS/$name" \
    "$@" > "$OUT/$name.log" 2>&1
  local rc=$? t1; t1=$(date +%s.%N)
  "$PY" - "$RUNS/$name" "$name" "$rc" "$t0" "$t1" "$lim" <<'PY' 2>&1 | tee -a "$OUT/summary.txt"
import json, sys
import xarray as xr
out, name, rc, t0, t1, lim = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5]), sys.argv[6]
status = "TIMEOUT" if rc in (124, 137) else f"rc={rc}"
try:
    ds = xr.open_dataset(f"{out}/results.nc")
    t = json.loads(ds.attrs["timing_json"])
    stages = " ".join(f"{k}={v['wall_s']:.2f}s(c{v['compile_s']:.2f}"
                      + (f",{v['peak_bytes'] / 2**30:.2f}GiB" if "peak_bytes" in v else "") + ")"
                      for k, v in t.items())
    extra = f" device={ds.attrs.get('device_kind')} mc={ds.attrs.get('montecarlo_implementation', '-')}"
    if "failures" in ds:
        f = ds["failures"].values.astype(float)
        extra += f" failures={int(f[f >= 0].sum())} mc_cells={int((f >= 0).sum())}"
except Exception as e:  # noqa: BLE001
    stages, extra = f"no results ({type(e).__name__}: {e})", ""
print(f"{name:18} {status} (limit {lim}s) wall={float(t1) - float(t0):6.1f}s {stages}{extra}", flush=True)
PY
  # from the stage table the CLI prints at its end: the write and the figures, which results.nc cannot hold
  sed -n '/wall time by stage/,$p' "$OUT/$name.log" | grep -E "^\s+(write|plot)\s+[0-9.]+\s+[0-9.]+\s*$" \
    | awk -v n="$name" '{printf "%s%s=%ss", (NR == 1 ? "    " n " " : " "), $1, $2} END {if (NR) print ""}' \
    | tee -a "$OUT/summary.txt"
}

if [ "${DRY:-0}" = 1 ]; then  # the script's own check: tiny grids and Monte Carlo
  SET6=(--set design.resolution=0.05)
  SET7=(--set design.resolution=0.08 --set montecarlo.vehicles=2 --set montecarlo.duration_s=0.02)
  FINE=(--set design.resolution=0.1 --set montecarlo.vehicles=2 --set montecarlo.duration_s=0.02)
  KERNEL=(--lanes 400 --steps 20 --repeats 1)
  NCU_ARGS=(--lanes 400 --steps 20 --repeats 0)
else
  SET6=(); SET7=(); FINE=()
  KERNEL=(--lanes 100000 --steps 1000 --repeats 3)
  NCU_ARGS=(--lanes 20000 --steps 200 --repeats 0)
fi

note "=== 1. CLI walls, cold then warm ($(date -u +%T), deadline ${DEADLINE}s)"
sweep fig6_cold fig6 120 fig6_saturation ${SET6[@]+"${SET6[@]}"}
sweep fig6_warm fig6 60 fig6_saturation ${SET6[@]+"${SET6[@]}"}
sweep fig7_auto_cold fig7_auto 150 fig7_montecarlo ${SET7[@]+"${SET7[@]}"}
sweep fig7_auto_warm fig7_auto 60 fig7_montecarlo ${SET7[@]+"${SET7[@]}"}
sweep fig7_engine_cold fig7_engine 100 fig7_montecarlo --set montecarlo.implementation=engine ${SET7[@]+"${SET7[@]}"}
sweep fig7_engine_warm fig7_engine 60 fig7_montecarlo --set montecarlo.implementation=engine ${SET7[@]+"${SET7[@]}"}
cp "$RUNS/fig6_warm/fig6_saturation.png" "$OUT/fig6.png" 2>/dev/null
cp "$RUNS/fig7_auto_warm/fig7_montecarlo.png" "$OUT/fig7.png" 2>/dev/null
ls -la "$RUNS"/fig6_warm "$RUNS"/fig7_auto_warm > "$OUT/outputs.txt" 2>&1

note "=== 2. fig7_fine ($(date -u +%T))"
sweep fig7_fine fig7_auto 150 fig7_fine ${FINE[@]+"${FINE[@]}"}
cp "$RUNS/fig7_fine/fig7_montecarlo.png" "$OUT/fig7_fine.png" 2>/dev/null
cp "$RUNS/fig7_fine/fig6_saturation.png" "$OUT/fig7_fine_fig6.png" 2>/dev/null

note "=== 3. kernel rates, new beside the baseline ($(date -u +%T))"
export JAX_COMPILATION_CACHE_DIR="$CACHES/kernel"   # empty: first_s is the cold compile
lim=$(limit kernel 170)
if [ "$lim" -gt 0 ]; then
  timeout -k 15 "$lim" "$PY" benchmarks/bench_fused.py --variants new:f32:64:2:reload base:f32:64:2 new:f64:64:2:reload \
    base:f64:64:2 ${KERNEL[@]+"${KERNEL[@]}"} --json "$OUT/kernel.json" > "$OUT/kernel.log" 2>&1
  note "kernel bench rc=$? (limit ${lim}s)"
  "$PY" - "$OUT/kernel.json" <<'PY' 2>&1 | tee -a "$OUT/summary.txt"
import json, sys
try:
    d = json.load(open(sys.argv[1]))
except Exception as e:  # noqa: BLE001
    print("kernel: no results", type(e).__name__, e); sys.exit()
print(f"kernel device={d.get('device')} lanes={d.get('lanes')} steps={d.get('steps')}")
for r in d.get("rows", []):
    if "error" in r:
        print(f"kernel {r['variant']:22} FAILED {r['error'][:100]}")
    else:
        print(f"kernel {r['variant']:22} first_s={r['first_s']:.1f} run_s={r['run_s']:.4f} rate={r['rate']:.3e}")
PY
  grep -h "FAILED" "$OUT/kernel.log" | cut -c1-160 | sed 's/^/kernel log: /' | tee -a "$OUT/summary.txt"
fi

note "=== 4. Nsight Compute, one launch of the new kernel ($(date -u +%T))"
lim=$(limit ncu 100)
if [ "$lim" -gt 0 ] && command -v ncu > /dev/null; then
  # the Triton kernel is named after its Python function (_kernel); ^ keeps library kernels (..._kernel) out
  timeout -k 15 "$lim" ncu --target-processes all --kernel-name-base function --kernel-name "regex:^_kernel" \
    --launch-count 1 --section LaunchStats --section Occupancy --section WarpStateStats --section SpeedOfLight \
    --section SchedulerStats --section MemoryWorkloadAnalysis_Tables -f -o "$OUT/ncu_kernel" \
    "$PY" benchmarks/bench_fused.py --variants new:f32:64:2:reload ${NCU_ARGS[@]+"${NCU_ARGS[@]}"} > "$OUT/ncu.log" 2>&1
  note "ncu rc=$? (limit ${lim}s)"
  if [ -f "$OUT/ncu_kernel.ncu-rep" ]; then
    ncu --import "$OUT/ncu_kernel.ncu-rep" --csv --page details > "$OUT/ncu_details.csv" 2>&1
    ncu --import "$OUT/ncu_kernel.ncu-rep" --csv --page raw > "$OUT/ncu_raw.csv" 2>&1
    "$PY" - "$OUT/ncu_details.csv" "$OUT/ncu_raw.csv" <<'PY' 2>&1 | tee -a "$OUT/summary.txt"
import csv, sys
def rows(path):
    with open(path) as f:
        lines = [ln for ln in f if ln.startswith('"')]
    return list(csv.reader(lines))
try:
    det = rows(sys.argv[1])
    head = det[0]
    name_i, metric_i, unit_i, value_i = (head.index(c) for c in ("Kernel Name", "Metric Name", "Metric Unit",
                                                                 "Metric Value"))
    want = ("Registers Per Thread", "Achieved Occupancy", "Theoretical Occupancy", "Block Limit Registers",
            "Waves Per SM", "Duration", "Compute (SM) Throughput", "Memory Throughput", "Issued Ipc Active",
            "No Eligible", "Warp Cycles Per Issued Instruction", "Local Memory Spilling Requests",
            "Local Memory Spilling Request Overhead", "Dynamic Shared Memory Per Block")
    print("ncu kernel:", det[1][name_i] if len(det) > 1 else "?")
    for r in det[1:]:
        if any(r[metric_i].startswith(w) for w in want):
            print(f"ncu {r[metric_i]:45} {r[value_i]:>12} {r[unit_i]}")
    raw = rows(sys.argv[2])
    names, units, values = raw[0], raw[1], raw[2]
    local = [(n, v, u) for n, u, v in zip(names, units, values) if "local" in n and ("ld" in n or "st" in n)]
    for n, v, u in local[:8]:
        print(f"ncu {n:70} {v:>12} {u}")
    stalls = []
    for n, v in zip(names, values):
        if "issue_stalled" in n and n.endswith("_per_issue_active.ratio"):
            try:
                stalls.append((float(v.replace(",", "")), n))
            except ValueError:
                pass
    for v, n in sorted(stalls, reverse=True)[:6]:
        reason = n.split("issue_stalled_")[1].split("_per_issue_active")[0]
        print(f"ncu stall {reason:30} {v:8.2f} cycles per issued instruction")
except Exception as e:  # noqa: BLE001
    print("ncu: no summary", type(e).__name__, e)
PY
  fi
elif [ "$lim" -gt 0 ]; then
  note "ncu: not on this machine"
fi
note "=== done ($(date -u +%T), $(( $(date +%s) - T0 ))s)"
