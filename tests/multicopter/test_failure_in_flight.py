"""Rotor failure in flight (:class:`mcdesign.multicopter.loop.FailureInFlightPlant` and its controller and
scenario) against the two flights it must reduce to, a noise-free recovery into the relaxed hover, and the config
checks of ``montecarlo.failure``."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcdesign.config import ConfigError, load_yaml, validate_config
from mcdesign.engine import monte_carlo, vehicle_keys
from mcdesign.multicopter.analyze import keep_yaw_for
from mcdesign.multicopter.linear import StateLayout
from mcdesign.multicopter.loop import (
    FailureInFlightPlant,
    FailureInFlightScenario,
    HoverScenario,
    LQGController,
    MulticopterPlant,
    Perturbation,
    SwitchedLQGController,
    control_instant,
    failure_in_flight_closed_loop,
    nominal_closed_loop,
)
from mcdesign.multicopter.schema import MulticopterConfig
from mcdesign.multicopter.vehicle import with_failed
from mcdesign.rotations import quat_to_rotmat
from tests.multicopter.conftest import COSTS, NOISE, design, hover

RATE_HZ = 250.0
DT = 1.0 / RATE_HZ
NOISE_ARGS = {"measurement": jnp.asarray(NOISE["measurement"]), "actuator": NOISE["actuator"],
              "extra_rate_process_noise": 0.0}
#: the recovery of rotor 0's loss from the healthy hover needs a stiffer attitude loop than COSTS (with
#: roll_pitch 10 the thrusts saturate during the spin-up and the vehicle tumbles), and a stiffer position loop
#: settles it sooner (slowest mode 0.8 s instead of 1.4 s)
STIFF = {**COSTS, "position": 10.0, "roll_pitch": 100.0}


def _design(p, costs):
    h = hover(p)
    keep = keep_yaw_for("auto", h.omega)
    return StateLayout(4, keep), design(p, h, costs, keep_yaw=keep)


@pytest.fixture(scope="module")
def designs(quadrotor):
    """``{costs name: ((healthy layout, design), (rotor-0-failed layout, design))}``."""
    return {name: (_design(quadrotor, costs), _design(with_failed(quadrotor, [0]), costs))
            for name, costs in (("paper", COSTS), ("stiff", STIFF))}


def _hover_state(layout_design):
    layout, d = layout_design
    pp, _, _ = nominal_closed_loop(layout, d, NOISE_ARGS, {"rate_hz": RATE_HZ, "lqr_costs": COSTS})
    return HoverScenario().initial_state(pp, None)


def _in_flight(designs, fail_time, detect_time, x0, keys, costs=COSTS, noise=True, n_steps=100, record=False):
    healthy, failed = designs
    control = {"rate_hz": RATE_HZ, "lqr_costs": costs}
    pp, cp, ok = failure_in_flight_closed_loop(healthy, failed, NOISE_ARGS, control, fail_time, detect_time)
    assert bool(ok)
    pert = Perturbation() if noise else Perturbation(0.0, 0.0, 0.0, 0.0)
    plant = FailureInFlightPlant(MulticopterPlant(healthy[0], perturbation=pert, noise=noise),
                                 MulticopterPlant(failed[0], perturbation=pert, noise=noise), DT)
    scen = FailureInFlightScenario(HoverScenario(dt=DT, n_steps=n_steps))
    x0s = jnp.broadcast_to(x0, (keys.shape[0], *x0.shape))
    run = jax.jit(lambda pp, cp, k, x0s: monte_carlo(plant, SwitchedLQGController(DT), scen, pp, cp, k, x0=x0s,
                                                     record=record))
    return run(pp, cp, keys, x0s)


def _from_start(layout_design, keys, n_steps=100):
    layout, d = layout_design
    pp, cp, ok = nominal_closed_loop(layout, d, NOISE_ARGS, {"rate_hz": RATE_HZ, "lqr_costs": COSTS})
    assert bool(ok)
    plant, scen = MulticopterPlant(layout), HoverScenario(dt=DT, n_steps=n_steps)
    return jax.jit(lambda pp, cp, k: monte_carlo(plant, LQGController(), scen, pp, cp, k))(pp, cp, keys)


def _same(a, b):
    np.testing.assert_array_equal(np.asarray(a.failed), np.asarray(b.failed))
    np.testing.assert_allclose(np.asarray(a.final_state), np.asarray(b.final_state), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(a.step_stats["saturated"]), np.asarray(b.step_stats["saturated"]))


KEYS = vehicle_keys(3, jnp.arange(1), 3)[0]


@pytest.mark.slow  # two compiled Monte Carlo programs (~40 s on 2 cores)
def test_a_failure_at_the_end_of_the_flight_is_the_healthy_vehicle_s_flight(designs):
    """Failure and switch at the end of the flight (t = n_steps dt, after its last control step): nothing fails,
    and the perturbed, noisy vehicles fly exactly as the healthy vehicle's Monte Carlo (same keys, same
    perturbations, same noise)."""
    healthy, failed = designs["paper"]
    end = 100 * DT
    a = _in_flight(designs["paper"], end, end, _hover_state(healthy), KEYS)
    b = _from_start(healthy, KEYS)
    _same(a, b)


@pytest.mark.slow  # a compiled Monte Carlo program more (~20 s on 2 cores)
def test_a_failure_at_zero_detected_at_once_from_the_failed_hover_is_the_failed_from_start_flight(designs):
    """``at_s = 0`` with no delay starts in the healthy hover, which is not the failed set's relaxed hover (no
    spin, every thrust m g / 4), so its flight differs from the failed-from-start one by that initial state.
    Started in the failed set's relaxed hover instead, the failure at 0 detected at 0 is the failed-from-start
    Monte Carlo exactly: the failed set's estimator starts at t = 0 as the from-start one does, from the same
    measurement, and every perturbation and noise draw is the same."""
    healthy, failed = designs["paper"]
    a = _in_flight(designs["paper"], 0.0, 0.0, _hover_state(failed), KEYS)
    b = _from_start(failed, KEYS)
    _same(a, b)


def test_losing_rotor_0_in_hover_recovers_into_the_relaxed_hover(designs):
    """Noise-free, unperturbed: rotor 0 stops at t = 1 s, the relaxed-hover controller takes over 20 ms later;
    by t = 14 s the body rate in E is ``(0, 0, omega_bar)`` (the relaxed hover: spinning about the vertical at the
    failed set's rate), the body rate in B is the failed set's ``omega_bar_BE^B`` and the CoM circles the
    reference at the radius ``|s_bar^C|`` of (27).

    Tolerance: near the relaxed hover the noise-free loop is the linear closed loop of (46), (49), (50), whose
    modes are those of ``A_d - B_d K_d`` and of ``(I - K_f C_d) A_d`` (separation), so an error ``e(t_1)`` decays
    to ``e(t) <= g rho^k e(t_1)`` over the ``k`` steps from ``t_1`` to ``t``, ``rho`` the larger spectral radius
    and ``g`` the transient gain of the non-normal matrices, taken as 10; ``t_1 = 7 s`` leaves 6 s for the
    nonlinear spin-up (``e(t_1)`` must be small by then: below 2 % of ``|omega_bar|``). A loop that does not
    recover ends tens of rad/s away, or diverged."""
    healthy, failed = designs["stiff"]
    t_end, t_1 = 14.0, 7.0
    res = _in_flight(designs["stiff"], control_instant(1.0, DT), control_instant(1.02, DT), _hover_state(healthy),
                     KEYS[:1], costs=STIFF, noise=False, n_steps=int(round(t_end / DT)), record=True)
    assert not bool(res.failed[0])
    layout, d = failed
    _, cp, _ = nominal_closed_loop(layout, d, NOISE_ARGS, {"rate_hz": RATE_HZ, "lqr_costs": STIFF})
    A, B, C, K, L = (np.asarray(m) for m in (cp.A_d, cp.B_d, cp.C_d, cp.K_d, cp.K_f))
    rho = max(np.max(np.abs(np.linalg.eigvals(A - B @ K))),
              np.max(np.abs(np.linalg.eigvals((np.eye(len(A)) - L @ C) @ A))))
    decay = 10.0 * rho ** int(round((t_end - t_1) / DT))
    omega_bar, omega_B, radius = float(d.hover.omega), np.asarray(d.hover.omega_BE_B), np.linalg.norm(d.eq.s_C)
    j = int(round(t_1 / DT)) // FailureInFlightScenario().record_every
    rate_1 = np.linalg.norm(np.asarray(res.trajectory["omega_B"][0, j]) - omega_B)
    radius_1 = abs(np.linalg.norm(np.asarray(res.trajectory["s_E"][0, j])) - radius)
    assert rho < 1 and rate_1 < 2e-2 * abs(omega_bar), (rho, rate_1)
    x = np.asarray(res.final_state[0])
    omega_E = np.asarray(quat_to_rotmat(jnp.asarray(x[6:10]))) @ x[10:13]
    np.testing.assert_allclose(omega_E, [0.0, 0.0, omega_bar], atol=decay * rate_1)
    np.testing.assert_allclose(x[10:13], omega_B, atol=decay * rate_1)
    np.testing.assert_allclose(np.linalg.norm(x[0:3]), radius, atol=decay * radius_1)


def _config(**failure):
    cfg = load_yaml("configs/quadrotor_failures.yaml")
    cfg.pop("grid")
    cfg["vehicle"]["failed_rotors"] = "0"
    cfg["montecarlo"]["failure"] = failure
    return cfg


@pytest.mark.parametrize("failure, field", [({"at_s": 6.0}, "montecarlo.failure.at_s"),
                                            ({"at_s": -1.0}, "montecarlo.failure.at_s"),
                                            ({"at_s": 1.0, "detection_delay_s": -0.01},
                                             "montecarlo.failure.detection_delay_s"),
                                            ({"at_s": 1.0, "delay": 0.01}, "montecarlo.failure.delay")])
def test_a_bad_failure_value_names_its_field(failure, field):
    with pytest.raises(ConfigError) as e:
        validate_config(MulticopterConfig, _config(**failure))
    assert e.value.field == field


def test_the_failure_time_is_part_of_the_config_hash():
    """Checkpoints of one failure time are not taken for another's (the config hash covers the block), and a
    config without the block keeps its hash (it fails from the start, as before the block existed)."""
    from mcdesign.sweeps import config_hash

    a, b = (validate_config(MulticopterConfig, _config(at_s=t)) for t in (1.0, 2.0))
    plain = _config()
    plain["montecarlo"].pop("failure")
    assert config_hash(a) != config_hash(b)
    assert "failure" not in validate_config(MulticopterConfig, plain).to_dict()["montecarlo"]
