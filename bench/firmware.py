"""The C reference driver (``firmware/``) from Python: build it, and drive its core through ctypes.

``build(target)`` runs ``make -C firmware TARGET`` (``sea-driver``, ``lib``, ``san``, ``fuzz``) and
returns the built path, or raises :class:`FirmwareUnavailable` with the reason (no C compiler, no
make, a build error). :class:`CDriverCore` has the interface of :class:`bench.driver.core.DriverCore`
that the tests use (``on_frame``, ``poll``, ``shutdown``, ``state``, ``fault_code``, ``session``,
``rejected_frames``), so the same frame-level tests run against both; :func:`c_clf` evaluates the C
controller once.
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
BUILD = FIRMWARE / "build"
_TARGETS = {"sea-driver": BUILD / "sea-driver", "lib": BUILD / "libsea_core.so", "fuzz": BUILD / "fuzz_frames",
            "san": BUILD / "san" / "sea-driver", "san-fuzz": BUILD / "san" / "fuzz_frames"}
_STATES = {0: "DISABLED", 1: "ENABLED", 2: "FAULT"}
_FAULTS = ("NONE", "SETPOINT_TIMEOUT", "ENCODER_TIMEOUT", "ENCODER_INVALID", "SETPOINT_INVALID", "ESTOP",
           "INTERNAL", "COMMAND_TIMEOUT", "PROTOCOL_MISMATCH")


class FirmwareUnavailable(RuntimeError):
    """The firmware cannot be built here (the reason is the message)."""


def compiler() -> str | None:
    """The C compiler make would use, if any."""
    return shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")


def build(target: str = "sea-driver") -> Path:
    """Build ``target`` with ``make -C firmware`` (incremental) and return the file it makes."""
    if compiler() is None:
        raise FirmwareUnavailable("no C compiler (cc/gcc/clang) on PATH: the C driver cannot be built")
    if shutil.which("make") is None:
        raise FirmwareUnavailable("no make on PATH: the C driver cannot be built")
    make_target = {"san-fuzz": "san"}.get(target, "all" if target == "sea-driver" else target)
    r = subprocess.run(["make", "-s", "-C", str(FIRMWARE), make_target], capture_output=True, text=True)
    if r.returncode != 0:
        raise FirmwareUnavailable(f"make -C firmware {make_target} failed: {(r.stderr or r.stdout).strip()[-400:]}")
    return _TARGETS[target]


_lib: ctypes.CDLL | None = None
#: load this shared library instead of building firmware/build/libsea_core.so (tests of broken builds)
BUILD_LIB_OVERRIDE: str | None = None


def load_lib() -> ctypes.CDLL:
    """The core as a shared library (built on first use)."""
    global _lib
    if _lib is None:
        lib = ctypes.CDLL(BUILD_LIB_OVERRIDE or str(build("lib")))
        u16p, u8p = ctypes.POINTER(ctypes.c_uint16), ctypes.POINTER(ctypes.c_uint8)
        lib.sea_shim_sizeof.restype = ctypes.c_size_t
        lib.sea_shim_init.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_int]
        for f in ("sea_shim_state", "sea_shim_fault_code", "sea_shim_session"):
            getattr(lib, f).argtypes = [ctypes.c_void_p]
        for f in ("sea_shim_rejected", "sea_shim_late_cycles"):
            getattr(lib, f).argtypes = [ctypes.c_void_p]
            getattr(lib, f).restype = ctypes.c_uint
        lib.sea_shim_on_frame.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_int,
                                          ctypes.c_longlong, ctypes.c_longlong, ctypes.c_int, u16p, u8p]
        lib.sea_shim_poll.argtypes = [ctypes.c_void_p, ctypes.c_longlong, u16p, u8p]
        lib.sea_shim_shutdown.argtypes = [ctypes.c_void_p, ctypes.c_longlong, u16p, u8p]
        d, f = ctypes.c_double, ctypes.c_float
        lib.sea_shim_clf.argtypes = [d] * 8 + [f] * 5 + [ctypes.POINTER(f), u8p]
        lib.sea_shim_clf_loop.argtypes = [ctypes.c_long]
        lib.sea_shim_clf_loop.restype = ctypes.c_float
        lib.sea_shim_foreign.argtypes = [ctypes.c_void_p]
        lib.sea_shim_foreign.restype = ctypes.c_uint
        lib.sea_shim_tau_d.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_float)]
        lib.sea_shim_config.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_double)]
        lib.sea_shim_init_full.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_double), ctypes.c_double,
                                           ctypes.c_double, ctypes.c_int]
        lib.sea_shim_counters.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint)]
        _lib = lib
    return _lib


@dataclass(frozen=True)
class CClfResult:
    tau_m: float
    tau_qp: float
    V: float
    psi0: float
    psi1: float
    e: float
    e_dot: float
    active: bool
    saturated: bool


def c_clf(J: float, b: float, k: float, eps: float, tau_max: float, q: tuple[float, float, float],
          theta: float, theta_dot: float, tau_d: float, tau_d_dot: float = 0.0, tau_d_ddot: float = 0.0) -> CClfResult:
    """One evaluation of the C (float32) RES-CLF QP."""
    lib = load_lib()
    out = (ctypes.c_float * 7)()
    flags = (ctypes.c_uint8 * 2)()
    if lib.sea_shim_clf(J, b, k, eps, tau_max, *q, theta, theta_dot, tau_d, tau_d_dot, tau_d_ddot, out, flags):
        raise ValueError("C controller refused the parameters")
    return CClfResult(*[float(v) for v in out], bool(flags[0]), bool(flags[1]))


class CDriverCore:
    """The C driver core behind DriverCore's frame interface (times in seconds, as DriverCore)."""

    def __init__(self, codec: object = None, config: object = None) -> None:
        from bench.driver.core import DriverConfig

        lib = self._lib = load_lib()
        c = config or DriverConfig()
        v = (ctypes.c_double * 21)(c.node_id, c.eps_inv, c.tau_max, c.J_kgm2, c.b_nms, c.k_nm_per_rad,
                                   c.setpoint_timeout_s, c.encoder_timeout_s, float(c.feedforward),
                                   c.rate_cutoff_hz, c.counts_per_rev, c.e2e_max_delta, c.telemetry_decimation,
                                   *c.Q, c.lockstep_period_ticks, c.pd_kp, c.pd_kd, c.dob_cutoff_hz,
                                   c.controller_kind)
        self._mem = ctypes.create_string_buffer(lib.sea_shim_sizeof())
        if lib.sea_shim_init_full(self._mem, v, c.control_rate_hz, c.heartbeat_period_s, c.first_session) != 0:
            raise ValueError("C driver refused the configuration")
        self.node_id = c.node_id
        self._ids = (ctypes.c_uint16 * 3)()
        self._data = (ctypes.c_uint8 * 24)()

    def _out(self, n: int) -> list[tuple[int, bytes]]:
        raw = bytes(self._data)
        return [(int(self._ids[i]), raw[8 * i:8 * i + 8]) for i in range(n)]

    def on_frame(self, arbitration_id: int, data: bytes, now_s: float, received_s: float | None = None):
        n = self._lib.sea_shim_on_frame(self._mem, arbitration_id, bytes(data), len(data), round(now_s * 1e9),
                                        0 if received_s is None else round(received_s * 1e9),
                                        received_s is not None, self._ids, self._data)
        return self._out(n)

    def poll(self, now_s: float):
        return self._out(self._lib.sea_shim_poll(self._mem, round(now_s * 1e9), self._ids, self._data))

    def shutdown(self, now_s: float):
        return self._out(self._lib.sea_shim_shutdown(self._mem, round(now_s * 1e9), self._ids, self._data))

    @property
    def state(self) -> str:
        return _STATES[self._lib.sea_shim_state(self._mem)]

    @property
    def fault_code(self) -> str:
        return _FAULTS[self._lib.sea_shim_fault_code(self._mem)]

    @property
    def session(self) -> int:
        return self._lib.sea_shim_session(self._mem)

    @property
    def rejected_frames(self) -> int:
        return self._lib.sea_shim_rejected(self._mem)

    def _counter(self, i: int) -> int:
        out = (ctypes.c_uint * 8)()
        self._lib.sea_shim_counters(self._mem, out)
        return int(out[i])

    foreign_frames = property(lambda self: self._counter(6))
    decode_errors = property(lambda self: self._counter(1))
    bad_sequence = property(lambda self: self._counter(2))
    invalid_setpoints = property(lambda self: self._counter(3))
    control_rejected = property(lambda self: self._counter(4))
    param_rejected = property(lambda self: self._counter(5))

    @property
    def _tau_d(self) -> tuple[float, float, float] | None:
        """The setpoint in use (None: none, zero torque), as DriverCore._tau_d."""
        out = (ctypes.c_float * 3)()
        return tuple(float(v) for v in out) if self._lib.sea_shim_tau_d(self._mem, out) else None

    @property
    def cfg(self):
        """The configuration as a :class:`bench.driver.core.DriverConfig` (float32 values widened)."""
        from bench.driver.core import DriverConfig

        v = (ctypes.c_double * 21)()
        self._lib.sea_shim_config(self._mem, v)
        return DriverConfig(node_id=int(v[0]), eps_inv=v[1], tau_max=v[2], J_kgm2=v[3], b_nms=v[4],
                            k_nm_per_rad=v[5], setpoint_timeout_s=v[6], encoder_timeout_s=v[7],
                            feedforward=bool(v[8]), rate_cutoff_hz=v[9], counts_per_rev=int(v[10]),
                            e2e_max_delta=int(v[11]), telemetry_decimation=int(v[12]), Q=(v[13], v[14], v[15]),
                            lockstep_period_ticks=int(v[16]), pd_kp=v[17], pd_kd=v[18], dob_cutoff_hz=v[19],
                            controller_kind=int(v[20]))

    late_cycles = property(lambda self: self._counter(0))
