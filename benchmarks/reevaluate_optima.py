"""The optimizer's final re-evaluation at the optima of docs/optimize.md (the rounded values of its tables) and the
paper's design: ``python benchmarks/reevaluate_optima.py N 4d|2d`` flies N fresh vehicles x 10 s per design
(``mcdesign.monospinner.optimize.fresh_montecarlo_fn``, ``optimize.evaluate.seed`` 20260, float64) and prints the
``failure_comparison`` (95 % Clopper-Pearson intervals, Fisher exact test, two-sided) as JSON on standard output
(progress on standard error). Further arguments are ``--set`` overrides of the config, for example
``optimize.montecarlo.perturbation.inertia_model=entries`` (the re-evaluation's perturbation defaults to the
optimizer's)."""
import json
import sys
import time

import jax.numpy as jnp
import numpy as np

import mcdesign
from mcdesign.engine import vehicle_keys
from mcdesign.monospinner.optimize import make_problem, fresh_montecarlo_fn
from mcdesign.monospinner.optimize_report import failure_comparison
n = int(sys.argv[1])
which = sys.argv[2]
extra = sys.argv[3:]
cfg = mcdesign.load_config(f"configs/optimize_{which}.yaml", overrides=[f"optimize.evaluate.vehicles={n}", *extra])
_, ocfg, prob = make_problem(cfg)
fmc, _ = fresh_montecarlo_fn(prob, ocfg.evaluate)
keys = vehicle_keys(ocfg.evaluate.seed, jnp.arange(1), n)[0]
designs = {"4d": {"best": [-0.246, -0.020, 115.6, 0.100, 0.146], "reference": [-0.32, -0.03, 120.0, 0.15, 0.15]},
           "2d": {"best": [-0.2510, 0.0689], "reference": [-0.32, -0.03]}}[which]
out, fails = {}, {}
for name, x in designs.items():
    t = time.time()
    r = fmc(jnp.asarray(x, float), keys)
    out[name] = {k: float(np.asarray(v)) for k, v in r.items()}
    fails[name] = int(out[name]["failures"])
    print(name, out[name], round(time.time() - t, 1), file=sys.stderr, flush=True)
c = failure_comparison(fails, n)
c["overrides"] = extra
c["perturbation"] = cfg.optimize.evaluate_perturbation.model_dump(mode="json")
c["designs"] = designs
print(json.dumps(c, indent=1))
