"""The plant emulator's logic, pure: the SEA rig with encoders and disturbances behind CAN frames.

:class:`PlantCore` holds the rig state and its own simulated time ``t_s``. It never reads a clock:
the caller decides when time advances (offline and lockstep: a whole tick after each command;
realtime: up to the wall-clock instant at which a command arrived, see :meth:`integrate_to`).

Per tick n (t_n = n * dt): :meth:`emit` sends EncoderFeedback(seq = n mod 2^16) of the state at t_n
(plus PlantTruth every ``truth_decimation`` ticks); a valid MotorCommand echoing a recent seq sets the
motor torque, held (zero-order hold) until the next one, delayed by ``transport_delay_ticks`` ticks if
asked. Without a valid command for ``command_timeout_s`` the motor torque is zero.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.protocol import AliveCounter, Codec, Verdict, frames
from plant_emulator.disturbances import DisturbanceSet
from plant_emulator.encoders import Encoder
from plant_emulator.integrator import rk4_step
from plant_emulator.models import (
    LockedParams,
    WeightedLinkParams,
    equilibrium_state,
    joint_state,
    motor_angle,
    rig_params,
    scalar_model_for,
    spring_torque,
)

Out = list[tuple[int, bytes]]


@dataclass(frozen=True)
class PlantConfig:
    """Everything the emulator needs, resolved from a profile."""

    params: LockedParams | WeightedLinkParams
    dt_s: float
    substeps: int
    counts_per_rev: int
    motor_noise_counts: float
    joint_noise_counts: float
    seed: int
    disturbance_specs: tuple[Any, ...]
    duration_s: float
    initial_spring_torque_nm: float
    command_timeout_s: float
    transport_delay_ticks: int
    truth_decimation: int
    driver_node_id: int = 1
    heartbeat_period_s: float = 0.02
    #: the actuator's own physical torque limit [N m]: a command beyond it is clamped and counted
    tau_limit_nm: float = 32.0

    @classmethod
    def from_profile(cls, profile: Any, driver_node_id: int = 1) -> PlantConfig:
        """Resolve the plant's configuration from a validated :class:`bench.profiles.Profile`."""
        r = profile.rig
        e = r.encoders
        return cls(params=rig_params(r), dt_s=profile.controller.dt_s, substeps=r.substeps,
                   counts_per_rev=e.counts_per_rev, motor_noise_counts=e.motor_noise_counts,
                   joint_noise_counts=e.joint_noise_counts, seed=e.seed,
                   disturbance_specs=tuple(profile.disturbances), duration_s=profile.duration_s,
                   initial_spring_torque_nm=r.initial_spring_torque_nm,
                   command_timeout_s=profile.timeouts.command_s,
                   transport_delay_ticks=profile.controller.transport_delay_ticks,
                   truth_decimation=profile.truth_decimation, driver_node_id=driver_node_id,
                   tau_limit_nm=r.tau_limit_nm)


class PlantCore:
    """The emulated rig as a bus node."""

    node_name = "PLANT"

    def __init__(self, codec: Codec, config: PlantConfig) -> None:
        self.codec = codec
        self.cfg = c = config
        self.f = scalar_model_for(c.params)  # one run: the parameters folded into the model once
        self.x = tuple(float(v) for v in equilibrium_state(c.params, c.initial_spring_torque_nm))
        self.tick = 0
        self.t_s = 0.0
        n_ticks = int(math.ceil(c.duration_s / c.dt_s)) + 16
        self.motor_encoder = Encoder(c.counts_per_rev, c.motor_noise_counts, seed=2 * c.seed)
        self.joint_encoder = Encoder(c.counts_per_rev, c.joint_noise_counts, seed=2 * c.seed + 1)
        self.motor_encoder.prepare(n_ticks)
        self.joint_encoder.prepare(n_ticks)
        dist = DisturbanceSet.from_specs(list(c.disturbance_specs), c.duration_s)
        self.disturbance = None if dist.is_empty else dist
        self.node_id = codec.node_ids[self.node_name]
        self.state = "RUNNING"
        self.tau_m = 0.0
        self._pending: deque[tuple[int, float]] = deque()  # (apply from tick, tau) for transport delay
        self._last_cmd_s: float | None = None
        self.command_timeouts = 0
        self.commands_applied = 0
        self.late_cycles = 0
        self.stale_commands = 0
        self.torque_limit_violations = 0  # commands beyond the actuator's limit (clamped when applied)
        self.invalid_commands = 0  # Enabled=0 with a non-zero torque (applied as zero)
        self.tau_applied_max_nm = 0.0  # largest |torque| taken from a command (after the clamp)
        self.events: list[tuple[float, str, dict[str, Any]]] = []
        self._enc_counter = AliveCounter()
        self._hb_counter = AliveCounter()
        self._last_hb_s = -math.inf
        self.command_frame_id = codec.frame_id("MotorCommand", c.driver_node_id)
        self._rx_cmd = codec.e2e_receiver("MotorCommand", node_id=c.driver_node_id)
        self._timed_out = False
        self.last_command_seq: int | None = None
        self._truth_limit = codec.symmetric_limit("PlantTruth", "TauSTrue")
        self._rate_limit = codec.symmetric_limit("PlantTruth", "JointRate")

    # ---------------------------------------------------------------- outputs
    def emit(self) -> Out:
        """Frames of the current tick: EncoderFeedback, and PlantTruth every ``truth_decimation`` ticks."""
        c = self.cfg
        n = self.tick
        q, q_dot = joint_state(self.x)
        out = [frames.encoder_feedback(
            self.codec, n & 0xFFFF, self.motor_encoder.counts(motor_angle(self.x), n),
            self.joint_encoder.counts(q, n), self._enc_counter.next(), node_id=c.driver_node_id)]
        if n % c.truth_decimation == 0:
            tau_ext = self.disturbance.torque(self.t_s, q, q_dot) if self.disturbance is not None else 0.0
            tau_s, tau_ext = truth_torques(self.x, c.params, tau_ext, self._truth_limit)
            out.append(frames.plant_truth(self.codec, tau_s, q, _clip(q_dot, self._rate_limit), tau_ext,
                                          node_id=c.driver_node_id))
        return out

    def heartbeat(self, now_s: float) -> Out:
        """The plant's heartbeat frame when it is due at ``now_s``."""
        if now_s - self._last_hb_s < self.cfg.heartbeat_period_s:
            return []
        self._last_hb_s = now_s
        fault = "COMMAND_TIMEOUT" if self._timed_out else "NONE"
        return [frames.heartbeat(self.codec, self.node_id, self.state, fault, self._hb_counter.next(),
                                 rejected_frames=self.rejected_frames,
                                 late_cycles=self.late_cycles)]

    @property
    def rejected_frames(self) -> int:
        """Motor commands refused: failed E2E checks or answering a stale tick."""
        return self._rx_cmd.rejected + self.stale_commands

    # ---------------------------------------------------------------- inputs
    def on_frame(self, arbitration_id: int, data: bytes, now_s: float, received_s: float | None = None) -> Out:
        """Take a MotorCommand (others are ignored). Returns frames to send (none)."""
        if arbitration_id != self.command_frame_id:
            return []
        if self._rx_cmd.check(data, now_s, received_s) is not Verdict.OK:
            return []
        s = self.codec.decode(arbitration_id, data).signals
        echo = s["EchoSeq"]
        age = (self.tick - echo) & 0xFFFF
        if age > 1:  # answers a tick that is not the current or the previous one: stale
            self.stale_commands += 1
            return []
        tau = float(s["TauM"])
        lim = self.cfg.tau_limit_nm
        if not s["Enabled"] and tau != 0.0:
            # a disabled driver commands exactly zero (the DBC's rule): the flag wins, the frame is counted
            self.invalid_commands += 1
            self.events.append((now_s, "invalid_command", {"tau_m_nm": tau, "enabled": False}))
            tau = 0.0
        if tau > lim or tau < -lim:
            self.torque_limit_violations += 1
            self.events.append((now_s, "torque_limit_violation", {"tau_m_nm": tau, "limit_nm": lim}))
            tau = lim if tau > 0 else -lim
        if abs(tau) > self.tau_applied_max_nm:
            self.tau_applied_max_nm = abs(tau)
        self.commands_applied += 1
        self.last_command_seq = echo
        self._last_cmd_s = now_s
        d = self.cfg.transport_delay_ticks
        if d:
            self._pending.append((self.tick + d, tau))
        else:
            self.tau_m = tau
        self._timed_out = False
        return []

    # ---------------------------------------------------------------- time
    def _effective_tau(self, now_s: float) -> float:
        while self._pending and self._pending[0][0] <= self.tick:
            self.tau_m = self._pending.popleft()[1]
        last = self._last_cmd_s
        if last is None or now_s - last > self.cfg.command_timeout_s:
            if not self._timed_out and last is not None:
                self.command_timeouts += 1
                self.events.append((now_s, "command_timeout", {"last_command_s": last}))
            self._timed_out = last is not None
            self._pending.clear()  # commands from before the timeout are never applied later
            self.tau_m = 0.0
            return 0.0
        return self.tau_m

    def integrate_to(self, t_s: float) -> None:
        """Integrate from ``t_s`` now to ``t_s`` with the motor torque in effect (zero-order hold)."""
        h = t_s - self.t_s
        if h <= 0.0:
            return
        tau = self._effective_tau(self.t_s)
        c = self.cfg
        self.x = integrate(self.f, self.t_s, self.x, tau, c.params, h, c.dt_s, c.substeps, self.disturbance)
        self.t_s = t_s

    def advance(self) -> None:
        """Integrate to the next tick boundary and make it the current tick."""
        self.integrate_to((self.tick + 1) * self.cfg.dt_s)
        self.tick += 1


def integrate(f: Any, t_s: float, x: Any, tau_m: Any, params: Any, h_s: float, dt_s: float, substeps: int,
              disturbance: Any) -> Any:
    """The rig's state ``h_s`` seconds after ``t_s`` with the motor torque ``tau_m`` held (zero-order
    hold), RK4 with ``substeps`` per control period ``dt_s`` (at least one): one run (a state tuple)
    or a batch (an ``(n_states, n_runs)`` array, ``tau_m`` and the parameters per run)."""
    n = max(1, int(math.ceil(substeps * h_s / dt_s - 1e-9)))
    return rk4_step(f, t_s, x, tau_m, params, h_s, n, disturbance)


def truth_torques(x: Any, params: Any, tau_ext: Any, limit_nm: float) -> tuple[Any, Any]:
    """The spring torque and the external torque as a PlantTruth frame carries them (clipped to the
    frame's range ``limit_nm``), of one run's state or of a batch's."""
    return _clip(spring_torque(x, params), limit_nm), _clip(tau_ext, limit_nm)


def _clip(v: Any, lim: float) -> Any:
    if isinstance(v, np.ndarray):
        return np.minimum(np.maximum(v, -lim), lim)
    return lim if v > lim else (-lim if v < -lim else v)
