"""``mcdesign analyze CONFIG --json`` for ``model: multicopter``: the keys of the issue, the Monospinner config as
one rotor reproducing the monospinner model's report (hover, A_c, LQR gain and saturation probability to 1e-9),
and designs without a hover (every rotor failed; the largest
thrusts below the weight) reported as a result with exit code 0."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import REPO, run_cli

ONE_ROTOR = REPO / "configs" / "multicopter_monospinner.yaml"
QUAD = REPO / "configs" / "quadrotor_failures.yaml"


def analyze(path, *sets):
    rc, out, err = run_cli(["analyze", path, "--json", *[a for s in sets for a in ("--set", s)]])
    assert rc == 0, err
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1
    return json.loads(lines[0])


def test_one_rotor_config_reports_the_monospinner_numbers(paper_json):
    r = analyze(ONE_ROTOR)
    assert r["hover_ok"] and r["controllable"] and r["lqr_ok"]
    for key in ("omega_bar_BE_B", "f_bar", "Omega_bar"):
        assert key in r["hover"]
    np.testing.assert_allclose(r["hover"]["omega_bar_BE_B"], paper_json["hover"]["omega_bar_BE_B"], rtol=1e-9)
    np.testing.assert_allclose(r["hover"]["f_bar"], [paper_json["hover"]["f_bar"]], rtol=1e-9)
    np.testing.assert_allclose(r["hover"]["Omega_bar"], [paper_json["hover"]["Omega_bar"]], rtol=1e-9)
    np.testing.assert_allclose(r["A_c"], paper_json["A_c"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(r["K_lqr"])[0], paper_json["K_lqr"], rtol=1e-9, atol=1e-12)
    s, ref = r["saturation"], paper_json["saturation"]
    np.testing.assert_allclose(s["log10_p_above_max_rotor"], [ref["log10_p_sat"]], rtol=1e-9)
    np.testing.assert_allclose(s["log10_p_below_zero_rotor"], [ref["log10_p_below_zero"]], rtol=1e-9)
    np.testing.assert_allclose(s["std_u"], [ref["std_u"]], rtol=1e-9)
    assert s["spectral_radius"] == pytest.approx(ref["spectral_radius"], rel=1e-9)
    # one rotor: "any rotor" is that rotor, and both bounds are its probability of leaving [0, f_max]
    leave = np.logaddexp(ref["log10_p_sat"] * np.log(10), ref["log10_p_below_zero"] * np.log(10)) / np.log(10)
    assert s["log10_p_any_rotor"] == pytest.approx(leave, rel=1e-9)
    assert s["log10_p_any_rotor_lower"] == pytest.approx(s["log10_p_any_rotor"], rel=1e-12)


@pytest.mark.parametrize("sets, reason", [
    (("vehicle.failed_rotors=[0, 1, 2, 3]",), "every rotor has failed"),
    (("vehicle.failed_rotors=[0, 1, 2]", "vehicle.mass=1.0"), "largest thrusts sum to less than the weight"),
])
def test_no_hover_is_a_result_with_exit_code_0(sets, reason):
    r = analyze(QUAD, *sets)
    assert r["hover_ok"] is False and reason in r["reason"]
    assert r["controllable"] is False and r["lqr_ok"] is False
