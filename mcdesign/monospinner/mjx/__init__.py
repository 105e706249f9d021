"""MuJoCo and MJX as an independent physics backend for the Monospinner.

Every ``mujoco`` import is inside a function (:mod:`.install`), so the rest of mcdesign runs without MuJoCo.
The modules: :mod:`.install` (the lazy imports), :mod:`.model` (MJCF, compiled mass properties, the
vehicle-dependent model fields), :mod:`.forces` (state mapping and force law), :mod:`.c_loop` (MuJoCo C with the
force law at every stage), :mod:`.plant` (MJX behind the engine seam), :mod:`.backend` (the sweep hook).

The MuJoCo model (MJCF written by :func:`vehicle_xml`)
------------------------------------------------------
* ``airframe``: a free body. From :class:`~mcdesign.monospinner.vehicle.VehicleParams` it carries an explicit
  ``<inertial>`` (mass m, full inertia I_B at the body origin = the CoM); from
  :class:`~mcdesign.monospinner.vehicle.Components` it carries one geom per component instead (tiny spheres with the
  point masses, thin cylinders with the rod masses rho L, radius 1e-6 m) and MuJoCo's compiler computes mass,
  CoM and inertia from them. Its frame is B (components: the design frame D, whose axes are B's).
* ``propeller``: a child body at r_P (components: at the propeller point), z axis along n_P, on a hinge whose
  axis is **-n_P**, so that the hinge velocity is the paper's Omega (the left-handed propeller spins at
  -Omega about n_P relative to the body). Its inertia is ``I_P n_P n_P^T`` and its mass 0, exactly mcdesign's
  idealized rotor. MuJoCo's compiler refuses a body whose principal moments violate A + B >= C, so the
  propeller is compiled as a thin disc (I_P/2, I_P/2, I_P; mass 1e-9) and the compiled ``body_inertia`` /
  ``body_mass`` / ``body_subtreemass`` are then set to the idealization (no constraint uses the stale
  ``invweight`` constants: contacts are off and there are no limits).
* actuators: ``motor`` (hinge, ``dyntype=filter`` with tau_mot, gain 0): its activation **is** the motor state
  f_P of (42), its control is the commanded thrust; ``spin`` (hinge torque motor); ``thrust`` (site
  transmission at the propeller site, gear ``(0, 0, 1, 0, 0, kappa)``: force f n_P and torque kappa f n_P,
  both on the propeller).
* forces evaluated at every integrator stage from the MuJoCo state (:func:`force_law`):
  thrust ``f = kappa_f rel |rel|`` with ``rel = Omega - n_P . omega`` (the propeller speed MuJoCo integrates);
  hinge torque ``kappa f + I_P f_dot / (2 sqrt(kappa_f f_P)) + k_s (sqrt(f_P / kappa_f) - rel)`` (feed-forward
  that keeps the propeller's absolute spin at ``sqrt(f_P / kappa_f)`` while f_P follows (42), plus a servo
  ``k_s = I_P / spin_time_constant`` that only removes integration drift: the manifold is invariant); airframe
  drag (7) as ``qfrc_applied`` on the free joint's rotational dofs (they are body-frame torques). The
  spin-up reaction and the gyroscopic torque of the spinning rotor on the airframe are MuJoCo's own.

State mapping (ours: 14-vector ``(s^E, v^E, q_EB, omega^B, f_P)``; MuJoCo: ``qpos (8) = (p, q, theta)``,
``qvel (7) = (p_dot (world), omega (body), Omega)``, ``act (1) = f_P``; ``c`` = the CoM in the airframe frame):
``s = p + R c``, ``v = p_dot + R (omega x c)``, ``q = q``, ``omega = omega``, ``f_P = act``; back:
``theta = 0`` (the rotor is axisymmetric), ``Omega = n_P . omega + sqrt(f_P / kappa_f)``.

Ways to run it
--------------------
* MuJoCo C (float64): ``mj_step`` with MuJoCo's RK4 integrator; the force law runs in an ``mjcb_control``
  callback, which MuJoCo calls at each of the four RK4 stages (:func:`simulate_open_loop_c`,
  :func:`closed_loop_c`).
* MJX (jit + vmap): :class:`MjxPlant` behind the engine seam; its ``dynamics`` is ``mjx.forward`` (mass
  matrix, bias forces, actuation, qacc) plus the same force law, integrated by the engine's RK4; a 16-vector
  state ``(qpos, qvel, act)``. Perturbed vehicles are batched by **replacing the model fields that matter,
  consistently, per vehicle** (:func:`model_fields`: airframe ``body_mass``, ``body_subtreemass``,
  ``body_inertia`` + ``body_iquat`` from the eigendecomposition of I_B, ``body_ipos``; propeller
  ``body_pos`` = r_P and ``body_inertia``; ``actuator_gear`` (kappa) and ``actuator_dynprm`` (tau_mot)) instead
  of MJX recomputing derived fields (it cannot, mujoco#1607). A test checks this against models compiled by
  MuJoCo per candidate.
* MuJoCo C through ``mujoco.rollout`` (threads), benchmark only: ``benchmarks/bench_mjx.py`` holds it (the
  force law and the controller evaluated once per control period in numpy and held over it).

:func:`montecarlo_simulator` is the per-cell simulator that :func:`mcdesign.monospinner.loop.montecarlo_stage` takes
for ``backend: mjx``.
"""

from .backend import montecarlo_simulator
from .c_loop import closed_loop_c, simulate_open_loop_c
from .forces import SPIN_TIME_CONSTANT, force_law, state_from_mujoco, state_to_mujoco
from .install import require_mujoco, versions
from .model import (
    AIRFRAME,
    FIELDS,
    MOTOR,
    PROPELLER,
    SPIN,
    THRUST,
    airframe_com,
    compiled_mass_properties,
    model_fields,
    model_from_components,
    model_from_vehicle,
    nominal_fields,
    vehicle_xml,
)
from .plant import MjxParams, MjxPlant, MjxScenario, mjx_closed_loop

__all__ = ["vehicle_xml", "model_from_vehicle", "model_from_components", "compiled_mass_properties", "airframe_com",
           "AIRFRAME", "PROPELLER", "MOTOR", "SPIN", "THRUST", "FIELDS", "model_fields", "nominal_fields",
           "SPIN_TIME_CONSTANT", "state_to_mujoco", "state_from_mujoco", "force_law", "simulate_open_loop_c",
           "closed_loop_c", "MjxParams", "MjxPlant", "MjxScenario", "mjx_closed_loop", "montecarlo_simulator",
           "versions", "require_mujoco"]
