"""``mcdesign analyze``: the shipped paper config reproduces the published numbers (Section 6, eqs. (56)-(61)),
a design without hover is a result (exit 0), and a malformed config is an error (exit 2, one line naming the
field).

The published-number checks read the JSON that ``mcdesign.cli.main`` prints for the shipped config (fixture
``paper_json``, in-process); one test runs the real entry point in a subprocess for its exit status.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg
import yaml

from mcdesign.cli import main
from tests.conftest import PAPER_CONFIG, REPO

# ----------------------------------------------------------------------------------------------------------
# 1. The paper config reproduces (56), (57), (59)-(61) and the eigenvalues, from the data file's `published`.
# ----------------------------------------------------------------------------------------------------------


def test_json_has_the_documented_keys(paper_json):
    for key in ("hover_ok", "hover", "equilibrium", "A_c", "B_c", "eigenvalues", "controllable",
                "full_system_stabilizable", "K_lqr"):
        assert key in paper_json
    assert paper_json["hover_ok"] is True
    assert set(paper_json["hover"]) >= {"Omega_bar", "omega_bar_BE_B", "omega_bar", "f_bar", "n_a_B"}
    assert set(paper_json["equilibrium"]) >= {"s_bar_C", "v_bar_C", "R_CB", "n_P_C"}
    assert np.shape(paper_json["A_c"]) == (12, 12) and np.shape(paper_json["B_c"]) == (12,)
    assert np.shape(paper_json["K_lqr"]) == (12,)
    assert all(len(e) == 2 for e in paper_json["eigenvalues"])


def test_hover_body_rates_eq60(paper_json, published):
    w = np.array(paper_json["hover"]["omega_bar_BE_B"])
    np.testing.assert_allclose(w, published["hover_body_rates_eq60"], atol=0.01, rtol=0)


def test_hover_thrust_eq61(paper_json, published):
    f = paper_json["hover"]["f_bar"]
    assert abs(f - published["hover_thrust_eq61"]) <= 0.005
    # "about 75 percent of the maximum available thrust" (Section 5.2.1)
    assert round(f / 2.8267, 2) == 0.75


def test_hover_consistency_eqs_9_11(paper_json):
    """(9) n_a = omega / |omega| and (11) f = m g |omega| / (n_P . omega), from the JSON numbers alone."""
    h = paper_json["hover"]
    w = np.array(h["omega_bar_BE_B"])
    assert h["omega_bar"] == pytest.approx(np.linalg.norm(w), rel=1e-12)
    np.testing.assert_allclose(h["n_a_B"], w / np.linalg.norm(w), atol=1e-12)
    assert h["f_bar"] == pytest.approx(0.208 * 9.81 * np.linalg.norm(w) / w[2], rel=1e-12)
    # thrust_coefficient (Omega - n_P . omega)^2 = f (the sign convention of the data file)
    assert 6e-6 * (h["Omega_bar"] - w[2]) ** 2 == pytest.approx(h["f_bar"], rel=1e-12)


def test_equilibrium_eq59(paper_json, published):
    e = paper_json["equilibrium"]
    s, v, n_C, R = (np.array(e[k]) for k in ("s_bar_C", "v_bar_C", "n_P_C", "R_CB"))
    # (59) prints v_y = 0.11 m/s and s_x = 0.0043 m; (60) gives s_x = 0.00418 m (ERRATA)
    assert round(v[1], 2) == published["equilibrium_eq59"]["v_y_C"]
    assert s[0] == pytest.approx(0.00418, abs=5e-6)
    np.testing.assert_allclose([s[1], s[2], v[0], v[2]], 0, atol=1e-15)
    # (26): s_x = v_y / omega; (14) n_P^C = (*, 0, *) with n_P,x^C < 0; R^CB a rotation
    assert s[0] == pytest.approx(v[1] / paper_json["hover"]["omega_bar"], rel=1e-12)
    assert abs(n_C[1]) < 1e-12 and n_C[0] < 0
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(R @ np.array(paper_json["hover"]["n_a_B"]), [0, 0, 1], atol=1e-12)  # (13)


def test_A_c_eq56_every_entry(paper_json, published):
    A = np.array(paper_json["A_c"])
    P = np.array(published["A_c_eq56"], float)
    assert P.shape == (12, 12)
    bad = [(i, j, A[i, j], P[i, j]) for i in range(12) for j in range(12) if abs(A[i, j] - P[i, j]) > 0.01]
    assert not bad, f"entries of A_c off (56) by more than 0.01: {bad}"


def test_B_c_eq57(paper_json, published):
    np.testing.assert_allclose(paper_json["B_c"], published["B_c_eq57"], atol=0.01, rtol=0)


def _printed(z: complex) -> str:
    """An eigenvalue written as the paper does, to one decimal: '0', '+25.6i', '-0.9+20.0i', '-13.3'."""
    re, im = round(z.real, 1) + 0.0, round(z.imag, 1) + 0.0
    if im == 0:
        return "0" if re == 0 else f"{re:.1f}"
    if re == 0:
        return f"{im:+.1f}i"
    return f"{re:.1f}{im:+.1f}i"


def test_eigenvalues_to_the_printed_digit(paper_json, published):
    # recompute from A_c with scipy (independent of the JSON's own eigenvalue list), then compare both
    ev = scipy.linalg.eigvals(np.array(paper_json["A_c"]))
    assert {_printed(z) for z in ev} == set(published["eigenvalues_of_A_c"])
    listed = np.array([complex(a, b) for a, b in paper_json["eigenvalues"]])
    assert {_printed(z) for z in listed} == set(published["eigenvalues_of_A_c"])
    # multiplicities from the block structure of (34)/(36): 0 twice, +-omega_bar i three times each
    w = paper_json["hover"]["omega_bar"]
    assert np.sum(np.abs(ev) < 1e-4) == 2
    assert np.sum(np.abs(ev - 1j * w) < 1e-4) == 3 and np.sum(np.abs(ev + 1j * w) < 1e-4) == 3


def test_controllability_verdicts(paper_json, published):
    assert paper_json["controllable"] is published["controllable_A_c_B_c"] is True
    assert paper_json["full_system_stabilizable"] is published["full_12_state_system_stabilizable"] is False


def test_K_lqr_matches_scipy_care(paper_json):
    """(44) with the paper's costs: K = R^-1 B^T X, X from scipy's CARE; and A - B K is Hurwitz."""
    A = np.array(paper_json["A_c"])
    B = np.array(paper_json["B_c"])[:, None]
    Q = np.diag([1.0, 1, 1, 0, 0, 0, 10, 10, 0, 0, 0, 0])
    X = scipy.linalg.solve_continuous_are(A, B, Q, np.eye(1))
    K = (B.T @ X)[0]
    np.testing.assert_allclose(paper_json["K_lqr"], K, rtol=1e-6, atol=1e-8)
    assert np.max(np.linalg.eigvals(A - B @ K[None, :]).real) < 0


def test_readable_summary(paper_cfg, tmp_path, capsys):
    cfg = copy.deepcopy(paper_cfg)
    cfg.pop("noise")
    path = tmp_path / "paper.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["analyze", str(path)]) == 0
    text = capsys.readouterr().out
    assert "hover" in text and "2.119" in text and "A_c" in text
    with pytest.raises(json.JSONDecodeError):
        json.loads(text)


# ----------------------------------------------------------------------------------------------------------
# 8. A design without hover is a result, not an error.
# ----------------------------------------------------------------------------------------------------------


def _write(tmp_path, cfg, name="c.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return str(p)


def _base(paper_cfg) -> dict:
    cfg = copy.deepcopy(paper_cfg)
    cfg.pop("noise", None)
    return cfg


@pytest.mark.parametrize("change", [{"max_thrust": 1.0}, {"mass": 2.0}], ids=["max_thrust_below_mg", "huge_mass"])
def test_no_hover_is_a_result(paper_cfg, tmp_path, capsys, change):
    cfg = _base(paper_cfg)
    cfg["vehicle"].update(change)
    assert main(["analyze", _write(tmp_path, cfg), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["hover_ok"] is False
    assert isinstance(out["reason"], str) and "max_thrust" in out["reason"]


def test_no_hover_readable(paper_cfg, tmp_path, capsys):
    cfg = _base(paper_cfg)
    cfg["vehicle"]["max_thrust"] = 0.5
    assert main(["analyze", _write(tmp_path, cfg)]) == 0
    assert "no hover" in capsys.readouterr().out


# ----------------------------------------------------------------------------------------------------------
# 9. The malformed-config corpus: each exits 2 with one line `mcdesign: config error: <field>: <why>`.
# ----------------------------------------------------------------------------------------------------------

COMPONENTS_VEHICLE = {
    "components": {
        "points": {"motor": {"position": [0.0, 0.0, 0.0], "mass": 0.04},
                   "hub": {"position": [-0.15, 0.0, 0.0]},
                   "battery": {"position": [-0.225, 0.12990381, 0.0], "mass": 0.06},
                   "electronics": {"position": [-0.32, -0.03, 0.0], "mass": 0.045}},
        "rods": [["hub", "motor"], ["hub", "battery"], ["hub", "electronics"]],
        "rod_density": 0.06,
        "propeller_at": "motor",
        "thrust_direction": [0.0, 0.0, 1.0],
    },
    "thrust_coefficient": 6e-6, "torque_to_thrust": 0.016471, "drag_coefficients_B": 7.0e-5,
    "propeller_inertia": 8.8208e-06, "motor_time_constant": 0.075, "max_thrust": 2.8267, "gravity": 9.81,
}


def _set(path):
    def f(cfg):
        *head, last = path
        node = cfg
        for k in head:
            node = node[k]
        return node, last
    return f


def _mut_set(path, value):
    def apply(cfg):
        node, last = _set(path)(cfg)
        node[last] = value
    return apply


def _mut_del(path):
    def apply(cfg):
        node, last = _set(path)(cfg)
        del node[last]
    return apply


def _mut_components(mutate=None):
    def apply(cfg):
        cfg["vehicle"] = copy.deepcopy(COMPONENTS_VEHICLE)
        if mutate:
            mutate(cfg)
    return apply


# (id, mutation of the paper config, text that must appear in the field part of the message)
CORPUS = [
    ("unknown_top_level_key", _mut_set(("vehicles",), {}), "vehicles"),
    ("unknown_vehicle_key", _mut_set(("vehicle", "masss"), 0.2), "vehicle.masss"),
    ("missing_vehicle_key", _mut_del(("vehicle", "inertia_B")), "vehicle.inertia_B"),
    ("missing_vehicle_block", _mut_del(("vehicle",)), "vehicle"),
    ("inertia_2x3", _mut_set(("vehicle", "inertia_B"), [[1e-3, 0, 0], [0, 3e-3, 0]]), "vehicle.inertia_B"),
    ("r_P_length_2", _mut_set(("vehicle", "propeller_position_B"), [0.18, -0.03]), "vehicle.propeller_position_B"),
    ("negative_mass", _mut_set(("vehicle", "mass"), -0.2), "vehicle.mass"),
    ("zero_mass", _mut_set(("vehicle", "mass"), 0.0), "vehicle.mass"),
    ("inertia_not_symmetric", _mut_set(("vehicle", "inertia_B"), [[1e-3, 1e-4, 0], [0, 3e-3, 0], [0, 0, 4e-3]]),
     "vehicle.inertia_B"),
    ("inertia_not_positive_definite", _mut_set(("vehicle", "inertia_B"), [[1e-3, 0, 0], [0, -3e-3, 0], [0, 0, 4e-3]]),
     "vehicle.inertia_B"),
    ("inertia_triangle_inequality", _mut_set(("vehicle", "inertia_B"), [[1e-3, 0, 0], [0, 2e-3, 0], [0, 0, 4e-3]]),
     "vehicle.inertia_B"),
    ("thrust_direction_not_unit", _mut_set(("vehicle", "thrust_direction_B"), [0.0, 0.0, 2.0]),
     "vehicle.thrust_direction_B"),
    ("mass_is_a_string", _mut_set(("vehicle", "mass"), "heavy"), "vehicle.mass"),
    ("inertia_entry_string", _mut_set(("vehicle", "inertia_B"), [["a", 0, 0], [0, 3e-3, 0], [0, 0, 4e-3]]),
     "vehicle.inertia_B"),
    ("mass_is_a_bool", _mut_set(("vehicle", "mass"), True), "vehicle.mass"),
    ("negative_drag", _mut_set(("vehicle", "drag_coefficients_B"), [7e-5, -7e-5, 7e-5]), "vehicle.drag_coefficients_B"),
    ("zero_max_thrust", _mut_set(("vehicle", "max_thrust"), 0.0), "vehicle.max_thrust"),
    ("negative_max_thrust", _mut_set(("vehicle", "max_thrust"), -1.0), "vehicle.max_thrust"),
    ("negative_thrust_coefficient", _mut_set(("vehicle", "thrust_coefficient"), -6e-6), "vehicle.thrust_coefficient"),
    ("negative_propeller_inertia", _mut_set(("vehicle", "propeller_inertia"), -1e-6), "vehicle.propeller_inertia"),
    ("zero_motor_time_constant", _mut_set(("vehicle", "motor_time_constant"), 0.0), "vehicle.motor_time_constant"),
    ("nan_gravity", _mut_set(("vehicle", "gravity"), float("nan")), "vehicle.gravity"),
    ("unknown_drag_model", _mut_set(("vehicle", "drag_model"), "cubic"), "vehicle.drag_model"),
    ("noise_measurement_length_8", _mut_set(("noise",), {"measurement": [5e-3] * 8, "actuator": 0.2}),
     "noise.measurement"),
    ("noise_negative_std", _mut_set(("noise",), {"measurement": [5e-3] * 8 + [-1.0], "actuator": 0.2}),
     "noise.measurement"),
    ("noise_unknown_key", _mut_set(("noise",), {"measurement": [5e-3] * 9, "actuator": 0.2, "gyro": 1}),
     "noise.gyro"),
    ("unknown_control_key", _mut_set(("control", "gain"), 3.0), "control.gain"),
    ("unknown_lqr_cost_key", _mut_set(("control", "lqr_costs", "yaw"), 1.0), "control.lqr_costs.yaw"),
    ("zero_input_cost", _mut_set(("control", "lqr_costs", "input"), 0.0), "control.lqr_costs.input"),
    ("unknown_model_name", _mut_set(("model",), "tricopter"), "model"),
    ("vehicle_not_a_mapping", _mut_set(("vehicle",), [1, 2, 3]), "vehicle"),
    ("components_negative_rod_density",
     _mut_components(_mut_set(("vehicle", "components", "rod_density"), -0.06)), "vehicle.components.rod_density"),
    ("components_rod_unknown_point",
     _mut_components(_mut_set(("vehicle", "components", "rods"), [["hub", "motor"], ["hub", "camera"]])),
     "vehicle.components.rods[1]"),
    ("components_propeller_at_unknown",
     _mut_components(_mut_set(("vehicle", "components", "propeller_at"), "tail")), "vehicle.components.propeller_at"),
    ("components_negative_point_mass",
     _mut_components(_mut_set(("vehicle", "components", "points", "battery", "mass"), -0.06)),
     "vehicle.components.points.battery.mass"),
    ("components_position_length_2",
     _mut_components(_mut_set(("vehicle", "components", "points", "hub", "position"), [-0.15, 0.0])),
     "vehicle.components.points.hub.position"),
    ("components_thrust_not_unit",
     _mut_components(_mut_set(("vehicle", "components", "thrust_direction"), [0.0, 0.1, 0.5])),
     "vehicle.components.thrust_direction"),
    ("components_unknown_key",
     _mut_components(_mut_set(("vehicle", "components", "springs"), [])), "vehicle.components.springs"),
    ("components_missing_aero_key", _mut_components(_mut_del(("vehicle", "gravity"))), "vehicle.gravity"),
    # all mass on one line: the computed inertia is singular (the message may name the computed inertia)
    ("components_collinear_singular_inertia",
     _mut_components(_mut_set(("vehicle", "components"), {
         "points": {"motor": {"position": [0.0, 0.0, 0.0], "mass": 0.04},
                    "battery": {"position": [-0.2, 0.0, 0.0], "mass": 0.06}},
         "rods": [["motor", "battery"]], "rod_density": 0.06, "propeller_at": "motor",
         "thrust_direction": [0.0, 0.0, 1.0]})), "vehicle"),
]


def _one_config_error_line(capsys) -> tuple[str, str]:
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("mcdesign: config error: "), lines[0]
    return lines[0][len("mcdesign: config error: "):], cap.out


def test_corpus_is_large_enough():
    assert len({c[0] for c in CORPUS}) == len(CORPUS) >= 15


@pytest.mark.parametrize("mutate,field", [c[1:] for c in CORPUS], ids=[c[0] for c in CORPUS])
def test_malformed_config_exits_2_naming_the_field(paper_cfg, tmp_path, capsys, mutate, field):
    cfg = copy.deepcopy(paper_cfg)
    mutate(cfg)
    assert main(["analyze", _write(tmp_path, cfg), "--json"]) == 2
    msg, out = _one_config_error_line(capsys)
    assert out == ""
    name, _, why = msg.partition(": ")
    assert field in name, msg
    assert why.strip(), msg


def test_missing_file(tmp_path, capsys):
    missing = tmp_path / "nope.yaml"
    assert main(["analyze", str(missing), "--json"]) == 2
    msg, _ = _one_config_error_line(capsys)
    assert "nope.yaml" in msg and "not found" in msg


@pytest.mark.parametrize("text", ["vehicle: [1, 2\n  mass: {", "just a string\n", "- 1\n- 2\n"],
                         ids=["broken_yaml", "scalar_document", "list_document"])
def test_not_a_yaml_mapping(tmp_path, capsys, text):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    assert main(["analyze", str(p)]) == 2
    msg, _ = _one_config_error_line(capsys)
    assert "bad.yaml" in msg


def test_valid_components_config_is_accepted(paper_cfg, tmp_path, capsys):
    """The corpus' components base is itself valid (so each components case fails for its own reason)."""
    cfg = _base(paper_cfg)
    cfg["vehicle"] = copy.deepcopy(COMPONENTS_VEHICLE)
    assert main(["analyze", _write(tmp_path, cfg), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert "hover_ok" in out


def test_subprocess_exit_code_2():
    """The real exit status of the installed entry point on a bad config (once, in a subprocess)."""
    bad = REPO / "tests" / "bad_configs" / "negative_mass.yaml"
    proc = subprocess.run([sys.executable, "-m", "mcdesign", "analyze", str(bad), "--json"], capture_output=True,
                          text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()]
    assert proc.stderr.startswith("mcdesign: config error: vehicle.mass: ")
    assert PAPER_CONFIG.is_file()
