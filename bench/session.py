"""The bench node's frames, pure: parameters, driver control and the setpoint stream of a profile.

The offline simulator and ``bench run`` both take their frames from here, so they send the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

from bench.driver.params import SENT, profile_values
from bench.profiles import Profile
from bench.protocol import Codec, FrameCounter, frames

#: ParamSet order used to configure a driver from a profile (each answered by a ParamAck): the table's
PARAM_ORDER = SENT


def driver_params(profile: Profile, *, encoder_timeout_s: float | None = None,
                  setpoint_timeout_s: float | None = None, lockstep: bool = True) -> dict[str, float]:
    """The driver parameters a profile asks for, by ParamSet name (SI values; the one table,
    :mod:`bench.driver.params`, says where each comes from). Offline and lockstep: tick n waits for
    setpoint n // m (deterministic); realtime (``lockstep=False``): never waits."""
    over: dict[str, float] = {}
    if encoder_timeout_s is not None:
        over["ENCODER_TIMEOUT"] = encoder_timeout_s
    if setpoint_timeout_s is not None:
        over["SETPOINT_TIMEOUT"] = setpoint_timeout_s
    if not lockstep:
        over["LOCKSTEP_PERIOD"] = 0.0
    return profile_values(profile, over)


@dataclass
class BenchFrames:
    """Builds the bench's frames for one driver node in one session (keeps each stream's sequence).

    A session starts with :meth:`open_session` (the request, tagged ``request_tag``); once the driver's
    SessionGrant is heard, :meth:`start_session` binds every later frame to the granted session and
    restarts the sequences (control frames from 1, parameters and setpoints from 0).
    """

    codec: Codec
    profile: Profile
    driver_node_id: int = 1
    request_tag: int = 1

    def __post_init__(self) -> None:
        self.session = 0  # none yet: a granted session is never 0 (see grant_matches)
        self._sp = FrameCounter()
        self._ctl = FrameCounter()
        self._ctl.next()  # Seq 0 is the OPEN_SESSION request's
        self._par = FrameCounter()
        #: what the TorqueSetpoint frame can carry, from the DBC (the signal is clipped to it)
        self.setpoint_limits = setpoint_limits(self.codec)
        self.setpoint_period_ticks = self.profile.setpoint_decimation
        self.dt_s = self.profile.controller.dt_s
        self._signal = self.profile.setpoint.signal

    def open_session(self) -> tuple[int, bytes]:
        """The DriverControl OPEN_SESSION request (its Session field carries ``request_tag``)."""
        return frames.driver_control(self.codec, "OPEN_SESSION", 0, node_id=self.driver_node_id,
                                     session=self.request_tag)

    def grant_matches(self, grant: frames.SessionGrantFrame) -> bool:
        """True if ``grant`` answers this bench's request."""
        return grant.request_tag == self.request_tag and grant.session & 0xFF != 0

    def start_session(self, session: int) -> None:
        """Bind every later frame to ``session`` (as granted by the driver); sequences restart."""
        self.session = session
        self._sp.reset()
        self._ctl.reset()
        self._ctl.next()
        self._par.reset()

    def params(self, *, encoder_timeout_s: float | None = None, setpoint_timeout_s: float | None = None,
               lockstep: bool = True) -> list[tuple[str, tuple[int, bytes]]]:
        """One ParamSet frame per driver parameter (timeouts may be overridden), with its name."""
        vals = driver_params(self.profile, encoder_timeout_s=encoder_timeout_s, setpoint_timeout_s=setpoint_timeout_s,
                             lockstep=lockstep)
        return [(name, frames.param_set(self.codec, name, vals[name], self._par.next(), node_id=self.driver_node_id,
                                        session=self.session))
                for name in PARAM_ORDER]

    def control(self, command: str) -> tuple[int, bytes]:
        """A DriverControl frame (ENABLE, DISABLE, CLEAR_FAULT, ESTOP, NOP) of the session."""
        return frames.driver_control(self.codec, command, self._ctl.next(), node_id=self.driver_node_id,
                                     session=self.session)

    def setpoint_value(self, k: int) -> tuple[float, float, float]:
        """tau_d and its derivatives for setpoint k (time k * setpoint period), clipped to the frame's range."""
        t = k * self.setpoint_period_ticks * self.dt_s
        tau, dot, ddot = self._signal.evaluate(t)
        lt, ld, ldd = self.setpoint_limits
        return (_clip(tau, lt), _clip(dot, ld), _clip(ddot, ldd))

    def setpoint(self, k: int) -> tuple[int, bytes]:
        """The TorqueSetpoint frame of setpoint k."""
        tau, dot, ddot = self.setpoint_value(k)
        return frames.torque_setpoint(self.codec, tau, dot, ddot, self._sp.next(), node_id=self.driver_node_id,
                                      session=self.session)


def setpoint_limits(codec: Codec) -> tuple[float, float, float]:
    """The magnitudes TauD, TauDDot and TauDDdot can carry in a TorqueSetpoint frame (from the DBC)."""
    return tuple(codec.symmetric_limit("TorqueSetpoint", s) for s in ("TauD", "TauDDot", "TauDDdot"))  # type: ignore[return-value]


def _clip(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else float(v))
