"""Every field of the Monospinner's plant parameters reaches both drivers of the closed loop.

Property: perturbing one field of :class:`~mcdesign.monospinner.plant.PlantParams` per vehicle (every
VehicleParams field, and the nominal equilibrium and C frame the measurement uses) changes the fused driver's
results exactly as it changes the engine's: same vehicles, same initial states, noise off, float64, so the two
agree draw for draw to rounding. A field that one driver does not read per vehicle leaves its results at the
unperturbed ones while the other's move, and fails the comparison. The fields that the perturbation model of
Section 5.2.2 draws (mass, inertia, drag) are among them. The noise levels (``meas_std``, ``act_std``) act only
with noise on, where the drivers draw different noise, so they are not part of the property.

The packing's split into per-cell and per-vehicle numbers (:func:`mcdesign.monospinner.fused.layout`) is checked
field by field against the terms each field enters (a table written from (1)-(8), (42), (47)-(48)).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcdesign.engine import monte_carlo, vehicle_keys
from mcdesign.monospinner.fused import fused_monte_carlo, layout
from mcdesign.monospinner.plant import MonospinnerPlant
from mcdesign.monospinner.scenarios import build
from mcdesign.monospinner.vehicle import VehicleParams
from tests.conftest import parse_montecarlo

VEHICLE_FIELDS = VehicleParams._fields
FIELDS = tuple(f"vehicle.{f}" for f in VEHICLE_FIELDS) + ("x_bar", "R_CB")
DRAWN = ("vehicle.mass", "vehicle.inertia_B", "vehicle.drag_B")  # what MonospinnerPerturbation draws

# The PlantTerms entries (mcdesign.monospinner.plant.plant_terms) that each field enters.
ENTERS = {
    "vehicle.mass": {"body.inv_mass"},
    "vehicle.inertia_B": {"body.inertia", "body.inertia_inv"},
    "vehicle.r_P_B": {"body.arm"},
    "vehicle.n_P_B": {"body.thrust_direction", "body.arm"},
    "vehicle.thrust_coefficient": {"body.thrust_coefficient", "body.inv_thrust_coefficient"},
    "vehicle.torque_to_thrust": {"body.torque_to_thrust"},
    "vehicle.drag_B": {"body.drag"},
    "vehicle.propeller_inertia": {"body.propeller_inertia"},
    "vehicle.motor_time_constant": {"body.inv_motor_time_constant"},
    "vehicle.max_thrust": {"max_thrust"},
    "vehicle.gravity": {"body.gravity"},
    "x_bar": {"equilibrium"},
    "R_CB": {"R_CB"},
}


@dataclasses.dataclass(frozen=True)
class ScaledFields(MonospinnerPlant):
    """The Monospinner plant whose ``perturb`` multiplies each field of :data:`FIELDS` by ``1 + a U(-1, 1)``
    (one uniform draw per field and vehicle), ``a = sizes[field]``; ``sizes`` may be traced (one compilation
    for every field). With ``only`` set, just that field is perturbed (and ``sizes`` is unused)."""

    sizes: object = None
    only: str | None = None

    def perturb(self, params, key):
        u = jax.random.uniform(key, (len(FIELDS),), params.x_bar.dtype, -1.0, 1.0)
        v, rest = params.vehicle, {}
        vehicle = {}
        for i, name in enumerate(FIELDS):
            if self.only is not None and name != self.only:
                continue
            a = 0.1 if self.only is not None else self.sizes[i]
            if name.startswith("vehicle."):
                f = name.split(".")[1]
                vehicle[f] = getattr(v, f) * (1.0 + a * u[i])
            else:
                rest[name] = getattr(params, name) * (1.0 + a * u[i])
        v = v._replace(**vehicle)
        inv = jnp.linalg.inv(v.inertia_B) if "inertia_B" in vehicle else params.inertia_inv
        return params._replace(vehicle=v, inertia_inv=inv, **rest)


def test_the_packing_reads_per_vehicle_exactly_the_terms_a_perturbation_changes():
    """Per field perturbed alone: the lane rows of the kernel are the terms that field enters, every other
    term is a per-cell constant; the Section 5.2.2 model puts mass, inertia and drag in the lanes."""
    for name in FIELDS:
        lay = layout(ScaledFields(only=name))
        assert {n.removeprefix("plant.") for n, _ in lay.lane} == ENTERS[name], name
    default = layout(MonospinnerPlant())
    assert {n for n, _ in default.lane} == {"plant.body.inv_mass", "plant.body.inertia", "plant.body.inertia_inv",
                                            "plant.body.drag"}
    assert set().union(*(ENTERS[f] for f in DRAWN)) == {n.removeprefix("plant.") for n, _ in default.lane}


@pytest.fixture(scope="module")
def drivers(paper_loop):
    """Engine and fused (lax.scan driver) results of 4 vehicles of the paper design, hand launch (large initial
    errors: the thrust saturates, so max_thrust matters), noise off, float64, 60 control steps, as functions of
    the per-field perturbation sizes (one compilation each)."""
    s, _, pp, cp = paper_loop
    mc = parse_montecarlo({"vehicles": 4, "duration_s": 0.06, "noise": False, "scenario": "launch",
                           "record_every": 1})
    _, ctrl, scen = build(mc, s.control, s.opts)
    keys = vehicle_keys(5, jnp.arange(1), 4)
    cells = lambda t: jax.tree.map(lambda a: a[None], t)  # noqa: E731

    def plant(sizes):
        return ScaledFields(s.opts, noise=False, sizes=sizes)

    engine = jax.jit(lambda a: monte_carlo(plant(a), ctrl, scen, pp, cp, keys[0]))
    fused = jax.jit(lambda a: jax.tree.map(lambda x: x[0], fused_monte_carlo(
        plant(a), scen, cells(pp), cells(cp), keys, jnp.float64, impl="xla")))
    return engine, fused


def _numbers(res):
    return np.concatenate([np.asarray(res.final_state).ravel(), np.asarray(res.step_stats["u"]),
                           np.asarray(res.step_stats["saturated"])])


def test_perturbing_any_field_moves_the_fused_and_the_engine_results_alike(drivers):
    engine, fused = drivers
    zero = np.zeros(len(FIELDS))
    base = _numbers(engine(zero))
    np.testing.assert_allclose(_numbers(fused(zero)), base, rtol=0, atol=1e-10)
    assert float(np.asarray(engine(zero).step_stats["saturated"]).max()) > 0  # the launch saturates the thrust
    for i, name in enumerate(FIELDS):
        sizes = zero.copy()
        sizes[i] = 0.1
        e, f = _numbers(engine(sizes)), _numbers(fused(sizes))
        assert np.max(np.abs(e - base)) > 1e-6, f"{name}: the perturbation does not move the engine's results"
        np.testing.assert_allclose(f, e, rtol=0, atol=1e-10, err_msg=name)
