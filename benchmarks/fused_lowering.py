"""Lower the fused Pallas kernel for CUDA without a GPU (``jax.export``, platform "cuda") and report the size of
the Triton program embedded in the StableHLO (a proxy for the Triton/LLVM/ptxas compile time).

Usage: python benchmarks/fused_lowering.py [--module mcdesign.monospinner.fused|fused_baseline] [--dtype float32]
       [--kw consts=reload] [--dump DIR]
Prints, per kernel: characters of the exported module, bytes of the serialized Triton IR, and counts of
operations in the Triton IR (when it is MLIR text or can be parsed back): total ops, scf.for loops, math
externs (libdevice calls), loads.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from fused_setup import baseline_controller, cells, paper_loop  # noqa: E402
from mcdesign.engine import vehicle_keys  # noqa: E402


def lowered(module: str, dtype, steps: int = 100, kw: dict | None = None):
    F = importlib.import_module(module)
    pp, cp, (plant, _, scen) = paper_loop(steps)
    if module.endswith("fused_baseline"):
        cp = baseline_controller()
    n = 2
    keys = vehicle_keys(0, jnp.arange(n), 64)
    fn = jax.jit(lambda k: F.fused_monte_carlo(plant, scen, cells(pp, n), cells(cp, n), k, dtype, impl="pallas",
                                               **(kw or {})).failed)
    t0 = time.perf_counter()
    exp = jax.export.export(fn, platforms=["cuda"], disabled_checks=[
        jax.export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")])(keys)
    return exp.mlir_module(), time.perf_counter() - t0


def triton_ir(text: str) -> str:
    """The Triton kernel's IR: the ``__gpu$xla.gpu.triton`` custom call's ``ir`` attribute (escaped bytes)."""
    i = text.find("__gpu$xla.gpu.triton")
    if i < 0:
        return ""
    m = re.search(r'ir = "((?:[^"\\]|\\.)*)"', text[i:])
    if not m:
        return ""
    raw = m.group(1)
    out, i = bytearray(), 0
    while i < len(raw):  # MLIR string escapes: \\XX (hex byte), \\\\, \\"
        if raw[i] == "\\":
            if raw[i + 1] in "\\\"":
                out.append(ord(raw[i + 1]))
                i += 2
            else:
                out.append(int(raw[i + 1:i + 3], 16))
                i += 3
        else:
            out += raw[i].encode()
            i += 1
    data = bytes(out)
    try:  # bytecode -> text through jaxlib's MLIR with the Triton dialect
        from jax._src.lib import triton
        from jax._src.lib.mlir import ir
        ctx = ir.Context()
        triton.dialect.register_dialect(ctx)
        ctx.allow_unregistered_dialects = True
        with ctx:
            mod = ir.Module.parse(data)
            try:  # what Triton's first passes leave (the address arithmetic of the scalar loads is shared)
                from jax._src.lib.mlir import passmanager
                passmanager.PassManager.parse("builtin.module(canonicalize,cse)").run(mod.operation)
            except Exception as e:  # noqa: BLE001
                print("  (canonicalize/cse not run:", type(e).__name__, str(e)[:200], ")")
            return str(mod)
    except Exception as e:  # noqa: BLE001
        print("  (could not print the Triton bytecode as text:", type(e).__name__, str(e)[:200], ")")
        return data.decode("latin-1")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--module", nargs="+", default=["mcdesign.monospinner.fused"])
    ap.add_argument("--dtype", nargs="+", default=["float32"])
    ap.add_argument("--kw", nargs="*", default=[], help="extra fused_monte_carlo keywords, name=value")
    ap.add_argument("--dump", default=None)
    args = ap.parse_args()
    kw = {}
    for a in args.kw:
        k, v = a.split("=")
        kw[k] = int(v) if v.isdigit() else v
    for mod in args.module:
        for dt in args.dtype:
            text, t = lowered(mod, jnp.float32 if dt == "float32" else jnp.float64, kw=kw if "baseline" not in mod else None)
            ir = triton_ir(text)
            names = re.findall(r"= ([a-z_]+\.[a-z_]+)", ir)
            ops = {"ops": len(names)}
            ops.update({k: names.count(k) for k in ("scf.for", "tt.extern_elementwise", "tt.load", "tt.addptr",
                                                     "arith.mulf", "arith.addf", "arith.select", "arith.constant")})
            print(f"{mod:32} {dt:8} export {t:5.1f} s  stablehlo {len(text):9d} chars  triton-ir {len(ir):9d} bytes  "
                  + "  ".join(f"{k} {v}" for k, v in ops.items()), flush=True)
            if args.dump:
                Path(args.dump).mkdir(parents=True, exist_ok=True)
                Path(args.dump, f"{mod.split('.')[-1]}_{dt}.mlir").write_text(text)
                Path(args.dump, f"{mod.split('.')[-1]}_{dt}.ttir").write_text(ir)


if __name__ == "__main__":
    main()
