"""The paper's claims, reproduced through the offline bench (bench.paper.reproduce, quick mode).

One quick reproduction (~25 s) is shared by all tests of this module.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench.paper import main_table_text, reproduce
from bench.paper.runs import step_settling_ordered, zero_effort_intervals
from bench.profiles import load_profile
from bench.recording import read_recording
from bench.report.judge import recording_codec, recording_profile, recording_series

# Hand-derived from the paper: P of (45) (Q = I) has eigenvalues sqrt3 -+ 1, so gamma = lambda_min(Q) /
# lambda_max(P) = 1/(sqrt3 + 1); V(t) <= V(0) exp(-gamma t/eps) (Lemma 1) with V >= lambda_min(P) (e/eps)^2
# and V(0) = sqrt3 (e0/eps)^2 for a step from rest gives |e(t)| <= C |e0| exp(-gamma t / (2 eps)).
SQRT3 = math.sqrt(3.0)
GAMMA = 1.0 / (SQRT3 + 1.0)
C_BOUND = math.sqrt(SQRT3 / (SQRT3 - 1.0))
ONE_COUNT_NM = 2 * math.pi / 2**18 * 300.0  # one encoder count of spring deflection, k = 300 N m/rad


def _settling_bound_s(eps_inv: float, band: float = 0.02) -> float:
    """When the exponential bound enters the 2 % band: 21.6 ms at 1/eps = 1100."""
    return 2.0 / (GAMMA * eps_inv) * math.log(C_BOUND / band)


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    res = reproduce(out, quick=True)
    res["_outdir"] = out
    return res


def test_outputs_written_and_jsonable(result):
    out = result["_outdir"]
    table = json.loads((out / "paper.json").read_text())
    assert table["fig2"]["zero_effort_ticks"] == result["fig2"]["zero_effort_ticks"]
    for png in ("fig2_step.png", "fig3_steps.png", "fig4_tracking.png", "fig5_weighted.png", "ff_chirp.png",
                "theorem1_slope.png"):
        assert (out / png).stat().st_size > 10_000
    text = main_table_text(result)
    assert "Fig. 2" in text and "Thm 1" in text


def test_fig2_zero_effort_intervals_coincide_with_inactive_constraint(result):
    f2 = result["fig2"]
    assert f2["eps_inv"] == 1100 and f2["saturated_ticks"] == 0
    assert _settling_bound_s(1100) == pytest.approx(0.02157, abs=1e-5)
    assert 0 < f2["settling_time_s"] <= _settling_bound_s(1100)
    assert f2["final_abs_error_max_nm"] <= 0.02 * f2["step_nm"]
    zt = f2["zero_effort_intervals_transient"]
    assert zt["count"] >= 2 and zt["longest_s"] >= 2e-3  # passive phases during the transient
    n = f2["zero_effort_ticks"]
    assert n > 0
    # tau_m == 0 exactly where the CLF constraint is inactive: the driver's Active flag and psi0
    # recomputed offline from the recorded encoder samples agree, both ways
    assert f2["zero_ticks_with_active_flag_0"] == n
    assert f2["zero_ticks_with_psi0_le_0_offline"] == n
    assert f2["inactive_ticks_with_tau_m_0"] == f2["inactive_ticks_offline"]
    assert f2["offline_qp_reproduces_tau_m_nm"] < 2e-3  # the frame's 1 mN m resolution


def test_fig2_error_stays_under_the_res_clf_exponential_bound(result):
    """The true spring-torque error of the Fig. 2 step never leaves the Lyapunov bound above (plus one
    encoder count, the controller's measurement resolution)."""
    rec = read_recording(result["_outdir"] / "fig2_step_1100.mcap")
    prof = recording_profile(rec)
    s = recording_series(rec, prof, recording_codec(rec))
    t0, step = float(prof.setpoint.signal.t0_s), result["fig2"]["step_nm"]
    after = s.truth_t_s >= t0
    t, e = s.truth_t_s[after], np.abs(s.truth_tau_s_nm[after] - s.truth_tau_d_nm[after])
    assert len(t) > 100 and e[0] == pytest.approx(step, abs=ONE_COUNT_NM)
    bound = C_BOUND * step * np.exp(-GAMMA * 1100.0 * (t - t0) / 2.0) + ONE_COUNT_NM
    assert np.all(e <= bound), float(np.max(e - bound))


def test_zero_effort_intervals_helper():
    import numpy as np

    t = np.arange(10) * 0.1
    tau = np.array([0, 0, 1, 0, 0, 0, 2, 0, 3, 0.0])
    got = zero_effort_intervals(t, tau, 0.15, 0.1)
    flat = [x for iv in got for x in iv]
    assert flat == pytest.approx([0.3, 0.3, 0.7, 0.1, 0.9, 0.1])


def test_fig3_larger_inverse_eps_converges_faster(result):
    rows = result["fig3"]["rows"]
    assert [r["eps_inv"] for r in rows] == [1100, 900, 700]
    t = [r["settling_time_s"] for r in rows]
    assert 0 < t[0] < t[1] < t[2]  # Fig. 3: the larger 1/eps, the faster
    assert all(r["saturated_fraction"] > 0 for r in rows)  # saturates briefly, like the hardware
    assert all(r["saturated_fraction"] < 0.03 for r in rows)
    assert not step_settling_ordered([{"eps_inv": 900, "settling_time_s": 0.01},
                                      {"eps_inv": 1100, "settling_time_s": 0.01}])


def test_fig4_errors_within_profile_limits(result):
    for key in ("sine", "chirp", "square"):
        assert result["fig4"][key]["eps_inv"] == 900
    sine, chirp, square = (result["fig4"][k] for k in ("sine", "chirp", "square"))
    # "accurately track": errors small against the 5 N m amplitude of the signals
    assert sine["max_error_nm"] < 0.15 and sine["rms_error_nm"] < 0.08
    assert chirp["bandwidth_hz"] >= 20 and chirp["gain_min_db"] > -3.0  # -3 dB: the bandwidth's definition
    assert square["p95_error_nm"] < 0.05  # between the edges, the plateau is tracked


def test_fig5_weighted_link_error_bounds(result):
    for key in ("weighted_sine", "hold_push"):
        r = result["fig5"][key]
        assert r["max_error_nm"] < 0.2  # "less than 0.2 N m throughout"
        assert r["fraction_below_0p1_nm"] > 0.5  # "more often ... below 0.1 N m"


def test_feedforward_beats_constant_tau_d_on_chirp(result):
    ff = result["feedforward"]
    assert ff["feedforward"]["feedforward"] and not ff["constant_tau_d"]["feedforward"]
    assert ff["rms_ratio"] > 5 and ff["max_ratio"] > 5
    assert ff["feedforward"]["gain_min_db"] > ff["constant_tau_d"]["gain_min_db"]
    assert ff["rms_ratio"] == pytest.approx(ff["constant_tau_d"]["rms_error_nm"] / ff["feedforward"]["rms_error_nm"])
    assert ff["feedforward"]["gain_min_db"] > -1.0 and ff["feedforward"]["max_error_nm"] < 0.15


def test_theorem1_difference_is_order_eps(result):
    th = result["theorem1"]
    assert 0.9 <= th["slope"] <= 1.5
    main = th["sweeps"][th["main"]]["rows"]
    d = [r["max_abs_y_diff_rad"] for r in main]
    assert all(a > b for a, b in zip(d, d[1:]))  # shrinks monotonically with eps
    assert d[-1] < 0.05 * main[-1]["max_abs_y_rigid_rad"] or d[-1] < 2e-3


def test_shipped_profiles_have_limits():
    for name in ("step", "sine", "chirp", "chirp_ff", "square", "weighted_sine", "hold_push"):
        assert load_profile(name).limits, name
