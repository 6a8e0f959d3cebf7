"""Baseline controllers chosen by controller.kind (issue 10, item 1): pd and pd_dob in the driver, the
batch and the profile, equal between the single run and the batch, and tuned by the documented rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.control import CONTROLLER_KINDS, PdDobTorque, PdTorque, pd_gains
from bench.control.baseline import DOB_CUTOFF_PER_OMEGA_N, PD_OMEGA_N_RAD_S, PD_ZETA
from bench.driver.core import DriverCore
from bench.errors import ConfigError
from bench.profiles import load_profile, profile_to_dict
from bench.protocol import Codec, frames
from bench.recording.reader import read_recording
from bench.report.judge import recording_codec, recording_profile, recording_series
from bench.session import BenchFrames
from bench.sim.batch import run_batch
from bench.sim.offline import simulate

CODEC = Codec.load()
LSB = 0.001


def _single(profile, path):
    out = simulate(profile, path)
    rec = read_recording(path)
    return recording_series(rec, recording_profile(rec), recording_codec(rec)), out


@pytest.mark.parametrize("name, sets", [
    ("step", [{"controller.kind": "pd"}, {"controller.kind": "pd_dob"}, {},
              {"controller.kind": "pd_dob", "controller.feedforward": True, "rig.J_kgm2": 0.035,
               "controller.model.J_kgm2": 0.025, "controller.dob.cutoff_hz": 80}]),
    ("hold_push", [{"controller.kind": "pd_dob"}, {"controller.kind": "pd", "controller.pd.kp": 20}]),
])
def test_batch_equals_single_runs_for_every_kind(name, sets, tmp_path):
    """One batch mixing kinds (the batch groups runs by kind) reproduces each single offline run: the
    locked rig bit for bit (same IEEE operations in the same order), the link to one LSB on <= 0.5 %."""
    base = load_profile(name, ["duration_s=0.3"])
    res = run_batch(base, sets, keep_series=True, telemetry=True, chunk_size=3)
    for i, p in enumerate(res.profiles):
        single, out = _single(p, tmp_path / f"r{i}.mcap")
        assert set(out.param_results.values()) == {"OK"}
        batch = res.series(i)
        diff = np.abs(single.tau_m_nm - batch.tau_m_nm)
        frac = float(np.mean(diff > 0.5 * LSB))
        assert np.nanmax(diff) <= LSB * (1 + 1e-9)
        assert frac == 0.0 if p.rig.kind == "locked" else frac <= 0.005, (i, sets[i], frac)
        for f in ("active", "saturated"):
            np.testing.assert_array_equal(getattr(single, f), getattr(batch, f), err_msg=f"run {i} {f}")
        np.testing.assert_allclose(single.telemetry_v, batch.telemetry_v, rtol=1e-6 if p.rig.kind != "locked" else 0)
        assert out.report.passed == bool(res.passed[i])


def test_the_kinds_really_differ_and_the_driver_runs_the_one_asked_for():
    base = load_profile("step", ["duration_s=0.1"])
    res = run_batch(base, [{"controller.kind": k} for k in CONTROLLER_KINDS], keep_series=True)
    tm = res.array("tau_m_nm")
    assert len({row.tobytes() for row in tm}) == 3
    # the RES-CLF's min-norm QP rests at zero effort while V decays; a PD loop always acts
    assert not res.array("active")[0].all() and res.array("active")[1:].all()


def test_pd_gains_place_the_nominal_closed_loop():
    J, b, k = 0.025, 1.0, 300.0
    kp, kd = pd_gains(J, b, k, 500.0, 0.8)
    assert math.sqrt(k * (1 + kp) / J) == pytest.approx(500.0)
    assert (b + kd * k) / (2 * J * 500.0) == pytest.approx(0.8)
    assert pd_gains(J, b, k, 1.0, 1.0) == (0.0, 0.0)  # slower than the plant itself: no gain, never negative


def test_the_profile_resolves_null_gains_by_the_rule_and_the_driver_gets_them():
    p = load_profile("step", ["controller.kind=pd_dob", "controller.model.J_kgm2=0.03"])
    kp, kd = pd_gains(0.03, p.controller.model.b_nms, p.controller.model.k_nm_per_rad)
    assert (p.controller.pd.kp, p.controller.pd.kd) == (kp, kd)
    assert p.controller.dob.cutoff_hz == pytest.approx(DOB_CUTOFF_PER_OMEGA_N * PD_OMEGA_N_RAD_S / (2 * math.pi))
    assert load_profile("step", ["controller.pd.kp=12.5"]).controller.pd.kp == 12.5
    assert profile_to_dict(p)["controller"]["kind"] == "pd_dob"
    d = DriverCore(CODEC)
    out = d.on_frame(*frames.driver_control(CODEC, "OPEN_SESSION", 0, session=3), 0.0)
    bf = BenchFrames(CODEC, p, request_tag=3)
    bf.start_session(frames.parse_session_grant(CODEC, out[0][1]).session)
    acks = {name: frames.parse_param_ack(CODEC, d.on_frame(*fr, 0.0)[0][1]).result for name, fr in bf.params()}
    assert set(acks.values()) == {"OK"} and {"CONTROLLER_KIND", "PD_KP", "PD_KD", "DOB_CUTOFF"} <= set(acks)
    assert d.cfg.controller_kind == 2 and isinstance(d.controller, PdDobTorque)
    assert d.cfg.pd_kp == pytest.approx(kp, rel=1e-7)


@pytest.mark.parametrize("setting, field", [("controller.kind=lqr", "controller.kind"),
                                            ("controller.pd.kp=-1", "controller.pd.kp"),
                                            ("controller.dob.cutoff_hz=0", "controller.dob.cutoff_hz"),
                                            ("controller.dob.cutoff_hz=20000", "controller.dob.cutoff_hz"),
                                            ("controller.pd.gain=1", "controller.pd")])
def test_bad_controller_settings_name_their_field(setting, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_profile("step", [setting])


def test_the_driver_refuses_a_kind_it_does_not_have():
    d = DriverCore(CODEC)
    out = d.on_frame(*frames.driver_control(CODEC, "OPEN_SESSION", 0, session=3), 0.0)
    s = frames.parse_session_grant(CODEC, out[0][1]).session
    (ack,) = d.on_frame(*frames.param_set(CODEC, "CONTROLLER_KIND", 3.0, 0, session=s), 0.0)
    assert frames.parse_param_ack(CODEC, ack[1]).result == "OUT_OF_RANGE" and d.cfg.controller_kind == 0


def test_scalar_and_array_controllers_agree():
    rng = np.random.default_rng(3)
    n = 200
    th, thd = rng.normal(0, 0.02, n), rng.normal(0, 2, n)
    tau_d, dot, ddot = rng.normal(0, 5, n), rng.normal(0, 50, n), rng.normal(0, 500, n)
    J, b, k, tm = rng.uniform(0.01, 0.05, n), rng.uniform(0.5, 2, n), rng.uniform(200, 400, n), rng.uniform(5, 30, n)
    kp, kd = rng.uniform(0, 80, n), rng.uniform(0, 0.2, n)
    arr = PdTorque(J, b, k, kp, kd, tm).solve(th, thd, tau_d, dot, ddot)
    for i in range(n):
        one = PdTorque(J[i], b[i], k[i], kp[i], kd[i], tm[i]).solve(th[i], thd[i], tau_d[i], dot[i], ddot[i])
        assert (one.tau_m, one.saturated, one.V) == (arr.tau_m[i], arr.saturated[i], arr.V[i])
    assert arr.saturated.any() and not arr.saturated.all()
    fq = rng.uniform(10, 200, n)
    dob_a = PdDobTorque(J, b, k, kp, kd, tm, fq, 2e-4)
    dob_s = [PdDobTorque(J[i], b[i], k[i], kp[i], kd[i], tm[i], fq[i], 2e-4) for i in range(n)]
    for _tick in range(5):
        r = dob_a.solve(th, thd, tau_d, dot, ddot)
        dob_a.applied(r.tau_m)
        for i, c in enumerate(dob_s):
            ri = c.solve(th[i], thd[i], tau_d[i], dot[i], ddot[i])
            c.applied(ri.tau_m)
            assert ri.tau_m == pytest.approx(r.tau_m[i], rel=1e-12, abs=1e-12)


def test_the_observer_cancels_what_the_pd_leaves(monkeypatch):
    """On the weighted link (the joint's motion acts on the spring as a disturbance), with the same PD
    gains, the observer lowers the tracking error; with its input (the command sent) cut, it does not."""
    base = load_profile("weighted_sine", ["duration_s=1.0"])
    res = run_batch(base, [{"controller.kind": "pd"}, {"controller.kind": "pd_dob"}])
    rms_pd, rms_dob = res.metric("rms_error_nm")
    assert rms_dob < 0.85 * rms_pd, (rms_pd, rms_dob)
    monkeypatch.setattr(PdDobTorque, "applied", lambda self, tau_m: None)
    (rms_cut,) = run_batch(base, [{"controller.kind": "pd_dob"}]).metric("rms_error_nm")
    assert rms_cut > rms_pd, (rms_pd, rms_cut)


@pytest.mark.slow
def test_the_default_gains_are_the_rule_re_measured():
    """The rule's omega_n (equal -3 dB bandwidth to RES-CLF at 1/eps = 900 on the nominal locked rig)
    re-measured on the bench is the constant within 5 %; the measurement is not vacuous: the PD
    bandwidth grows with omega_n across the reference."""
    from bench.sim import tuning

    t = tuning.measure(np.geomspace(0.7 * PD_OMEGA_N_RAD_S, 1.4 * PD_OMEGA_N_RAD_S, 6), duration_s=2.0)
    assert np.all(np.diff(t.pd_bandwidth_hz) > 0)
    assert t.pd_bandwidth_hz[0] < t.reference_bandwidth_hz < t.pd_bandwidth_hz[-1]
    assert t.omega_n == pytest.approx(PD_OMEGA_N_RAD_S, rel=0.05)
    assert PD_ZETA == 1.0
