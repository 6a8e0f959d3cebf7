"""The C reference driver (firmware/, issue 11), tested by the bench like any real driver.

Builds it itself (``make -C firmware``); every test here skips with the reason when there is no C
compiler or make. The slow tests run real processes on the host-local bus.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from bench import firmware as fw
from bench.control import ResClfQp
from bench.profiles import load_profile
from bench.protocol import Codec, frames
from bench.runner.run import RunOptions, run_on_bus
from bench.sim.offline import simulate
from bench.transport import host_local_channel, open_bus, resolve_bus_config

ROOT = Path(__file__).resolve().parents[1]
PROFILES = sorted(p.stem for p in (ROOT / "profiles").glob("*.yaml"))
CODEC = Codec.load()
F32_EPS = 2.0 ** -24


def _built(target: str) -> Path:
    try:
        return fw.build(target)
    except fw.FirmwareUnavailable as exc:
        pytest.skip(str(exc))


def _mutant(tmp_path: Path, name: str, define: str, lib: bool = False) -> Path:
    """A deliberately broken build of the firmware (one -D flag)."""
    _built("lib")
    src = ["src/sea_clf.c", "src/sea_e2e.c", "src/sea_driver.c", "gen/sea_bench.c"]
    out = tmp_path / name
    extra = (["-fPIC", "-shared", "test/shim.c"] if lib is True else ["test/fuzz_frames.c"] if lib == "fuzz"
             else ["src/sea_app.c", "linux/main.c", "linux/msgpack_can.c"])
    subprocess.run([fw.compiler(), "-std=c99", "-O2", f"-D{define}", "-Iinclude", "-Igen", "-Ilinux", "-o", str(out),
                    *src, *extra, "-lm"], cwd=fw.FIRMWARE, check=True, capture_output=True)
    return out


# ------------------------------------------------------------------ codec generated from the DBC
def test_checked_in_codec_is_what_cantools_generates_from_the_dbc(tmp_path):
    """The DBC stays the one source: regenerating firmware/gen must give the checked-in files."""
    r = subprocess.run([sys.executable, str(ROOT / "firmware/tools/gen_codec.py"), "--check"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_the_codec_check_fails_on_a_stale_file(tmp_path, monkeypatch):
    import importlib.util

    spec = importlib.util.spec_from_file_location("gen_codec", ROOT / "firmware/tools/gen_codec.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    stale = tmp_path / "gen"
    gen.generate(stale)
    h = stale / "sea_protocol.h"
    h.write_text(h.read_text().replace("SEA_TORQUE_SETPOINT_E2E_FRESHNESS_BITS 12u", "SEA_TORQUE_SETPOINT_E2E_FRESHNESS_BITS 4u"))
    monkeypatch.setattr(gen, "GEN", stale)
    monkeypatch.setattr(sys, "argv", ["gen_codec.py", "--check"])
    assert gen.main() == 1


# ------------------------------------------------------------------ parameter ranges: the one table
_C_KINDS = {0: "float", 1: "bool", 2: "int", 3: "pow2"}


def c_param_ranges(lib) -> dict[int, tuple[float, float, str]]:
    """ParamId -> (lo, hi, kind) as the compiled C driver checks them (every id it knows)."""
    import ctypes

    lib.sea_param_range.argtypes = [ctypes.c_uint, ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double),
                                    ctypes.POINTER(ctypes.c_int)]
    out = {}
    for pid in range(256):
        lo, hi, kind = ctypes.c_double(), ctypes.c_double(), ctypes.c_int()
        if lib.sea_param_range(pid, ctypes.byref(lo), ctypes.byref(hi), ctypes.byref(kind)) == 0:
            out[pid] = (lo.value, hi.value, _C_KINDS.get(kind.value, "?"))
    return out


def table_ranges() -> dict[int, tuple[float, float, str]]:
    from bench.driver.params import PARAMS, wire_ids

    return {pid: (PARAMS[name].lo, PARAMS[name].hi, PARAMS[name].kind) for name, pid in wire_ids(CODEC).items()}


def test_c_driver_ranges_equal_the_one_parameter_table():
    """firmware/src/sea_driver.c keeps its own copy of the ranges: it must be bench/driver/params.py's, id by id."""
    assert c_param_ranges(fw.load_lib()) == table_ranges()


def test_c_driver_defaults_equal_the_python_drivers():
    """Before any ParamSet the C driver holds what DriverCore holds (the tuning rule's gains included),
    as float32."""
    from bench.driver.core import DriverConfig
    from bench.driver.params import PARAMS, param_value

    c, py = fw.CDriverCore().cfg, DriverConfig()
    assert {n: np.float32(param_value(c, n)) for n in PARAMS} == {n: np.float32(param_value(py, n)) for n in PARAMS}


def test_the_range_check_sees_one_differing_bound(tmp_path, monkeypatch):
    """A C table that differs in one bound (a broken build) or a Python table that differs is caught."""
    import ctypes

    from bench.driver import params

    src = (fw.FIRMWARE / "src/sea_driver.c").read_text()
    assert "{1.0, 1e5, K_FLOAT},             /* EPS_INV */" in src
    broken = tmp_path / "sea_driver.c"
    broken.write_text(src.replace("{1.0, 1e5, K_FLOAT},             /* EPS_INV */", "{1.0, 1e6, K_FLOAT}, /* EPS_INV */"))
    lib = tmp_path / "libbroken.so"
    subprocess.run([fw.compiler(), "-std=c99", "-O2", "-fPIC", "-shared", "-Iinclude", "-Igen", "-o", str(lib),
                    "src/sea_clf.c", "src/sea_e2e.c", str(broken), "gen/sea_bench.c", "test/shim.c", "-lm"],
                   cwd=fw.FIRMWARE, check=True, capture_output=True)
    assert c_param_ranges(ctypes.CDLL(str(lib))) != table_ranges()
    row = params.PARAMS["TAU_MAX"]
    monkeypatch.setitem(params.PARAMS, "TAU_MAX", params.DriverParam(**{**row.__dict__, "hi": 31.0}))
    assert c_param_ranges(fw.load_lib()) != table_ranges()


# ------------------------------------------------------------------ controller: C (float32) == Python (float64)
def _bound(qp: ResClfQp, th, thd, tau_d, dot, ddot) -> tuple[float, float]:
    """Float32 rounding bound of tau_qp: 64 eps32 (sum of |terms of psi0| / |psi1| + |tau_qp|), and of psi0."""
    k = qp.k
    e = k * th - tau_d
    ed = k * thd - dot
    a = qp._p11 * e + qp._p12 * ed
    c = qp._p12 * e + qp._p22 * ed
    v = abs(e * a) + abs(ed * c) + abs(qp._p11 * e * e) + abs(qp._p22 * ed * ed)
    s0 = abs(2 * a * ed) + qp._ge * v + abs(2 * c) * (abs(qp._kjb * thd) + abs(qp._kj * k * th) + abs(ddot))
    psi1 = abs(2 * c * qp._kj)
    return 64 * F32_EPS * s0, (64 * F32_EPS * s0 / psi1 if psi1 else math.inf)


def test_c_controller_equals_python_within_float32_rounding():
    """2000 random states (seeded), 5 random controllers. Bound on |tau_m(C) - tau_m(Py)|: the effect on the
    float64 controller of a 4 eps32 relative error of e and e_dot (their cancellation, k th - tau_d), times 2,
    plus 64 eps32 (S/|psi1| + |tau_qp|), S the sum of the magnitudes of psi0's terms (rounding of a float32
    psi0, amplified by the division); flags equal unless psi0 is within its own rounding of 0. The bound is
    tight: a 0.1 % gain error (a broken controller) exceeds it on > 90 % of the unsaturated states."""
    _built("lib")
    rng = np.random.default_rng(11)
    checked = caught = moving = 0
    for _ in range(5):
        J, b, k = rng.uniform(0.01, 0.1), rng.uniform(0.2, 3), rng.uniform(100, 600)
        eps_inv, tau_max = rng.uniform(300, 1500), rng.uniform(5, 32)
        q = (1.0, 0.0, 1.0) if checked == 0 else (rng.uniform(0.2, 5), rng.uniform(-0.3, 0.3), rng.uniform(0.2, 5))
        qp = ResClfQp(J, b, k, 1 / eps_inv, tau_max, Q=None if q == (1.0, 0.0, 1.0) else [[q[0], q[1]], [q[1], q[2]]])
        for _ in range(400):
            wide = rng.random() < 0.5  # wide: mostly saturated; narrow: near the setpoint, unsaturated
            tau_d, dot, ddot = (float(np.float32(x)) for x in (rng.uniform(-30, 30), rng.normal(0, 200 if wide else 5),
                                                                rng.normal(0, 2e4 if wide else 50)))
            th = float(np.float32((tau_d + rng.normal(0, 10 if wide else 0.01)) / k))
            thd = float(np.float32((dot + rng.normal(0, 300 if wide else 1)) / k))
            py = qp.solve(th, thd, tau_d, dot, ddot)
            c = fw.c_clf(J, b, k, 1 / eps_inv, tau_max, q, th, thd, tau_d, dot, ddot)
            psi0_tol, tau_tol = _bound(qp, th, thd, tau_d, dot, ddot)
            # float32 rounding of e = k th - tau_d and e_dot (cancellation) acts as an input error:
            # its effect is measured on the float64 controller at the corners of that error box
            de, dde = 4 * F32_EPS * (abs(k * th) + abs(tau_d)), 4 * F32_EPS * (abs(k * thd) + abs(dot))
            corners = max(abs(qp.solve(th, thd, tau_d + sa * de, dot + sb * dde, ddot).tau_m - py.tau_m)
                          for sa in (-1, 1) for sb in (-1, 1))
            tol = 2 * corners + tau_tol + 64 * F32_EPS * abs(py.tau_qp)
            if abs(py.psi0) > psi0_tol:
                assert c.active == py.active
            assert abs(c.tau_m - py.tau_m) <= tol, (th, thd, tau_d, dot, ddot, c, py, tol)
            assert abs(c.tau_m) <= tau_max * (1 + F32_EPS)
            checked += 1
            if py.tau_m != 0.0 and not py.saturated:
                moving += 1
                caught += abs(0.999 * py.tau_m - py.tau_m) > tol
    assert checked == 2000 and moving > 200
    assert caught > 0.9 * moving, f"bound too loose: a 0.1 % error passes on {moving - caught} of {moving} states"


# ------------------------------------------------------------------ frame-level rules: the Python tests, against C
_C_EXEMPT = {
    # the C driver's default timeouts are float32 (0.005 s is 4.99999989e-3 s, as after a ParamSet); it
    # faults on the same tick as the Python driver, but the test's bound reads the float32 value back
    "test_driver_core.py::test_setpoint_timeout_faults_via_on_frame":
        "bound computed from the float32 default timeout (same fault tick as Python)",
}


def _run_frame_tests(env_extra: dict[str, str] | None = None, tests: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")]))
    env.update(env_extra or {})
    args = [sys.executable, "-m", "pytest", "-q", "-p", "c_core_plugin", "-p", "no:cacheprovider",
            *(tests or ("tests/test_safety_rules.py", "tests/test_driver_core.py"))]
    for t in _C_EXEMPT:
        args += ["--deselect", f"tests/{t}"]
    return subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


def test_safety_rules_and_driver_core_tests_pass_against_the_c_core():
    """Every frame-level test of the Python driver (tests/test_safety_rules.py: each safety rule as the
    attack it closes; tests/test_driver_core.py: state machine, watchdogs, params, lockstep, feedforward)
    run unchanged against the C core through ctypes (exemptions in _C_EXEMPT, with their reason)."""
    _built("lib")
    r = _run_frame_tests()
    assert r.returncode == 0, r.stdout[-3000:]
    assert " passed" in r.stdout and "failed" not in r.stdout


@pytest.mark.slow
@pytest.mark.parametrize("define, test", [
    ("SEA_MUTANT_REPLAY", "tests/test_safety_rules.py::test_a_replayed_enable_or_clear_fault_of_this_session_is_refused"),
    ("SEA_MUTANT_STOP_NEEDS_SEQ", "tests/test_safety_rules.py::test_estop_after_a_stray_genuine_frame_with_another_counter_is_honoured"),
    ("SEA_MUTANT_RESUME_OLD_SETPOINT",
     "tests/test_safety_rules.py::test_enable_long_after_the_last_setpoint_commands_zero_then_faults"),
])
def test_the_frame_tests_reject_a_broken_c_core(tmp_path, define, test):
    """The same tests fail on a C core built with one rule broken (-D flag in the sources)."""
    lib = _mutant(tmp_path, "libmutant.so", define, lib=True)
    r = _run_frame_tests({"SEA_CORE_LIB": str(lib)}, (test,))
    assert r.returncode != 0 and "failed" in r.stdout, r.stdout[-2000:]


# ------------------------------------------------------------------ the bench drives it like any real driver
RMS_TOLERANCE = 0.02  # lockstep with the C driver vs the Python driver (offline == lockstep): |d rms| / rms
RMS_FLOOR_NM = 0.001  # one MotorCommand quantum: below it a float32 rounding moving one command is all there is
LOCKSTEP_S = 1.0


def _rms_close(a: float, b: float) -> bool:
    return abs(a - b) <= max(RMS_TOLERANCE * b, RMS_FLOOR_NM)


@pytest.mark.slow
@pytest.mark.parametrize("name", PROFILES)
def test_lockstep_run_with_the_c_driver_matches_the_python_driver(tmp_path, name):
    """Every shipped profile, lockstep on the host-local bus with sea-driver as the driver child, against
    the Python driver's run of it (the offline simulator: the same computation as its lockstep run). The
    commands travel in 1 mN m steps, so float32 rarely moves one; rms error within 2 % (or one 1 mN m
    quantum, for a profile that only holds a torque: hold_push's first second has rms 12 mN m), same verdict.
    Each profile's first LOCKSTEP_S seconds (suite time; `bench run P --mode lockstep --driver-exe ...`
    runs them whole)."""
    exe = _built("sea-driver")
    prof = load_profile(name, [f"duration_s={min(load_profile(name).duration_s, LOCKSTEP_S)!r}"])
    py = simulate(prof, tmp_path / "py.mcap").report
    bus = resolve_bus_config()
    c = run_on_bus(prof, RunOptions(bus=bus, output=tmp_path / "c.mcap", mode="lockstep", driver_exe=exe,
                                    startup_timeout_s=60))
    assert c.aborted is None
    m_py, m_c = py.metrics, c.report.metrics
    assert m_c["samples"] == m_py["samples"]
    assert _rms_close(m_c["rms_error_nm"], m_py["rms_error_nm"]), (m_c["rms_error_nm"], m_py["rms_error_nm"])
    assert c.report.passed == py.passed
    assert m_c["torque_limit_violations"] == 0 and m_c["bad_frames"] == 0 and m_c["stale_commands"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("name, kind", [("step", "pd"), ("step", "pd_dob"), ("weighted_sine", "pd_dob")])
def test_lockstep_with_the_c_driver_matches_the_python_driver_for_every_kind(tmp_path, name, kind):
    """The baseline loops of the C driver (firmware/src/sea_clf.c sea_pd_*) against DriverCore's, as above."""
    exe = _built("sea-driver")
    prof = load_profile(name, [f"duration_s={LOCKSTEP_S!r}", f"controller.kind={kind}"])
    py = simulate(prof, tmp_path / "py.mcap").report
    c = run_on_bus(prof, RunOptions(bus=resolve_bus_config(), output=tmp_path / "c.mcap", mode="lockstep",
                                    driver_exe=exe, startup_timeout_s=60))
    assert c.aborted is None
    m_py, m_c = py.metrics, c.report.metrics
    assert m_c["samples"] == m_py["samples"]
    assert _rms_close(m_c["rms_error_nm"], m_py["rms_error_nm"]), (m_c["rms_error_nm"], m_py["rms_error_nm"])
    assert c.report.passed == py.passed


@pytest.mark.slow
def test_lockstep_rejects_a_mistuned_c_driver(tmp_path):
    """The same comparison fails on a C driver whose torque is 20 % low (-DSEA_MUTANT_TAU_SCALE=0.8f)."""
    exe = _mutant(tmp_path, "sea-driver-mutant", "SEA_MUTANT_TAU_SCALE=0.8f")
    prof = load_profile("step")
    py = simulate(prof, tmp_path / "py.mcap").report
    c = run_on_bus(prof, RunOptions(bus=resolve_bus_config(), output=tmp_path / "c.mcap", mode="lockstep",
                                    driver_exe=exe, startup_timeout_s=60))
    assert c.aborted is None
    assert not _rms_close(c.report.metrics["rms_error_nm"], py.metrics["rms_error_nm"])


@pytest.mark.slow
def test_attach_to_a_c_driver_started_alone(tmp_path):
    """sea-driver and plant-emulator started on their own; `bench run --attach` finds the C driver by its
    heartbeat, opens a session, configures it, runs and judges it."""
    exe = _built("sea-driver")
    overrides = ["duration_s=0.5", "timeouts.encoder_s=0.5", "timeouts.setpoint_s=0.5", "timeouts.command_s=0.5"]
    prof = load_profile("step", overrides)
    cfg = resolve_bus_config()
    sets = [a for o in overrides for a in ("--set", o)]
    procs = [subprocess.Popen([str(exe), *cfg.cli_args(), "--parent-pid", str(os.getpid())]),
             subprocess.Popen([sys.executable, "-m", "plant_emulator", "step", *sets, *cfg.cli_args(),
                               "--parent-pid", str(os.getpid())])]
    try:
        # the rig is up before the bench attaches (the C driver is up in ms, the Python plant in ~1 s; an
        # attached bench waits only for the driver)
        _wait_heartbeats(cfg, {CODEC.frame_id("Heartbeat", 1), CODEC.frame_id("Heartbeat", CODEC.node_ids["PLANT"])})
        outcome = run_on_bus(prof, RunOptions(bus=cfg, output=tmp_path / "a.mcap", attach=True, startup_timeout_s=60))
    finally:
        for p in procs:
            p.terminate()
            p.wait(timeout=30)
    assert outcome.aborted is None, outcome.aborted
    m = outcome.report.metrics
    # realtime on a shared 2-CPU host: the plant (Python, not spinning) loses ticks under load
    assert m["samples"] > 0.75 * prof.n_ticks, str(sorted(m.items()))
    assert m["rms_error_nm"] < 1.5, str(sorted(m.items()))  # untracked: |error| 5 N m for 90 % of the run
    assert procs[0].returncode == 0  # SIGTERM: a clean stop (last heartbeat sent)


def _wait_heartbeats(cfg, ids: set[int], timeout_s: float = 60.0) -> None:
    with open_bus(cfg) as bus:
        deadline = time.monotonic() + timeout_s
        while ids and time.monotonic() < deadline:
            fr = bus.recv(0.5)
            if fr is not None:
                ids.discard(fr.arbitration_id)
    if ids:
        pytest.fail(f"no heartbeat from {sorted(ids)} within {timeout_s:g} s")


def _send_datagram(dest: str, port: int, fid: int, data: bytes) -> None:
    blob = msgpack.packb({"timestamp": time.time(), "arbitration_id": fid, "is_extended_id": False,
                          "is_remote_frame": False, "is_error_frame": False, "channel": None, "dlc": len(data),
                          "data": data, "is_fd": False, "bitrate_switch": False, "error_state_indicator": False},
                         use_bin_type=True)
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 0)
        s.sendto(blob, (dest, port))


@pytest.mark.slow
def test_c_driver_hears_only_its_group_not_unicast_to_its_port():
    """Safety rule 5 against sea-driver: an OPEN_SESSION sent by unicast to ::1 on the bus port is
    dropped (no SessionGrant); the same frame sent to the group is answered."""
    exe = _built("sea-driver")
    group, port = host_local_channel()
    cfg = resolve_bus_config(channel=group, port=port)
    grant_id = CODEC.frame_id("SessionGrant", 1)
    proc = subprocess.Popen([str(exe), *cfg.cli_args(), "--parent-pid", str(os.getpid())])
    try:
        with open_bus(cfg) as bus:
            _wait_heartbeats(cfg, {CODEC.frame_id("Heartbeat", 1)})

            def grants_after(dest: str, tag: int) -> list:
                _send_datagram(dest, port, *frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=1, session=tag))
                seen, until = [], time.monotonic() + 0.5
                while time.monotonic() < until:
                    fr = bus.recv(0.05)
                    if fr is not None and fr.arbitration_id == grant_id:
                        seen.append(frames.parse_session_grant(CODEC, fr.data))
                return [g for g in seen if g.request_tag == tag]

            assert grants_after("::1", 41) == []
            assert len(grants_after(group, 42)) == 1
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_c_driver_refuses_a_group_that_reaches_the_lan():
    exe = _built("sea-driver")
    r = subprocess.run([str(exe), "-c", "ff02::1:5ea", "--port", "43210"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "outside ff11::/16" in r.stderr and len(r.stderr.splitlines()) == 1


@pytest.mark.slow
def test_sanitized_build_runs_a_fuzz_and_a_lockstep_run_without_a_report(tmp_path):
    """-fsanitize=address,undefined (-fno-sanitize-recover: any report aborts): 100k seeded frames through
    the frame handler (a quarter genuine bench/plant frames, a quarter of those with one bit flipped,
    replays, random bytes on random IDs and lengths, random time steps), checking on every MotorCommand
    that |TauM| <= the limit and that outside ENABLED it is 0 with Enabled=0; then a lockstep run with
    the sanitized driver as the child."""
    fuzz = _built("san-fuzz")
    r = subprocess.run([str(fuzz), "100000", "11"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "runtime error" not in r.stderr and "AddressSanitizer" not in r.stderr
    import re

    m = re.search(r"\((\d+) enabled, (\d+) with torque\)", r.stdout)
    assert m and int(m.group(2)) > 1000, r.stdout  # the fuzz reached the control path, not just the CRC check
    prof = load_profile("step", ["duration_s=0.1"])
    c = run_on_bus(prof, RunOptions(bus=resolve_bus_config(), output=tmp_path / "san.mcap", mode="lockstep",
                                    driver_exe=fw.BUILD / "san" / "sea-driver", startup_timeout_s=60))
    assert c.aborted is None and c.report.metrics["samples"] == prof.n_ticks


@pytest.mark.slow
@pytest.mark.vcan
def test_lockstep_on_vcan0_with_the_c_driver(tmp_path):
    """SocketCAN (raw CAN FD socket) port: a lockstep run on vcan0 (CI: inside ../shared/vcan-vm)."""
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip("no vcan0 on this host (CI runs these inside ../shared/vcan-vm)")
    exe = _built("sea-driver")
    prof = load_profile("step", ["duration_s=0.1"])
    py = simulate(prof, tmp_path / "py.mcap").report
    c = run_on_bus(prof, RunOptions(bus=resolve_bus_config("socketcan", "vcan0"), output=tmp_path / "c.mcap",
                                    mode="lockstep", driver_exe=exe, startup_timeout_s=300, reply_timeout_s=20))
    assert c.aborted is None
    assert _rms_close(c.report.metrics["rms_error_nm"], py.metrics["rms_error_nm"])


@pytest.mark.slow
def test_fault_matrix_rows_against_the_c_driver(tmp_path):
    """`bench faults --driver-exe`: corrupt, replayed-counter and flooded setpoints, a killed driver: no
    torque-limit violation, no bad frame used, recordings intact (the full matrix: see firmware/README.md)."""
    from bench.faults.matrix import run_matrix

    exe = _built("sea-driver")
    rows = run_matrix("step", only=["corrupt_setpoint_bad_crc", "corrupt_setpoint_stale_counter", "flood",
                                    "sigkill_driver"], duration_s=0.5, workdir=tmp_path, driver_exe=exe)
    assert len(rows) == 4
    for r in rows:
        assert (r.torque_limit_violations, r.bad_frames_used, r.recording_intact) == (0, 0, True), r


def test_driver_side_faults_are_refused_with_the_c_driver(tmp_path):
    """The C driver has no send-path injector: a profile with driver-side faults is refused up front."""
    exe = _built("sea-driver")
    prof = load_profile("step", ['faults=[{"type": "drop", "node": "driver", "message": "MotorCommand", "t_start_s": 0.1}]'])
    with pytest.raises(Exception, match="no fault injector"):
        run_on_bus(prof, RunOptions(bus=resolve_bus_config(), output=tmp_path / "x.mcap", mode="lockstep", driver_exe=exe))


_FORBIDDEN = ("malloc", "_malloc_r", "calloc", "realloc", "free", "_free_r", "_sbrk", "_sbrk_r", "printf",
              "_printf_r", "sprintf", "snprintf", "vfprintf", "_vfprintf_r", "puts", "fopen", "fwrite", "fputs",
              "__sfp", "_fflush_r")


def arm_link_report(elf: Path) -> tuple[dict[str, int], list[str]]:
    """(text/data/bss sizes, forbidden library symbols linked in) of the Cortex-M4F image."""
    size = subprocess.run(["arm-none-eabi-size", str(elf)], capture_output=True, text=True, check=True).stdout
    text, data, bss = (int(x) for x in size.splitlines()[1].split()[:3])
    nm = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    syms = {line.split()[-1] for line in nm.splitlines() if line.strip()}
    return {"text": text, "data": data, "bss": bss}, sorted(s for s in _FORBIDDEN if s in syms)


def test_core_cross_compiles_for_cortex_m4f_without_malloc_printf_or_stdio():
    """The core alone (with a do-nothing HAL) for -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard,
    linked against newlib: no allocator, no printf, no stdio in the image."""
    import shutil

    if shutil.which("arm-none-eabi-gcc") is None:
        pytest.skip("no arm-none-eabi-gcc (Debian: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi; "
                    ".ci/run installs it when it can)")
    r = subprocess.run(["make", "-s", "-C", str(fw.FIRMWARE), "arm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    sizes, bad = arm_link_report(fw.BUILD / "arm" / "sea_core.elf")
    assert bad == []
    assert sizes["text"] < 64 * 1024 and sizes["bss"] < 4096


def test_the_fuzz_invariants_reject_a_driver_that_commands_torque_when_not_enabled(tmp_path):
    fuzz = _mutant(tmp_path, "fuzz-mutant", "SEA_MUTANT_TORQUE_WHEN_DISABLED", lib="fuzz")
    r = subprocess.run([str(fuzz), "100000", "11"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "while not ENABLED" in r.stderr


# ------------------------------------------------------------------ differential: C core == Python core, frame by frame
def _mixed_stream(rng: np.random.Generator, n: int, b):
    """(id, data, now_s, received_s) of a bench and a plant talking to driver 1, with replays, bit flips,
    other nodes' frames, random bytes, parameter writes, stops and gaps longer than the watchdogs.
    ``b`` (a test_driver_core.Bench) builds the genuine frames; the caller moves it to granted sessions."""
    t, sent = 0.0, []
    for _ in range(n):
        # jittered: with exact multiples of 0.2 ms a watchdog or heartbeat boundary is hit exactly, where the
        # Python core's float seconds and the C core's integer nanoseconds round differently
        t += float(rng.choice([2e-4, 2e-4, 2e-4, 1e-3, 3e-3, 0.03])) * float(rng.uniform(0.97, 1.03))
        r = rng.random()
        if r < 0.35:
            f = b.enc_frame(theta=float(rng.normal(0, 0.02)))
        elif r < 0.6:
            f = b.sp_frame(float(rng.uniform(-32, 32)), float(rng.normal(0, 100)), float(rng.normal(0, 1e4)))
        elif r < 0.72:
            cmd = str(rng.choice(["ENABLE", "ENABLE", "DISABLE", "ESTOP", "CLEAR_FAULT", "NOP"]))
            f = b.ctl_frame(cmd)
        elif r < 0.76:
            tag = int(rng.integers(1, 60000))
            f = frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=1, session=tag)
        elif r < 0.82:
            name = str(rng.choice(["TAU_MAX", "EPS_INV", "FEEDFORWARD", "E2E_MAX_DELTA", "SETPOINT_TIMEOUT",
                                   "ENCODER_TIMEOUT", "Q12", "LOCKSTEP_PERIOD", "COUNTS_PER_REV"]))
            val = {"TAU_MAX": rng.uniform(0, 40), "EPS_INV": rng.uniform(0, 2000), "FEEDFORWARD": rng.integers(0, 2),
                   "E2E_MAX_DELTA": rng.integers(0, 5), "SETPOINT_TIMEOUT": rng.uniform(0, 0.5),
                   "ENCODER_TIMEOUT": rng.uniform(0, 0.5), "Q12": rng.uniform(-2, 2),
                   "LOCKSTEP_PERIOD": rng.integers(0, 3), "COUNTS_PER_REV": 2 ** int(rng.integers(9, 20))}[name]
            f = b.par_frame(name, float(val))
        elif r < 0.9 and sent:
            f = sent[int(rng.integers(0, len(sent)))]  # a replay of anything sent before
        elif r < 0.95 and sent:
            fid, data = sent[-1]
            bit = int(rng.integers(0, 64))
            f = (fid, bytes(x ^ (1 << (bit % 8)) if i == bit // 8 else x for i, x in enumerate(data)))
        else:
            f = (int(rng.choice([0x011, 0x031, 0x041, 0x601, 0x032, 0x042])), rng.bytes(int(rng.choice([8, 8, 4]))))
        sent.append(f)
        yield f[0], f[1], t, (None if rng.random() < 0.5 else t - float(rng.choice([0.0, 1e-4, 0.01])))


@pytest.mark.parametrize("seed", [int(s) for s in os.environ.get("SEA_DIFF_SEEDS", "1,2,3").split(",")])
def test_c_core_answers_every_frame_like_the_python_core(seed):
    """6000 frames per seed into both cores: after every frame the same state, fault, session and
    rejected count, and the same frames out, byte for byte, except the controller's float: TauM within
    2 mN m + 0.1 % (float32 through the rate estimator's 1/dt and the CLF gains, over random parameters)
    and V to float32 precision (Active/Saturated may differ where psi0 rounds across 0). SEA_DIFF_SEEDS=
    4,5,... runs more seeds (seeds 1..40 checked while writing this)."""
    from test_driver_core import Bench

    from bench.driver.core import DriverConfig, DriverCore

    _built("lib")
    cfg = DriverConfig(setpoint_timeout_s=0.25, encoder_timeout_s=0.25)  # faults happen, but not on every gap
    py, c = DriverCore(CODEC, cfg), fw.CDriverCore(CODEC, cfg)
    rng = np.random.default_rng(seed)
    id_cmd, id_tel = CODEC.frame_id("MotorCommand", 1), CODEC.frame_id("DriverTelemetry", 1)
    grant = CODEC.frame_id("SessionGrant", 1)
    bench = Bench(open_session=False)
    stream = _mixed_stream(rng, 6000, bench)
    n_cmd = n_torque = 0
    for k, (fid, data, t, rx) in enumerate(stream):
        a = py.poll(t) if k % 7 == 0 else []
        b = c.poll(t) if k % 7 == 0 else []
        a += py.on_frame(fid, data, t, rx)
        b += c.on_frame(fid, data, t, rx)
        where = f"frame {k} ({fid:#x} {data.hex()}) at {t:.4f}"
        assert (c.state, c.fault_code, c.session, c.rejected_frames) == \
               (py.state, py.fault_code, py.session, py.rejected_frames), where
        assert [f for f, _ in b] == [f for f, _ in a], where
        for (f, x), (_, y) in zip(a, b):
            if f == id_cmd:
                px, cy = frames.parse_motor_command(CODEC, x), frames.parse_motor_command(CODEC, y)
                assert (cy.enabled, cy.echo_seq, cy.counter) == (px.enabled, px.echo_seq, px.counter), where
                assert abs(cy.tau_m_nm - px.tau_m_nm) <= 0.002 + 1e-3 * abs(px.tau_m_nm), where
                n_cmd += 1
                n_torque += px.tau_m_nm != 0.0
            elif f == id_tel:
                px, cy = frames.parse_driver_telemetry(CODEC, x), frames.parse_driver_telemetry(CODEC, y)
                assert abs(cy.tau_s_nm - px.tau_s_nm) <= 0.002 and abs(cy.tau_m_nm - px.tau_m_nm) <= 0.002, where
                assert cy.v == pytest.approx(px.v, rel=1e-3, abs=1e-3), where
            else:
                assert y == x, where
        for f, x in a:
            if f == grant:  # the stream's bench follows the granted session (as the bench does)
                bench.session = frames.parse_session_grant(CODEC, x).session
                bench.c_sp = bench.c_par = 0
                bench.c_ctl = 1
    assert n_cmd > 200 and n_torque > 20, (n_cmd, n_torque)  # the stream reached ENABLED and the QP


@pytest.mark.slow
def test_safety_rule_attacks_over_the_bus_against_sea_driver():
    """Rules 1, 3, 4 against the running C driver over the host-local bus: a stop of another session is
    refused, a stop with no session and an old sequence number is honoured, replayed ENABLE/CLEAR_FAULT
    and OPEN_SESSION frames of the session do not bring it back, a frame re-sent on node 2's ID is not
    taken by node 2; a fresh CLEAR_FAULT of the session is (positive control)."""
    exe = _built("sea-driver")
    group, port = host_local_channel()
    cfg = resolve_bus_config(channel=group, port=port)
    hb_id, grant_id = CODEC.frame_id("Heartbeat", 1), CODEC.frame_id("SessionGrant", 1)
    procs = [subprocess.Popen([str(exe), *cfg.cli_args(), "--node-id", str(n), "--parent-pid", str(os.getpid())])
             for n in (1, 2)]
    try:
        _wait_heartbeats(cfg, {hb_id, CODEC.frame_id("Heartbeat", 2)})
        with open_bus(cfg) as bus:
            def exchange(frame, node: int = 1) -> list:
                bus.send(*frame)
                out, until = [], time.monotonic() + 0.3
                while time.monotonic() < until:
                    fr = bus.recv(0.05)
                    if fr is not None and fr.arbitration_id & 0xF == node and fr.arbitration_id in (
                            CODEC.frame_id("Heartbeat", node), CODEC.frame_id("SessionGrant", node)):
                        out.append(fr)
                return out

            def state_after(frame, node: int = 1) -> str | None:
                hbs = [frames.parse_heartbeat(CODEC, f.data) for f in exchange(frame, node)
                       if f.arbitration_id == CODEC.frame_id("Heartbeat", node)]
                return hbs[-1].state if hbs else None

            open_req = frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=1, session=77)
            g = [frames.parse_session_grant(CODEC, f.data) for f in exchange(open_req) if f.arbitration_id == grant_id]
            assert len(g) == 1 and g[0].request_tag == 77
            s = g[0].session
            ctl = lambda cmd, seq, sess=s, node=1: frames.driver_control(CODEC, cmd, seq, node_id=node, session=sess)  # noqa: E731
            for k, name in enumerate(("SETPOINT_TIMEOUT", "ENCODER_TIMEOUT")):  # no plant, no setpoints: 2 s
                exchange(frames.param_set(CODEC, name, 2.0, k, node_id=1, session=s))
            enable = ctl("ENABLE", 1)
            assert state_after(enable) == "ENABLED"
            assert state_after(ctl("ESTOP", 5, s ^ 0x0100)) == "ENABLED"  # another session's stop: refused
            assert state_after(ctl("NOP", 2)) == "ENABLED"
            assert state_after(ctl("ESTOP", 0, 0)) == "FAULT"  # no session, old sequence: honoured
            clear = ctl("CLEAR_FAULT", 3)
            assert state_after(clear) == "DISABLED"  # positive control: a fresh CLEAR_FAULT of the session
            assert state_after(ctl("ESTOP", 0, 0)) == "FAULT"
            for replay in (clear, enable, open_req):  # replays: never back to ENABLED
                exchange(replay)
            assert state_after(ctl("NOP", 4)) == "FAULT"
            # node 1's frame re-sent on node 2's ID: the CRC binds the node id, node 2 does not take it
            fid, data = frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=1, session=78)
            assert [f for f in exchange((CODEC.frame_id("DriverControl", 2), data), node=2)
                    if f.arbitration_id == CODEC.frame_id("SessionGrant", 2)] == []
    finally:
        for p in procs:
            p.terminate()
            p.wait(timeout=30)


def test_c_controller_applies_the_degenerate_case_rule():
    """On the CLF line p12 e + p22 e_dot = 0 (hit exactly in float32) psi1 == 0 and psi0 = psi0_z <= 0:
    output 0, inactive. Just off it, with a tau_d_ddot so large that |-psi0/psi1| >= 1e12 N m: the rule's
    least-violation box end -sign(psi1) tau_max, saturated, tau_qp = -+1e12 (a plain -psi0/psi1 would
    give a torque of about 1e12 N m before saturation hid it, or inf/NaN at psi1 = 0)."""
    _built("lib")
    eps, k, J, b, tau_max = 1.0 / 900.0, 300.0, 0.025, 1.0, 30.0
    p12 = float(np.float32(1.0 / eps))
    p22 = float(np.float32(math.sqrt(3.0)))
    x = 2.0 ** -12
    tau_d, dot = -p22 * x, p12 * x  # th = thd = 0: e = p22 x, e_dot = -p12 x, both exact in float32
    r = fw.c_clf(J, b, k, eps, tau_max, (1.0, 0.0, 1.0), 0.0, 0.0, tau_d, dot, 0.0)
    assert r.psi1 == 0.0 and r.psi0 <= 0.0 and (r.tau_m, r.active, r.saturated) == (0.0, False, False)
    for ddot in (1e20, -1e20):
        r = fw.c_clf(J, b, k, eps, tau_max, (1.0, 0.0, 1.0), 0.0, 0.0, tau_d, dot * (1 + 2.0 ** -20), ddot)
        if r.psi0 > 0.0:
            break
    assert r.psi1 != 0.0 and r.psi0 >= 1e12 * abs(r.psi1)
    assert r.saturated and r.active and r.tau_m == -math.copysign(tau_max, r.psi1)
    assert r.tau_qp == pytest.approx(-math.copysign(1e12, r.psi1))
    py = ResClfQp(J, b, k, eps, tau_max).solve(0.0, 0.0, tau_d, dot * (1 + 2.0 ** -20), ddot)
    assert (py.tau_m, py.saturated) == (r.tau_m, True)


def test_a_missing_driver_exe_is_a_one_line_error():
    r = subprocess.run([sys.executable, "-m", "bench.cli", "run", "step", "--mode", "lockstep", "--driver-exe",
                        "/nonexistent/sea-driver"], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "not an executable file" in r.stderr and len(r.stderr.strip().splitlines()) == 1
