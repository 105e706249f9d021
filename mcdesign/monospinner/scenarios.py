"""The Monospinner's scenarios behind the engine seam (Section 5.2.2): hover (Fig. 7), reference step (Fig. 8)
and hand launch (Fig. 9), their failure test and per-step statistics, and :func:`build`, the static
(plant, controller, scenario) triple of a ``montecarlo:`` block.

A vehicle fails when its final distance to the reference exceeds ``failure_distance`` (5 m), or when its lane
diverged (:func:`within_bounds`) or became non-finite (frozen in its lane by the driver). The per-step
functions are struct-of-arrays functions (:mod:`mcdesign.monospinner.plant`), shared by the engine and the
fused kernel.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ..rotations import quat_to_rotmat
from .controller import LQGController
from .dynamics import DEFAULT_OPTIONS, ModelOptions, cl_to_inertial, unstack
from .plant import MonospinnerPerturbation, MonospinnerPlant, PlantParams, PlantTerms, plant_terms
from .schema import ControlConfig, MonteCarloConfig

__all__ = ["DIVERGENCE_BOUND", "within_bounds", "thrust_stats", "MonospinnerScenario", "build"]

#: A lane whose CoM position (m) or body rate (rad/s) exceeds this in norm has diverged.
DIVERGENCE_BOUND = 1e4


def within_bounds(x: list):
    """Whether the inertial state ``x`` (14, struct of arrays) has not diverged: ``|s^E|`` and ``|omega_BE^B|``
    at most :data:`DIVERGENCE_BOUND` (False for NaN)."""
    s2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2]
    w2 = x[10] * x[10] + x[11] * x[11] + x[12] * x[12]
    return (s2 <= DIVERGENCE_BOUND ** 2) & (w2 <= DIVERGENCE_BOUND ** 2)


def thrust_stats(t: PlantTerms, applied):
    """``(saturated, u_true)`` of one control step: whether the thrust command ``applied`` (N, after the
    actuator) was clipped, and its deviation from the nominal hover thrust (``u_true`` of (50), N)."""
    return (applied >= t.max_thrust) | (applied <= 0.0), applied - t.equilibrium[5]


@dataclasses.dataclass(frozen=True)
class MonospinnerScenario:
    """``kind``: ``"hover"`` (Fig. 7), ``"step"`` (reference change of ``step_size`` m at ``step_time`` s, Fig. 8,
    as a ramp over ``step_ramp_s`` seconds: with 0.7 N of thrust headroom an instantaneous 1 m step saturates
    the LQR's thrust command for seconds and the loop does not recover)
    or ``"launch"`` (hand launch, Fig. 9: body rates off by ``launch_rate_fraction`` of |omega_bar| in a random
    direction, roll/pitch off by ``launch_roll_pitch_deg`` in a random direction, zero velocity)."""

    dt: float = 1e-3
    n_steps: int = 10_000
    substeps: int = 1
    record_every: int = 10
    kind: str = "hover"
    failure_distance: float = 5.0
    step_time: float = 1.0
    step_size: tuple = (0.0, 1.0, 0.0)
    step_ramp_s: float = 0.0
    launch_rate_fraction: float = 0.3
    launch_roll_pitch_deg: float = 20.0

    def initial_state(self, params: PlantParams, key):
        """The nominal hover equilibrium (the unperturbed design's, as the paper prescribes), or a launch."""
        x_bar = params.x_bar
        dt = x_bar.dtype
        cl = jnp.concatenate([x_bar[0:6], jnp.zeros(3, dt), x_bar[8:11], x_bar[11:12]])
        x0 = cl_to_inertial(cl, params.R_CB, jnp.zeros((), dt))
        if self.kind != "launch":
            return x0
        k1, k2 = jax.random.split(key)
        d = jax.random.normal(k1, (3,), dt)
        d = d / jnp.linalg.norm(d)
        w_bar = jnp.linalg.norm(x_bar[8:11])
        ang = jax.random.uniform(k2, (), dt, 0, 2 * jnp.pi)
        a = jnp.deg2rad(self.launch_roll_pitch_deg)
        cl = cl.at[6].set(a * jnp.cos(ang)).at[7].set(a * jnp.sin(ang))
        cl = cl.at[9:12].add(self.launch_rate_fraction * w_bar * d)
        cl = cl.at[3:6].set(0.0)
        return cl_to_inertial(cl, params.R_CB, jnp.zeros((), dt))

    def reference_components(self, t) -> list | None:
        """The reference ``s_ref^E(t)`` (m) as 3 scalars (struct of arrays), None where it is zero (hover,
        launch)."""
        if self.kind != "step":
            return None
        t = jnp.asarray(t)
        if self.step_ramp_s > 0:
            on = jnp.clip((t - self.step_time) / self.step_ramp_s, 0.0, 1.0)
        else:
            on = (t >= self.step_time).astype(t.dtype)
        return [a * on for a in self.step_size]

    def reference(self, t):
        ref = self.reference_components(jnp.asarray(t, jnp.result_type(float)))
        return jnp.zeros(3) if ref is None else jnp.stack(ref)

    def step_stats(self, params: PlantParams, x, command, u, t):
        sat, du = thrust_stats(jax.tree.map(unstack, plant_terms(params)), u)
        return {"saturated": sat.astype(x.dtype), "u": du, "u2": du * du}

    def final_stats(self, params: PlantParams, x, ref):
        dist = jnp.linalg.norm(x[0:3] - ref)
        return {"failed": ~(dist <= self.failure_distance), "distance": dist}

    def diverged(self, params: PlantParams, x):
        return ~within_bounds(unstack(x))

    def record(self, params: PlantParams, x, command, t):
        R = quat_to_rotmat(x[6:10])  # R^EB
        roll = jnp.arctan2(-R[1, 2], R[2, 2])  # Euler (1,2,3) angles from E to B (Fig. 8)
        pitch = jnp.arcsin(jnp.clip(R[0, 2], -1, 1))
        return {"s_E": x[0:3], "roll_pitch": jnp.stack([roll, pitch]), "omega_B": x[10:13], "f": x[13],
                "f_com": command}


def build(mc: MonteCarloConfig | dict, control: ControlConfig, opts: ModelOptions = DEFAULT_OPTIONS):
    """The static (plant, controller, scenario) triple of a ``montecarlo:`` block (or its
    :meth:`~mcdesign.monospinner.schema.MonteCarloConfig.settings`) at the control rate of ``control``."""
    if isinstance(mc, MonteCarloConfig):
        mc = mc.settings()
    dt = control.period_s
    n_steps = int(round(mc["duration_s"] / dt))
    every = mc["record_every"]
    n_steps = max(every, (n_steps // every) * every)
    plant = MonospinnerPlant(opts, MonospinnerPerturbation(**mc["perturbation"]), mc["noise"])
    scen = MonospinnerScenario(dt=dt, n_steps=n_steps, substeps=mc["substeps"], record_every=every,
                               kind=mc["scenario"], failure_distance=mc["failure_distance"], step_time=mc["step_time"],
                               step_size=mc["step_size"], step_ramp_s=mc["step_ramp_s"], launch_rate_fraction=mc["launch_rate_fraction"],
                               launch_roll_pitch_deg=mc["launch_roll_pitch_deg"])
    return plant, LQGController(), scen
