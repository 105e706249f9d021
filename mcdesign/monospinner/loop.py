"""The Monospinner behind the engine seam (Section 5.2.2): nonlinear plant (1)-(8) + motor (42), the nominal
discrete LQG controller (49)-(50), scenarios (hover, Fig. 7; reference step, Fig. 8; hand launch, Fig. 9),
perturbations, and the per-cell Monte Carlo evaluation used by sweeps.

Closed loop at the control rate (zero-order hold, ``substeps`` RK4 steps per period):

* measurement (47)-(48): the true inertial state is mapped to the nominal C/L coordinates of (58) (the C frame
  of the *nominal* design; the L frame's yaw only moves psi, which is not measured, so the mapping needs no
  clock), deviations from the nominal equilibrium, plus Gaussian noise ``diag(sigma_meas)``. The position error
  is taken relative to the reference ``s_ref^E``: ``s^C = R^CE (s^E - s_ref^E)``;
* estimator (49): ``x_hat = (I - K_f C)(A_d x_hat + B_d u_prev) + K_f z`` with ``u_prev`` the command the
  controller sent (after clipping): the physically realizable variant (the estimator cannot know the actuator
  noise; eq. (52) as printed feeds it the true input, the difference in std(u) is ~1e-5 N);
* control (50): ``u = -K_d x_hat``; the plant receives ``f_com = clip(f_bar + u + w_act, 0, max_thrust)``;
* failure: the final distance to the reference exceeds ``failure_distance`` (5 m), or the lane diverged or
  became non-finite (frozen in its lane by the engine).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from ..cache import exported_program
from ..config import SEED_MAX, ConfigError
from ..engine import monte_carlo, vehicle_keys
from ..rotations import inv3, quat_to_rotmat
from ..sweeps import Stage, shard
from .analysis import design
from .dynamics import DEFAULT_OPTIONS, ModelOptions, cl_to_inertial, inertial_dynamics, inertial_to_cl
from .fused import FusedRun, fused_advance, fused_result, fused_start
from .saturation import MEASURED, DiscreteController, discrete_controller
from .schema import ControlConfig, DesignConfig, MonteCarloConfig
from .vehicle import VehicleParams, vehicle_with_point

__all__ = ["choose_implementation", "PlantParams", "ControllerParams", "MonospinnerPlant", "LQGController", "MonospinnerScenario",
           "MonospinnerPerturbation", "inertia_nonphysical", "nonphysical_count", "nominal_closed_loop", "build", "summarize", "vehicle_outcomes", "perturbation_draws", "cell_montecarlo",
           "montecarlo_stage"]


class PlantParams(NamedTuple):
    vehicle: VehicleParams
    R_CB: jax.Array  # nominal C frame (13)-(14)
    x_bar: jax.Array  # (12,) nominal equilibrium in state order (58) (s, v, phi, theta, p, q, r, f)
    meas_std: jax.Array  # (9,)
    act_std: jax.Array  # ()
    inertia_inv: jax.Array  # (3, 3) I_B^-1 of ``vehicle`` (kept consistent by ``perturb``)


class ControllerParams(NamedTuple):
    A_d: jax.Array
    B_d: jax.Array
    C_d: jax.Array
    K_d: jax.Array
    K_f: jax.Array
    f_bar: jax.Array
    max_thrust: jax.Array
    s_bar_C: jax.Array


def _mask():
    return np.array(MEASURED)


#: Relative tolerance of :func:`inertia_nonphysical` (times the trace of I_B): absorbs the rounding of a planar body
#: that sits on the triangle bound (float32 eigenvalues are good to a few 1e-7 of the trace).
NONPHYSICAL_RTOL = 1e-5


def inertia_nonphysical(inertia_B) -> jax.Array:
    """Whether an inertia matrix I_B (kg m^2, B frame, symmetrized) is not that of a rigid body: not positive
    definite (smallest eigenvalue <= 0) or its principal moments break the triangle inequality
    ``lam_3 <= lam_1 + lam_2`` (ascending; a planar body has equality) by more than :data:`NONPHYSICAL_RTOL`
    times the trace."""
    lam = jnp.linalg.eigvalsh(0.5 * (inertia_B + inertia_B.T))
    tol = NONPHYSICAL_RTOL * jnp.sum(jnp.abs(lam))
    return (lam[0] <= 0) | (lam[2] - lam[0] - lam[1] > tol)


@dataclasses.dataclass(frozen=True)
class MonospinnerPerturbation:
    """Relative half-ranges of the uniform perturbations of Section 5.2.2 (a documented choice, not the paper's),
    and the model of the inertia perturbation (``inertia_model``; ``a = inertia``, ``U`` uniform draws):

    * ``principal``: each principal moment of I_B times ``1 + U(-a, a)``, the largest capped at the sum of the
      other two (a planar body sits on that bound), so the perturbed inertia stays symmetric positive definite
      and physical; ``inertia_axes_deg``: the principal axes turned by a random rotation (axis uniform on the
      sphere, angle ``U(0, inertia_axes_deg)``);
    * ``entries``: each independent entry of I_B (Ixx, Iyy, Izz, Ixy, Ixz, Iyz, in the B frame; in that order
      from one ``(6,)`` uniform draw) times ``1 + a U(-1, 1)``; zero entries stay zero. The draw is simulated
      *as drawn*, as studies that perturb entries do: a draw that breaks the triangle inequality (about half of
      them for this nearly planar body, whose Izz is Ixx + Iyy) still flies with positive moments, a draw that
      is not positive definite has a body axis with negative or zero inertia and typically diverges, which
      counts as a failure. :func:`inertia_nonphysical` flags both; the Monte Carlo stage counts them per cell
      (``inertia_draws_nonphysical``);
    * ``rotated``: an axis error of exactly ``inertia_axes_deg`` degrees: ``I_B' = R I_B R^T`` with ``R`` the
      rotation by the angle ``inertia_axes_deg`` about an axis drawn uniformly on the sphere (Rodrigues), so the
      principal moments stay the nominal ones and the principal frame is turned by exactly that angle; 0 gives
      the nominal I_B bit for bit. ``inertia`` is not used (the config requires 0).

    ``mass``, ``drag``: ``1 + U(-a, a)`` factors (drag per axis). Keys: ``split(key, 5)`` gives the inertia
    draw (k1), mass (k2), drag (k3), the rotation angle of ``principal`` (k4), the rotation axis (k5).
    """

    inertia: float = 0.03
    inertia_axes_deg: float = 0.0
    mass: float = 0.05
    drag: float = 0.2
    inertia_model: str = "principal"

    def apply(self, v: VehicleParams, key) -> VehicleParams:
        dt = v.inertia_B.dtype
        k1, k2, k3, k4, k5 = jax.random.split(key, 5)
        u = lambda k, shape, a: 1.0 + jnp.asarray(a, dt) * jax.random.uniform(k, shape, dt, -1.0, 1.0)  # noqa: E731
        mass, drag = v.mass * u(k2, (), self.mass), v.drag_B * u(k3, (3,), self.drag)
        if self.inertia_model == "entries":
            f = u(k1, (6,), self.inertia)
            I = v.inertia_B
            d = jnp.diag(I) * f[0:3]
            xy, xz, yz = I[0, 1] * f[3], I[0, 2] * f[4], I[1, 2] * f[5]
            inertia = jnp.stack([jnp.stack([d[0], xy, xz]), jnp.stack([xy, d[1], yz]), jnp.stack([xz, yz, d[2]])])
            return v._replace(inertia_B=inertia, mass=mass, drag_B=drag)
        if self.inertia_model not in ("principal", "rotated"):
            raise ValueError(f"inertia_model must be principal, entries or rotated, got {self.inertia_model!r}")
        axis = jax.random.normal(k5, (3,), dt)
        axis = axis / jnp.linalg.norm(axis)
        K = jnp.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        ang = jnp.deg2rad(jnp.asarray(self.inertia_axes_deg, dt))
        if self.inertia_model == "principal":  # a turn by U(0, inertia_axes_deg)
            ang = ang * jax.random.uniform(k4, (), dt)
        # exactly the identity at angle 0 (sin 0 = 1 - cos 0 = 0)
        Rr = jnp.eye(3, dtype=dt) + jnp.sin(ang) * K + (1 - jnp.cos(ang)) * K @ K
        if self.inertia_model == "rotated":
            inertia = Rr @ v.inertia_B @ Rr.T
            return v._replace(inertia_B=0.5 * (inertia + inertia.T), mass=mass, drag_B=drag)
        lam, Q = jnp.linalg.eigh(v.inertia_B)
        lam = lam * u(k1, (3,), self.inertia)
        lam = jnp.sort(lam)
        lam = lam.at[2].set(jnp.minimum(lam[2], lam[0] + lam[1]))
        Q = Rr @ Q
        inertia = (Q * lam) @ Q.T
        inertia = 0.5 * (inertia + inertia.T)
        return v._replace(inertia_B=inertia, mass=mass, drag_B=drag)


@dataclasses.dataclass(frozen=True)
class MonospinnerPlant:
    """Nonlinear plant (1)-(8) + motor (42); state: inertial 14-vector of :mod:`mcdesign.monospinner.dynamics`."""

    opts: ModelOptions = DEFAULT_OPTIONS
    perturbation: MonospinnerPerturbation = MonospinnerPerturbation()
    noise: bool = True

    def dynamics(self, params: PlantParams, x, u):
        return inertial_dynamics(params.vehicle, x, u, self.opts, params.inertia_inv)

    def actuate(self, params: PlantParams, command, key):
        w = params.act_std * jax.random.normal(key, (), command.dtype) if self.noise else 0.0
        return jnp.clip(command + w, 0.0, params.vehicle.max_thrust)

    def measure(self, params: PlantParams, x, key):
        """``(z_rest, s_C, R_CE)``: noisy (phi, theta, p, q, r, f) deviations, noisy CoM position in the nominal C
        frame (before subtracting the reference) and the attitude needed to express the reference there."""
        cl = inertial_to_cl(x, params.R_CB, jnp.zeros((), x.dtype))
        R_CE = params.R_CB @ quat_to_rotmat(x[6:10]).T
        n = params.meas_std * jax.random.normal(key, (9,), x.dtype) if self.noise else jnp.zeros(9, x.dtype)
        rest = jnp.concatenate([cl[6:8], cl[9:12], cl[12:13]]) - params.x_bar[6:12]
        return {"s_C": cl[0:3] + n[0:3], "rest": rest + n[3:9], "R_CE": R_CE}

    def perturb(self, params: PlantParams, key):
        v = self.perturbation.apply(params.vehicle, key)
        return params._replace(vehicle=v, inertia_inv=inv3(v.inertia_B))


@dataclasses.dataclass(frozen=True)
class LQGController:
    """Steady-state Kalman filter (49) + discrete LQR (50). State ``(x_hat (12), u_prev ())``."""

    def _z(self, p: ControllerParams, y, ref):
        ds = y["s_C"] - y["R_CE"] @ jnp.asarray(ref, y["s_C"].dtype) - p.s_bar_C
        return jnp.concatenate([ds, y["rest"]])

    def init(self, p: ControllerParams, y0, ref0):
        z = self._z(p, y0, ref0)
        return (p.C_d.T @ z, jnp.zeros((), z.dtype))

    def step(self, p: ControllerParams, state, y, ref, t):
        x_hat, u_prev = state
        z = self._z(p, y, ref)
        pred = p.A_d @ x_hat + p.B_d * u_prev
        x_hat = pred + p.K_f @ (z - p.C_d @ pred)
        u = -p.K_d @ x_hat
        f_com = jnp.clip(p.f_bar + u, 0.0, p.max_thrust)
        return (x_hat, f_com - p.f_bar), p.f_bar + u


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

    def reference(self, t):
        if self.kind == "step":
            t = jnp.asarray(t)
            if self.step_ramp_s > 0:
                on = jnp.clip((t - self.step_time) / self.step_ramp_s, 0.0, 1.0)
            else:
                on = (t >= self.step_time).astype(jnp.result_type(float))
            return jnp.asarray(self.step_size) * on
        return jnp.zeros(3)

    def step_stats(self, params: PlantParams, x, command, u, t):
        sat = (u >= params.vehicle.max_thrust) | (u <= 0)  # the applied thrust command was clipped
        du = u - params.x_bar[11]  # u_true of (50), N
        return {"saturated": sat.astype(x.dtype), "u": du, "u2": du * du}

    def final_stats(self, params: PlantParams, x, ref):
        dist = jnp.linalg.norm(x[0:3] - ref)
        return {"failed": ~(dist <= self.failure_distance), "distance": dist}

    def diverged(self, params: PlantParams, x):
        return (jnp.linalg.norm(x[0:3]) > 1e4) | (jnp.linalg.norm(x[10:13]) > 1e4)

    def record(self, params: PlantParams, x, command, t):
        R = quat_to_rotmat(x[6:10])  # R^EB
        roll = jnp.arctan2(-R[1, 2], R[2, 2])  # Euler (1,2,3) angles from E to B (Fig. 8)
        pitch = jnp.arcsin(jnp.clip(R[0, 2], -1, 1))
        return {"s_E": x[0:3], "roll_pitch": jnp.stack([roll, pitch]), "omega_B": x[10:13], "f": x[13],
                "f_com": command}


def nominal_closed_loop(d, noise: dict, control: dict):
    """Plant and controller parameters of a :class:`mcdesign.monospinner.analysis.NominalDesign` (jittable)."""
    dtype = d.lin.A_c.dtype
    dc: DiscreteController = discrete_controller(d.lin.A_c, d.lin.B_c, 1.0 / control["rate_hz"], control["lqr_costs"],
                                                 jnp.asarray(noise["measurement"], dtype),
                                                 jnp.asarray(noise["actuator"], dtype),
                                                 noise.get("extra_rate_process_noise", 0.0))
    eq = d.eq
    x_bar = jnp.concatenate([eq.x[0:8], eq.x[9:12], jnp.atleast_1d(eq.f)])
    pp = PlantParams(d.params, eq.R_CB, x_bar, jnp.asarray(noise["measurement"], dtype),
                     jnp.asarray(noise["actuator"], dtype), inv3(d.params.inertia_B))
    cp = ControllerParams(dc.A_d, dc.B_d, dc.C_d, dc.K_d, dc.K_f, eq.f, d.params.max_thrust, eq.s_C)
    return pp, cp, dc.ok


# ------------------------------------------------------------------------------------------------------------
# config and sweep stage
# ------------------------------------------------------------------------------------------------------------

def build(mc: MonteCarloConfig | dict, control: ControlConfig | dict, opts: ModelOptions = DEFAULT_OPTIONS):
    """The static (plant, controller, scenario) triple of a ``montecarlo:`` block (or its
    :meth:`~mcdesign.monospinner.schema.MonteCarloConfig.settings`) at the control rate of ``control``."""
    if isinstance(mc, MonteCarloConfig):
        mc = mc.settings()
    if isinstance(control, ControlConfig):
        control = control.as_dict()
    dt = 1.0 / control["rate_hz"]
    n_steps = int(round(mc["duration_s"] / dt))
    every = mc["record_every"]
    n_steps = max(every, (n_steps // every) * every)
    plant = MonospinnerPlant(opts, MonospinnerPerturbation(**mc["perturbation"]), mc["noise"])
    scen = MonospinnerScenario(dt=dt, n_steps=n_steps, substeps=mc["substeps"], record_every=every,
                               kind=mc["scenario"], failure_distance=mc["failure_distance"], step_time=mc["step_time"],
                               step_size=mc["step_size"], step_ramp_s=mc["step_ramp_s"], launch_rate_fraction=mc["launch_rate_fraction"],
                               launch_roll_pitch_deg=mc["launch_roll_pitch_deg"])
    return plant, LQGController(), scen


def summarize(res, n_steps: int) -> dict:
    """Per-cell numbers from a batch of rollouts with a leading vehicle axis."""
    dist = res.final_stats["distance"]
    return {"failures": jnp.sum(res.failed).astype(jnp.int32),
            "median_final_distance": jnp.nanmedian(jnp.where(res.finite, dist, jnp.inf)),
            "saturated_fraction": jnp.mean(res.step_stats["saturated"]) / n_steps,
            "u_std": jnp.sqrt(jnp.mean(res.step_stats["u2"] / n_steps - (res.step_stats["u"] / n_steps) ** 2)),
            "nonfinite": jnp.sum(~res.finite).astype(jnp.int32)}


def vehicle_outcomes(res) -> dict:
    """Per-vehicle outcomes of a batch of rollouts (leading vehicle axis): ``final_distance`` (m) from the
    reference at the end of the run and ``failed`` (the failure criterion of Section 5.2.2)."""
    return {"final_distance": res.final_stats["distance"], "failed": res.failed}


def perturbation_draws(plant: MonospinnerPlant, pp: PlantParams, keys) -> dict:
    """The perturbed parameters of the vehicles ``keys`` (``(V, 2)``) of one cell, drawn as the engine draws them
    (:func:`mcdesign.engine.monte_carlo` splits each key into a perturbation key and a rollout key):
    ``vehicle_mass`` (kg), ``vehicle_inertia_moments`` (the principal moments of I_B in ascending order, kg m^2)
    and ``vehicle_drag_factor`` (the factor on each diagonal entry of K_d^B in (7), 1; NaN where the nominal
    entry is zero)."""
    nominal_drag = pp.vehicle.drag_B

    def one(key):
        kp, _ = jax.random.split(key)
        v = plant.perturb(pp, kp).vehicle
        factor = jnp.where(nominal_drag != 0, v.drag_B / jnp.where(nominal_drag != 0, nominal_drag, 1.0), jnp.nan)
        return {"vehicle_mass": v.mass, "vehicle_inertia_moments": jnp.linalg.eigvalsh(v.inertia_B),
                "vehicle_drag_factor": factor}

    return jax.vmap(one)(keys)


def nonphysical_count(plant: MonospinnerPlant, pp: PlantParams, keys) -> jax.Array:
    """How many of the vehicles ``keys`` (``(V, 2)``) of one cell get a perturbed inertia that is not physical
    (:func:`inertia_nonphysical`), drawn as the engine draws them (perturbation key = first half of each key's
    split); int32. Zero for the ``principal`` and ``rotated`` models by construction."""
    def one(key):
        kp, _ = jax.random.split(key)
        return inertia_nonphysical(plant.perturb(pp, kp).vehicle.inertia_B)

    return jnp.sum(jax.vmap(one)(keys)).astype(jnp.int32)


def cell_montecarlo(plant, controller, scenario, pp: PlantParams, cp: ControllerParams, keys, mc_dtype,
                    record: bool = False):
    """All vehicles of one cell (cast to ``mc_dtype`` for the simulation)."""
    pp = jax.tree.map(lambda a: a.astype(mc_dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, pp)
    cp = jax.tree.map(lambda a: a.astype(mc_dtype), cp)
    res = monte_carlo(plant, controller, scenario, pp, cp, keys, record=record)
    return summarize(res, scenario.n_steps), res


def _over_local_devices(fn, in_specs):
    """``fn`` split over the local devices along its cells axis with ``shard_map`` (the fused kernel is one
    custom call that XLA cannot partition); ``fn`` itself on one device."""
    devs = jax.local_devices()
    if len(devs) == 1:
        return fn
    return jax.shard_map(fn, mesh=Mesh(np.array(devs), ("cells",)), in_specs=in_specs,
                         out_specs=PartitionSpec("cells"))


def choose_implementation(requested: str, opts: ModelOptions, native: bool) -> str:
    """The Monte Carlo implementation a sweep uses: ``engine`` or ``fused`` as requested; for ``auto`` the fused
    step wherever it applies (the native plant with the default model options) and the engine elsewhere (the
    MJX simulator, other model options).

    The choice does not depend on the machine: the fused step runs as a Triton kernel on GPUs and under
    ``lax.scan`` elsewhere (:func:`mcdesign.monospinner.fused.default_impl`), with the same noise stream in
    both, so a sweep gives the same draws on a laptop and on a GPU, and a resumed sweep never mixes the
    engine's stream with the kernel's. It is also the faster one end to end on both: 2-5x the engine's
    vehicle-steps/s on a 2-core CPU, 10x and more on an H100 (``benchmarks/RESULTS.md``)."""
    if requested != "auto":
        return requested
    return "fused" if native and opts == DEFAULT_OPTIONS else "engine"


def _nominal_fn(opts: ModelOptions, vary: str | None, dtype, estimator_input: str):
    """``(numbers, xy (2,), guess) -> (PlantParams, ControllerParams, ok)``: the nominal design of one cell (the
    varied point at ``xy``, m; with ``vary=None`` the explicit vehicle ``numbers["params"]``, ``xy`` unused) and
    its discrete controller (46), (49), (50) at ``numbers["rate_hz"]``."""
    def nominal(numbers, xy, guess):
        if vary is None:
            p = numbers["params"].astype(dtype)
        else:
            z = jnp.asarray(numbers["z"], xy.dtype)
            p = vehicle_with_point(numbers["components"], numbers["aero"], vary, jnp.stack([xy[0], xy[1], z]), dtype)
        d = design(p, numbers["lqr_costs"], opts, omega_guess=guess)
        control = {"rate_hz": jnp.asarray(numbers["rate_hz"], dtype), "lqr_costs": numbers["lqr_costs"],
                   "estimator_input": estimator_input}
        pp, cp, ok = nominal_closed_loop(d, numbers["noise"], control)
        return pp, cp, ok & d.hover.ok

    return nominal


def _nominal_program(opts: ModelOptions, vary: str | None, dtype, estimator_input: str):
    """:func:`_nominal_fn` over a chunk of cells: ``(numbers, xy (n, 2), guess (n, 3))``; every number, the
    control rate included, is an argument (traced inside :func:`_chunk_program`)."""
    nominal = _nominal_fn(opts, vary, dtype, estimator_input)

    def nominal_cells(numbers, xy, guess):
        return jax.vmap(lambda a, g: nominal(numbers, a, g))(xy, guess)

    return nominal_cells


PROGRESS_PARTS = 10
"""Consecutive parts of the horizon in which a fused Monte Carlo chunk runs, reporting progress after each."""


def _cast(tree, dtype):
    """The floating leaves of ``tree`` cast to ``dtype``."""
    return jax.tree.map(lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)


def _perturbed(plant: MonospinnerPlant, numbers) -> MonospinnerPlant:
    """``plant`` with the perturbation sizes ``numbers["perturbation"]`` (arguments of the programs)."""
    return dataclasses.replace(plant, perturbation=dataclasses.replace(plant.perturbation, **numbers["perturbation"]))


def _draw_outputs(plant_n: MonospinnerPlant, pp: PlantParams, ok, keys, mc_dtype, per_vehicle: bool) -> dict:
    """The chunk's outputs that come from the vehicles drawn, not from their rollouts: ``mc_controller_ok``,
    ``inertia_draws_nonphysical`` and with ``per_vehicle`` the :func:`perturbation_draws`."""
    s = {"mc_controller_ok": ok,
         "inertia_draws_nonphysical": jax.vmap(lambda p, k: nonphysical_count(plant_n, p, k))(_cast(pp, mc_dtype),
                                                                                                keys)}
    if per_vehicle:
        s.update(jax.vmap(lambda p, k: perturbation_draws(plant_n, p, k))(pp, keys))
    return s


def _static_key(opts, vary, dtype, estimator_input, plant, scen, nveh, mc_dtype, per_vehicle) -> str:
    return (f"{opts!r}-{vary}-{dtype.name}-{estimator_input}-{plant!r}-{scen!r}-{nveh}-{mc_dtype.name}-"
            f"{per_vehicle}")


@functools.lru_cache(maxsize=32)
def _chunk_program(opts: ModelOptions, vary: str | None, dtype, estimator_input: str, plant: MonospinnerPlant,
                   scen: MonospinnerScenario, nveh: int, mc_dtype, per_vehicle: bool, simulate=None):
    """The engine's Monte Carlo chunk as one program: the nominal designs (:func:`_nominal_program`) and the
    rollouts of their vehicles (``simulate``, default :func:`cell_montecarlo`),
    ``(design_numbers, mc_numbers, xy (n, 2), guess (n, 3), cells (n,)) -> dict``. The perturbation sizes
    (``mc_numbers["perturbation"]``, replacing those of ``plant``) and the seed's root key
    (``mc_numbers["root_key"]``) are arguments, so sweeps and grid groups that differ only in them share one
    compilation. With the native plant it is an :func:`mcdesign.cache.exported_program` (a later run skips
    tracing it)."""
    nominal_cells = _nominal_program(opts, vary, dtype, estimator_input)
    ctrl = LQGController()

    def montecarlo_chunk(design_numbers, mc_numbers, xy, guess, cells):
        pp, cp, ok = nominal_cells(design_numbers, xy, guess)
        plant_n = _perturbed(plant, mc_numbers)
        if simulate is None:
            def sim(pp, cp, keys, mc_dtype, record=False):
                return cell_montecarlo(plant_n, ctrl, scen, pp, cp, keys, mc_dtype, record=record)
        else:
            sim = simulate

        def simulate_cell(pp, cp, keys):
            summary, res = sim(pp, cp, keys, mc_dtype)
            return {**summary, **(vehicle_outcomes(res) if per_vehicle else {})}

        keys = vehicle_keys(mc_numbers["root_key"], cells, nveh)
        return {**jax.vmap(simulate_cell)(pp, cp, keys), **_draw_outputs(plant_n, pp, ok, keys, mc_dtype, per_vehicle)}

    program = jax.jit(montecarlo_chunk)
    if simulate is not None:
        return program
    return exported_program(program, "monospinner-montecarlo", _static_key(opts, vary, dtype, estimator_input, plant,
                                                                           scen, nveh, mc_dtype, per_vehicle))


class _FusedPrograms(NamedTuple):
    """A fused Monte Carlo chunk as three programs (each an :func:`mcdesign.cache.exported_program` where it can
    be exported), so that the horizon runs in parts with progress between them:

    * ``start(design_numbers, mc_numbers, xy (n, 2), guess (n, 3), cells (n,)) -> {"run", "draws"}``: the
      nominal designs, the perturbed vehicles and the initial carry (:func:`mcdesign.monospinner.fused.fused_start`,
      as a dict of its fields) and the :func:`_draw_outputs`;
    * ``advance(run, start_step, stop_step) -> run``: :func:`mcdesign.monospinner.fused.fused_advance`, split over
      the local devices with ``shard_map``;
    * ``finish(run) -> dict``: the per-cell :func:`summarize` (and with ``per_vehicle`` the :func:`vehicle_outcomes`).
    """
    start: object
    advance: object
    finish: object


@functools.lru_cache(maxsize=32)
def _fused_programs(opts: ModelOptions, vary: str | None, dtype, estimator_input: str, plant: MonospinnerPlant,
                    scen: MonospinnerScenario, nveh: int, mc_dtype, per_vehicle: bool) -> _FusedPrograms:
    """The :class:`_FusedPrograms` of one static structure (arguments as :func:`_chunk_program`'s)."""
    nominal_cells = _nominal_program(opts, vary, dtype, estimator_input)
    key = _static_key(opts, vary, dtype, estimator_input, plant, scen, nveh, mc_dtype, per_vehicle)

    def montecarlo_start(design_numbers, mc_numbers, xy, guess, cells):
        pp, cp, ok = nominal_cells(design_numbers, xy, guess)
        plant_n = _perturbed(plant, mc_numbers)
        keys = vehicle_keys(mc_numbers["root_key"], cells, nveh)
        run = fused_start(plant_n, scen, pp, cp, keys, mc_dtype)
        return {"run": run._asdict(), "draws": _draw_outputs(plant_n, pp, ok, keys, mc_dtype, per_vehicle)}

    def montecarlo_advance(run, first, stop):
        return fused_advance(plant, scen, FusedRun(**run), first, stop, mc_dtype)._asdict()

    advance = _over_local_devices(montecarlo_advance, (PartitionSpec("cells"), PartitionSpec(), PartitionSpec()))

    def montecarlo_finish(run):
        def per_cell(r):
            return {**summarize(r, scen.n_steps), **(vehicle_outcomes(r) if per_vehicle else {})}

        return jax.vmap(per_cell)(fused_result(scen, FusedRun(**run)))

    return _FusedPrograms(exported_program(jax.jit(montecarlo_start), "monospinner-montecarlo-start", key),
                          exported_program(jax.jit(advance), "monospinner-montecarlo-advance", key),
                          exported_program(jax.jit(montecarlo_finish), "monospinner-montecarlo-finish", key))


def _fused_chunk(programs: _FusedPrograms, design_numbers, mc_numbers, n_steps: int, args):
    """A generator over the :data:`PROGRESS_PARTS` parts of a fused chunk's horizon (``args``: the sharded
    ``(xy, guess, cells)``): it yields the fraction of the steps done after each part and returns the chunk's
    arrays (numpy).

    Why parts and not a callback from inside the one program (``jax.debug.callback`` in the time loop): a
    callback cannot be exported (:mod:`mcdesign.cache` would trace the program in every run, seconds on a
    CPU), has no counterpart inside the Triton kernel's own time loop, and is a side effect in the loop body.
    Why not smaller chunks: each chunk repeats the whole loop's per-step overhead, which is what the default
    config's single chunk saves (``montecarlo.chunk_cells``). The parts run the same step function over
    consecutive step ranges (the step index sets the time and the noise draws), so the carry, and every
    result, is the one of a single call; each part reads and writes the lanes' carry once (31 numbers per
    lane). The next part is dispatched before waiting for the last, so the device never waits for the host."""
    out = programs.start(design_numbers, mc_numbers, *args)
    run = out["run"]
    bounds = np.unique(np.round(np.linspace(0, n_steps, PROGRESS_PARTS + 1)).astype(np.int64))
    pending = None
    for first, stop in zip(bounds[:-1], bounds[1:]):
        run = programs.advance(run, np.int32(first), np.int32(stop))
        if pending is not None:
            jax.block_until_ready(pending[0])
            yield pending[1] / n_steps
        pending = (run, int(stop))
    result = {**programs.finish(run), **out["draws"]}
    result = jax.device_get(result)  # one transfer of every array
    yield 1.0
    return result


def montecarlo_stage(setup, dcfg: DesignConfig | None, mc: MonteCarloConfig, xy_all: np.ndarray, seed: int, dtype, *,
                     simulate=None, name: str = "montecarlo", label: str = "Monte Carlo", per_vehicle: bool = False):
    """Sweep stage 3 (:class:`mcdesign.sweeps.Stage`): the Monte Carlo of every cell with a hover solution and a
    controllable linear model, and ``record(n) -> dict`` recording ``n`` closed loops of ``design.chosen``.

    ``xy_all`` (n_cells, 2) holds every cell's position (m). With ``dcfg=None`` the one cell is the explicit
    vehicle of ``setup`` (``xy_all`` unused, ``record`` flies that vehicle). ``simulate(pp, cp, keys, mc_dtype, record) ->
    (summary, rollouts)`` runs the vehicles of one cell; the default is the native engine
    (:func:`cell_montecarlo`); :mod:`mcdesign.monospinner.mjx` passes its MJX simulator.

    With ``per_vehicle`` each cell's arrays also hold one row per vehicle (shape ``(V,)`` or ``(V, 3)`` per
    cell): :func:`vehicle_outcomes` (``final_distance``, ``failed``) and :func:`perturbation_draws`
    (``vehicle_mass``, ``vehicle_inertia_moments``, ``vehicle_drag_factor``); the stage name gets the suffix
    ``_per_vehicle`` so checkpoints of a run without them are never reused.
    """
    mc_dtype = jnp.float32 if mc.precision == "float32" else jnp.float64
    fused = choose_implementation(mc.implementation, setup.opts, simulate is None) == "fused"
    if fused and (simulate is not None or setup.opts != DEFAULT_OPTIONS):
        raise ConfigError("montecarlo.implementation", "fused runs the native backend with the default model "
                          "options (norm drag, spin-up torque); use implementation: engine here")
    plant, ctrl, scen = build(mc, setup.control, setup.opts)
    nveh = mc.vehicles
    sizes = {k: v for k, v in mc.settings()["perturbation"].items() if k != "inertia_model"}
    estimator_input = str(setup.control.get("estimator_input", "true"))
    if dcfg is None:
        vary, vehicle_numbers, chosen = None, {"params": setup.params()}, np.zeros(2)
    else:
        comp, aero = setup.vehicle_data
        vary, chosen = dcfg.vary, dcfg.chosen
        vehicle_numbers = {"components": comp, "aero": jax.tree.map(jnp.asarray, aero), "z": jnp.asarray(dcfg.z)}
    design_numbers = {**vehicle_numbers, "lqr_costs": jax.tree.map(jnp.asarray, setup.control["lqr_costs"]),
                      "noise": jax.tree.map(jnp.asarray, setup.noise),
                      "rate_hz": jnp.asarray(float(setup.control["rate_hz"]))}
    mc_numbers = {"perturbation": jax.tree.map(jnp.asarray, sizes), "root_key": jax.random.PRNGKey(seed)}
    structure = dataclasses.replace(plant, perturbation=MonospinnerPerturbation(inertia_model=plant.perturbation.inertia_model))
    nominal = functools.partial(_nominal_fn(setup.opts, vary, dtype, estimator_input), design_numbers)

    statics = (setup.opts, vary, jnp.dtype(dtype), estimator_input, structure, scen, nveh, jnp.dtype(mc_dtype),
               bool(per_vehicle))

    def simulate_recorded(pp, cp, keys):
        if simulate is not None:
            return simulate(pp, cp, keys, mc_dtype, record=True)
        return cell_montecarlo(plant, ctrl, scen, pp, cp, keys, mc_dtype, record=True)

    def chunk_arguments(cells, done):
        xy = jnp.asarray(xy_all[cells], dtype)
        g = jnp.asarray(done["omega_BE_B"][cells], dtype)
        return shard((xy, g, jnp.asarray(cells, jnp.int32)))

    if fused:
        programs = _fused_programs(*statics)

        def compute(cells, done):
            return _fused_chunk(programs, design_numbers, mc_numbers, scen.n_steps, chunk_arguments(cells, done))
    else:
        program = _chunk_program(*statics, simulate)

        def compute(cells, done):
            return jax.device_get(program(design_numbers, mc_numbers, *chunk_arguments(cells, done)))

    def select(done):
        return np.flatnonzero(done["hover_ok"] & done["controllable"])

    if per_vehicle:
        name, label = f"{name}_per_vehicle", f"{label}, per vehicle"
    stage = Stage(name, f"{label} ({nveh} vehicles x {scen.n_steps} steps per cell)", mc.chunk_cells, compute,
                  select=select)

    def record(n: int) -> dict:
        pp, cp, _ = nominal(jnp.asarray(chosen, dtype), None)
        keys = vehicle_keys((seed + 1) % (SEED_MAX + 1), jnp.arange(1), n)[0]  # the sweep seed + 1 (wrapped)
        _, res = jax.jit(simulate_recorded)(pp, cp, keys)
        tr = jax.tree.map(np.asarray, res.trajectory)
        t = np.arange(tr["f"].shape[1]) * scen.dt * scen.record_every
        return {"t": t, **tr, "failed": np.asarray(res.failed)}

    return stage, record
