#!/usr/bin/env bash
# One device call (< 10 min): the end-to-end GPU measurements (benchmarks/run_gpu_e2e.sh, on CPU cores 0-3, under
# a deadline of DEADLINE s, default 480) and,
# beside them on the other cores, the CPU runs behind the docs' numbers (docs/regenerate.py run, JAX on the CPU);
# the paper-resolution Fig. 6 and Fig. 7 runs of the docs are the warm GPU runs of the measurements.
# usage (repo root, device machine, wheels carried in .whl): bash benchmarks/run_gpu_all.sh     out: $OUT/
set -u
source benchmarks/device_env.sh || exit 1
OUT=${OUT:-/tmp/all_out}; mkdir -p "$OUT"
cores=$(nproc)
pin() { if command -v taskset >/dev/null && [ "$cores" -gt 8 ]; then taskset -c "$1" "${@:2}"; else "${@:2}"; fi; }
RUNS=/tmp/docs_runs; mkdir -p "$RUNS"
lscpu | grep -E "Model name|^CPU\(s\)" > "$OUT/cpu.txt" 2>&1
( export JAX_PLATFORMS=cpu
  pin 4-$((cores - 1)) python3 docs/regenerate.py run --runs "$RUNS" --jobs "${DOC_JOBS:-6}" \
    --timeout "${DOC_TIMEOUT:-500}" > "$OUT/docs_runs.log" 2>&1 ) &
docs=$!
OUT="$OUT" DEADLINE=${DEADLINE:-480} pin 0-3 bash benchmarks/run_gpu_e2e.sh > "$OUT/e2e.log" 2>&1
cat "$OUT/summary.txt"
wait $docs
cat "$OUT/docs_runs.log"
for pair in fig6_paper:fig6_warm fig7_paper:fig7_auto_warm; do
  mkdir -p "$RUNS/${pair%%:*}"; cp -r /tmp/r/${pair#*:}/. "$RUNS/${pair%%:*}/" 2>/dev/null
done
python3 docs/regenerate.py collect --runs "$RUNS" > "$OUT/collect.log" 2>&1; tail -3 "$OUT/collect.log"
rm -f "$RUNS"/fig6_paper/results.nc "$RUNS"/fig7_paper/results.nc
rm -rf "$RUNS"/*/checkpoints; find "$RUNS" -name "*.svg" -delete
tar -czf "$OUT/docs_runs.tgz" -C "$RUNS" . && ls -la "$OUT"
