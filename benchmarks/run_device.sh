#!/usr/bin/env bash
# Runs the benchmarks on a GPU machine: installs carried wheels, then the given steps.
# usage: bash benchmarks/run_device.sh STEP...   (steps: see the case below)
set -u
source benchmarks/device_env.sh || exit 1
for step in "$@"; do
  echo "=== $step ($(date -u +%T))"
  case $step in
    env) nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python3 -c "
import jax, numpy, sys; print('python', sys.version.split()[0], 'jax', jax.__version__, jax.devices())
for m in ('scipy', 'yaml', 'tqdm', 'xarray', 'optax', 'jaxtyping', 'mujoco', 'mujoco.mjx', 'control'):
    try: __import__(m); print('  have', m)
    except Exception as e: print('  MISSING', m, type(e).__name__)
import jax.numpy as jnp
try: print('  eig on', jax.devices()[0].platform, jnp.linalg.eigvals(jnp.eye(3)).block_until_ready())
except Exception as e: print('  eig FAILED:', str(e).splitlines()[0])";;
    mc) python3 benchmarks/bench_montecarlo.py --lanes 1000 10000 45000 100000 --steps 1000 --dtype float32 float64;;
    mc32) python3 benchmarks/bench_montecarlo.py --lanes 45000 100000 200000 --steps 2000 --dtype float32;;
    sat) python3 benchmarks/bench_saturation.py --cells 0 --chunk 32768 --dtype float32 float64 --sample 10;;
    control) python3 benchmarks/bench_control.py --batch 1000 10000 100000 --dtype float32 --scipy-max 100;
             python3 benchmarks/bench_control.py --batch 1000 10000 100000 --dtype float64 --scipy-max 100;;
    fig6) python3 -m mcdesign sweep configs/fig6_saturation.yaml --out /tmp/fig6 2>&1 | tr '\r' '\n' | grep -v '^$' | tail -4;
          cp /tmp/fig6/fig6_saturation.png $OUT/ 2>/dev/null; python3 -c "
from mcdesign.results import read_dataset; ds = read_dataset('/tmp/fig6/results.nc')
print('fig6 cells', ds.hover_ok.size, 'hover', int(ds.hover_ok.sum()), 'elapsed_s', ds.attrs['elapsed_s'])
print('chosen log10P', float(ds.log10_p_sat.sel(x=-0.32, y=-0.03, method='nearest')), 'min', float(ds.log10_p_sat.min()))";;
    fig7) python3 -m mcdesign sweep configs/fig7_montecarlo.yaml --out /tmp/fig7 2>&1 | tr '\r' '\n' | grep -v '^$' | tail -4;
          cp /tmp/fig7/fig7_montecarlo.png /tmp/fig7/results.nc $OUT/ 2>/dev/null; python3 -c "
from mcdesign.results import read_dataset; ds = read_dataset('/tmp/fig7/results.nc')
print('fig7 cells', ds.hover_ok.size, 'elapsed_s', ds.attrs['elapsed_s'], 'chosen failures', int(ds.failures.sel(x=-0.32, y=-0.03, method='nearest')))";;
    mcb) python3 benchmarks/bench_montecarlo.py --lanes 45000 100000 200000 --steps 1000 --dtype float32;;
    fusedb) timeout 200 python3 benchmarks/bench_montecarlo.py --lanes 100000 --steps 1000 --dtype float32 \
              --variants fused engine plain --blocks 64:2 128:4 32:1;;
    fused64) timeout 200 python3 benchmarks/bench_montecarlo.py --lanes 45000 200000 --steps 1000 --dtype float32 float64 \
              --variants engine fused --blocks 64:2;;
    mjx) timeout 170 python3 benchmarks/bench_mjx.py --batch 4096 32768 --duration 0.2 --repeats 1;;
    *) python3 $step;;
  esac
done
