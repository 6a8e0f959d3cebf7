"""PlantCore: encoders and truth behind frames, motor command ZOH, command watchdog, transport delay."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.profiles import load_profile
from bench.protocol import Codec, frames
from plant_emulator.core import PlantConfig, PlantCore, truth_torques
from plant_emulator.disturbances import DisturbanceSet
from plant_emulator.encoders import Encoder
from plant_emulator.integrator import rk4_step
from plant_emulator.models import (
    LockedParams,
    equilibrium_state,
    WeightedLinkParams,
    joint_state,
    locked_output,
    motor_angle,
    spring_torque,
)

CODEC = Codec.load()
DT = 1.0 / 5000.0
CPR = 2**18
PARAMS = LockedParams(0.025, 1.0, 300.0)
ID_ENC = CODEC.frame_id("EncoderFeedback", 1)
ID_TRUTH = CODEC.frame_id("PlantTruth", 1)
ID_CMD = CODEC.frame_id("MotorCommand", 1)


def make(**kw) -> PlantCore:
    base = dict(params=PARAMS, dt_s=DT, substeps=4, counts_per_rev=CPR, motor_noise_counts=0.0,
                joint_noise_counts=0.0, seed=0, disturbance_specs=(), duration_s=0.1,
                initial_spring_torque_nm=1.5, command_timeout_s=0.001, transport_delay_ticks=0,
                truth_decimation=5)
    base.update(kw)
    return PlantCore(CODEC, PlantConfig(**base))


class Driver:
    """Sends MotorCommand frames with a proper alive counter."""

    def __init__(self) -> None:
        self.counter = 0

    def frame(self, tau: float, echo: int) -> tuple[int, bytes]:
        f = frames.motor_command(CODEC, tau, echo, self.counter % 16)
        self.counter += 1
        return f

    def send(self, plant: PlantCore, tau: float, echo: int | None = None) -> None:
        fid, data = self.frame(tau, plant.tick if echo is None else echo)
        assert plant.on_frame(fid, data, plant.tick * DT) == []


def expected_step(plant: PlantCore, tau: float):
    """The state one tick on with ``tau`` held, from the model and integrator directly."""
    n = plant.tick
    h = (n + 1) * DT - n * DT  # the plant integrates from t_n to t_{n+1}
    return rk4_step(locked_output, n * DT, plant.x, tau, PARAMS, h, 4)


def advance_checked(plant: PlantCore, tau: float) -> bool:
    exp = expected_step(plant, tau)
    plant.advance()
    return plant.x == exp


def encoder(plant: PlantCore) -> frames.EncoderFeedbackFrame:
    out = plant.emit()
    enc = [d for fid, d in out if fid == ID_ENC]
    assert len(enc) == 1
    return frames.parse_encoder_feedback(CODEC, enc[0])


# ------------------------------------------------------------------ encoders / truth
@pytest.mark.parametrize("tau0", [1.5, -2.0, 0.0])
def test_locked_rig_at_rest_encoder_counts(tau0):
    p = make(initial_spring_torque_nm=tau0)
    assert p.x == (tau0 / 300.0, 0.0)
    e = encoder(p)
    assert e.seq == 0
    assert e.motor_counts == math.floor(tau0 / 300.0 * CPR / (2 * math.pi) + 0.5) % CPR
    assert e.joint_counts == 0
    from bench.control import theta_delta_from_counts
    assert 300.0 * theta_delta_from_counts(e.motor_counts, e.joint_counts, CPR) == pytest.approx(tau0, abs=0.005)


def test_weighted_link_encoder_counts_match_state():
    prof = load_profile("hold_push")
    p = PlantCore(CODEC, PlantConfig.from_profile(prof))
    q, _, qm, _ = p.x
    assert spring_torque(p.x, p.cfg.params) == pytest.approx(2.0)
    assert q != 0.0
    e = encoder(p)
    assert e.joint_counts == math.floor(q * CPR / (2 * math.pi) + 0.5) % CPR
    assert e.motor_counts == math.floor(qm * CPR / (2 * math.pi) + 0.5) % CPR


def test_encoder_seq_and_alive_counter_advance():
    p = make()
    seen = []
    for _ in range(20):
        e = encoder(p)
        seen.append((e.seq, e.counter))
        p.advance()
    assert seen == [(n, n % 16) for n in range(20)]


def test_truth_every_truth_decimation_ticks_with_true_spring_torque():
    p = make(truth_decimation=4)
    drv = Driver()
    ticks = []
    for n in range(17):
        out = p.emit()
        truth = [d for fid, d in out if fid == ID_TRUTH]
        if truth:
            ticks.append(n)
            tr = frames.parse_plant_truth(CODEC, truth[0])
            assert tr.tau_s_true_nm == pytest.approx(spring_torque(p.x, PARAMS), abs=0.0005)
            assert tr.tau_ext_nm == 0.0 and tr.joint_angle_rad == 0.0
        drv.send(p, 4.0)
        p.advance()
    assert ticks == [0, 4, 8, 12, 16]
    assert spring_torque(p.x, PARAMS) != pytest.approx(1.5, abs=0.01)  # the state did move


# ------------------------------------------------------------------ motor command
def test_motor_command_held_over_the_tick():
    p = make()
    drv = Driver()
    for n, tau in enumerate([3.0, 3.0, -2.0, 0.5, 10.0, 0.0, 7.25]):
        p.emit()
        drv.send(p, tau)
        assert advance_checked(p, tau), n
        assert p.tick == n + 1
    assert p.command_timeouts == 0


def test_no_command_is_zero_torque():
    a, b = make(), make()
    drv = Driver()
    for _ in range(30):
        a.emit()
        b.emit()
        drv.send(b, 0.0)
        a.advance()
        b.advance()
    assert a.x == b.x
    assert a.x != make().x  # the spring torque made it move


def test_command_timeout_zero_torque_and_heartbeat():
    p = make()
    drv = Driver()
    p.emit()
    drv.send(p, 5.0)
    assert advance_checked(p, 5.0)
    while p.tick * DT <= 0.001 + 2 * DT:  # let the 1 ms command timeout pass
        p.advance()
    for _ in range(10):
        assert advance_checked(p, 0.0)  # zero torque, not the held 5 N m
    assert p.command_timeouts == 1
    assert [kind for _, kind, _ in p.events] == ["command_timeout"]
    hb = frames.parse_heartbeat(CODEC, p.heartbeat(p.t_s)[0][1])
    assert (hb.state, hb.fault_code) == ("RUNNING", "COMMAND_TIMEOUT")
    # a fresh command is applied again and clears the fault
    drv.send(p, 2.0)
    assert advance_checked(p, 2.0)
    hb = frames.parse_heartbeat(CODEC, p.heartbeat(p.t_s + 0.02)[0][1])
    assert hb.fault_code == "NONE"


def test_command_timeout_compared_with_plant_given_zero_torque():
    """After the timeout the plant evolves exactly like one commanded 0 N m from that state on."""
    a, b = make(), make()
    da, db = Driver(), Driver()
    for n in range(40):
        a.emit()
        b.emit()
        if n < 10:
            da.send(a, 6.0)
            db.send(b, 6.0)
        elif n >= 16:  # a: silence; b: explicit zero commands
            db.send(b, 0.0)
        if n < 16:
            b.advance()
            a.advance()
            if n == 15:
                b.x = a.x  # a timed out during ticks 10..15; start b from a's state
        else:
            a.advance()
            b.advance()
            assert a.x == b.x
    assert a.command_timeouts == 1
    assert a.x != make().x


def test_plant_heartbeat_period_and_counter():
    p = make()
    hb = p.heartbeat(0.0)
    assert len(hb) == 1
    fid, data = hb[0]
    assert fid == CODEC.frame_id("Heartbeat", CODEC.node_ids["PLANT"])
    f = frames.parse_heartbeat(CODEC, data)
    assert (f.state, f.fault_code, f.rejected_frames, f.counter) == ("RUNNING", "NONE", 0, 0)
    assert p.heartbeat(0.01) == []
    assert frames.parse_heartbeat(CODEC, p.heartbeat(0.02)[0][1]).counter == 1


# ------------------------------------------------------------------ rejected commands
def test_corrupt_command_rejected():
    p = make()
    drv = Driver()
    p.emit()
    drv.send(p, 1.0)
    fid, data = drv.frame(20.0, p.tick)
    bad = bytearray(data)
    bad[3] ^= 0x10
    p.on_frame(fid, bytes(bad), p.tick * DT)
    assert advance_checked(p, 1.0)
    hb = frames.parse_heartbeat(CODEC, p.heartbeat(0.0)[0][1])
    assert hb.rejected_frames == 1


def test_repeated_command_rejected():
    p = make()
    drv = Driver()
    p.emit()
    fid, data = drv.frame(1.0, 0)
    p.on_frame(fid, data, 0.0)
    p.advance()
    p.emit()
    p.on_frame(fid, data, DT)  # same alive counter: repeated
    assert p.last_command_seq == 0
    assert frames.parse_heartbeat(CODEC, p.heartbeat(DT)[0][1]).rejected_frames == 1


@pytest.mark.parametrize("offset", [-10, -3, +1, +5])
def test_stale_or_future_echo_seq_rejected(offset):
    p = make()
    drv = Driver()
    for _ in range(10):
        p.emit()
        drv.send(p, 1.0)
        p.advance()
    p.emit()
    drv.send(p, 1.0)
    drv.send(p, 20.0, echo=(p.tick + offset) % 65536)
    assert advance_checked(p, 1.0)
    assert p.stale_commands == 1
    assert frames.parse_heartbeat(CODEC, p.heartbeat(0.0)[0][1]).rejected_frames == 1


@pytest.mark.parametrize("offset", [0, -1])
def test_current_and_previous_echo_seq_accepted(offset):
    p = make()
    drv = Driver()
    for _ in range(5):
        p.emit()
        p.advance()
    drv.send(p, 2.5, echo=p.tick + offset)
    assert advance_checked(p, 2.5)
    assert p.stale_commands == 0


def test_echo_seq_two_ticks_old_is_stale():
    p = make()
    drv = Driver()
    for _ in range(5):
        p.emit()
        drv.send(p, 1.0)
        p.advance()
    drv.send(p, 20.0, echo=p.tick - 2)
    assert p.stale_commands == 1


# ------------------------------------------------------------------ transport delay
@pytest.mark.parametrize("d", [1, 2, 3])
def test_transport_delay_applies_exactly_d_ticks_later(d):
    taus = [3.0, -1.0, 4.5, 0.25, 2.0, -3.0, 1.0, 5.0, 0.0, 2.5, 1.5, -0.5]
    delayed, ref, undelayed = make(transport_delay_ticks=d), make(), make()
    dd, dr, du = Driver(), Driver(), Driver()
    for n, tau in enumerate(taus):
        for p in (delayed, ref, undelayed):
            p.emit()
        dd.send(delayed, tau)
        du.send(undelayed, tau)
        dr.send(ref, taus[n - d] if n >= d else 0.0)  # what the delayed plant should hold on tick n
        for p in (delayed, ref, undelayed):
            p.advance()
        assert delayed.x == ref.x, n
    assert delayed.x != undelayed.x


def test_transport_delay_recovery_after_timeout_does_not_apply_expired_torque():
    p = make(transport_delay_ticks=2)
    drv = Driver()
    p.emit()
    drv.send(p, 10.0)
    for _ in range(12):  # 10 N m applied on tick 2, then the 1 ms timeout expires
        p.advance()
    assert p.command_timeouts == 1
    p.emit()
    drv.send(p, 0.0)  # due on tick 14
    assert advance_checked(p, 0.0)  # tick 12: nothing valid is due yet: zero torque


def test_command_still_queued_when_the_timeout_fires_is_never_applied():
    """Delay (10 ticks) longer than the timeout (1 ms = 5 ticks): the 10 N m command is still in the
    delay queue when the watchdog fires (tick 6); fresh commands from tick 8 on must not release it
    on tick 10, when it would have been due."""
    p = make(transport_delay_ticks=10)
    drv = Driver()
    p.emit()
    drv.send(p, 10.0)  # due on tick 10
    for _ in range(8):
        assert advance_checked(p, 0.0)  # nothing due yet, then timed out: zero torque
    assert p.command_timeouts == 1
    for n in range(8, 18):  # fresh commands every tick, each due 10 ticks later (from tick 18 on)
        p.emit()
        drv.send(p, 0.5)
        assert advance_checked(p, 0.0), n  # zero torque, not the expired 10 N m (due on tick 10)
    p.emit()
    drv.send(p, 0.5)
    assert advance_checked(p, 0.5)  # tick 18: the first fresh command, delayed 10 ticks


# ------------------------------------------------------------------ configuration and wiring
_RIG = ["rig.J_kgm2=0.031", "rig.b_nms=1.3", "rig.k_nm_per_rad=280.0"]
_LINK = ["rig.link_mass_kg=3.5", "rig.link_length_m=0.25", "rig.link_inertia_kgm2=0.002",
         "rig.joint_damping_nms=0.07", "rig.joint_coulomb_nm=0.03", "rig.gravity_mps2=9.7"]


def test_config_from_a_locked_profile():
    prof = load_profile("step", [*_RIG, "controller.transport_delay_ticks=2", "timeouts.command_s=0.004",
                                 "truth_decimation=3", "rig.tau_limit_nm=31.0"])
    c = PlantConfig.from_profile(prof, driver_node_id=3)
    assert c.params == LockedParams(0.031, 1.3, 280.0) and c.tau_limit_nm == 31.0
    assert (c.transport_delay_ticks, c.driver_node_id, c.command_timeout_s, c.truth_decimation) == (2, 3, 0.004, 3)
    assert (c.dt_s, c.duration_s, c.substeps) == (prof.controller.dt_s, prof.duration_s, prof.rig.substeps)
    assert PlantConfig.from_profile(prof).driver_node_id == 1


def test_config_from_a_weighted_link_profile():
    c = PlantConfig.from_profile(load_profile("weighted_sine", [*_RIG, *_LINK]))
    assert c.params == WeightedLinkParams(J_kgm2=0.031, b_nms=1.3, k_nm_per_rad=280.0, link_mass_kg=3.5,
                                          link_length_m=0.25, link_inertia_kgm2=0.002, joint_damping_nms=0.07,
                                          joint_coulomb_nm=0.03, gravity_mps2=9.7)


def test_a_fresh_plant_has_counted_nothing():
    p = make()
    assert (p.commands_applied, p.late_cycles, p.command_timeouts, p.stale_commands, p.rejected_frames) == (0,) * 5
    assert p.last_command_seq is None and p.tau_m == 0.0 and p.tick == 0
    hb = frames.parse_heartbeat(CODEC, p.heartbeat(0.0)[0][1])
    assert (hb.state, hb.fault_code, hb.rejected_frames, hb.late_cycles) == ("RUNNING", "NONE", 0, 0)


def test_encoders_use_their_own_noise_and_seed():
    p = make(motor_noise_counts=3.0, joint_noise_counts=5.0, seed=4, initial_spring_torque_nm=0.0)
    motor, joint = Encoder(CPR, 3.0, seed=8), Encoder(CPR, 5.0, seed=9)
    for n in range(20):
        enc = frames.parse_encoder_feedback(CODEC, p.emit()[0][1])
        q, _qd = joint_state(p.x)
        assert (enc.seq, enc.motor_counts, enc.joint_counts) == (n, motor.counts(motor_angle(p.x), n),
                                                                 joint.counts(q, n))
        p.advance()


def test_plant_serves_only_its_driver_node_id():
    p = make(driver_node_id=2)
    out = p.emit()
    assert [fid for fid, _ in out] == [CODEC.frame_id("EncoderFeedback", 2), CODEC.frame_id("PlantTruth", 2)]
    p.on_frame(*frames.motor_command(CODEC, 3.0, 0, 0, node_id=1), 0.0)  # another axis' command
    assert p.commands_applied == 0
    p.on_frame(*frames.motor_command(CODEC, 3.0, 0, 0, node_id=2), 0.0)
    assert p.commands_applied == 1 and p.tau_m == 3.0 and p.last_command_seq == 0


def test_disturbance_acts_on_the_joint_and_is_reported_in_truth():
    push = load_profile("hold_push", ["disturbances[0].t_s=0.0"]).disturbances[:1]
    link = WeightedLinkParams()
    p, free = make(params=link, disturbance_specs=tuple(push)), make(params=link)
    dist = DisturbanceSet.from_specs(list(push), 0.1)
    for _ in range(10):
        p.emit()
        free.emit()
        p.advance()
        free.advance()
    out = p.emit()
    q, qd = joint_state(p.x)
    truth = frames.parse_plant_truth(CODEC, out[1][1])
    assert truth.tau_ext_nm == pytest.approx(dist.torque(p.t_s, q, qd), abs=1e-3) and truth.tau_ext_nm > 0.01
    assert frames.parse_plant_truth(CODEC, free.emit()[1][1]).tau_ext_nm == 0.0
    assert joint_state(p.x)[1] > joint_state(free.x)[1]  # pushed forward


@pytest.mark.parametrize("tau", [40.0, -40.0])
def test_truth_spring_torque_beyond_the_frame_range_is_clipped(tau):
    truth = frames.parse_plant_truth(CODEC, make(initial_spring_torque_nm=tau).emit()[1][1])
    assert truth.tau_s_true_nm == pytest.approx(math.copysign(32.767, tau), abs=1e-9)


def test_counters_count_every_event():
    p = make()
    drv = Driver()
    for _ in range(3):
        p.emit()
        drv.send(p, 1.0)
        p.advance()
    assert p.commands_applied == 3
    for _ in range(2):
        drv.send(p, 9.0, echo=p.tick - 3)  # stale
    assert p.stale_commands == 2 and p.rejected_frames == 2
    for _ in range(2):  # two separate command losses: two timeouts, each with its event
        for _ in range(8):
            p.advance()
        p.emit()
        drv.send(p, 0.0)
        p.advance()
    assert p.command_timeouts == 2
    events = [ev for ev in p.events if ev[1] == "command_timeout"]
    assert len(events) == 2 and events[0][2] == {"last_command_s": pytest.approx(2 * DT)}
    p.late_cycles = 7  # counted by the realtime loop, reported by the core
    assert frames.parse_heartbeat(CODEC, p.heartbeat(1.0)[0][1]).late_cycles == 7


def test_command_exactly_as_old_as_the_timeout_still_holds():
    p = make(command_timeout_s=5 * DT)
    drv = Driver()
    p.emit()
    drv.send(p, 2.0)  # at t = 0
    for _ in range(5):
        p.advance()
    assert p.t_s - 0.0 == p.cfg.command_timeout_s  # tick 5: age exactly the timeout
    assert advance_checked(p, 2.0) and p.command_timeouts == 0
    assert advance_checked(p, 0.0) and p.command_timeouts == 1  # tick 6: older than the timeout


def test_integrate_to_a_fraction_of_a_tick_uses_one_substep():
    p = make()
    drv = Driver()
    p.emit()
    drv.send(p, 3.0)
    x0, h = p.x, DT / 8
    p.integrate_to(h)
    assert p.x == rk4_step(locked_output, 0.0, x0, 3.0, PARAMS, h, 1) and p.t_s == h


def test_state_dependent_disturbance_and_its_clipping_in_truth():
    link = WeightedLinkParams()
    grab = load_profile("hold_push", ["disturbances[3].t_start_s=0.0"]).disturbances[3:4]
    p = make(params=link, disturbance_specs=tuple(grab), initial_spring_torque_nm=2.0)
    dist = DisturbanceSet.from_specs(list(grab), 0.1)
    for _ in range(10):
        p.emit()
        p.advance()
    q, qd = joint_state(p.x)
    assert q != 0.0 and qd != 0.0
    truth = frames.parse_plant_truth(CODEC, p.emit()[1][1])
    assert truth.tau_ext_nm == pytest.approx(dist.torque(p.t_s, q, qd), abs=1e-3)
    big = load_profile("hold_push", ["disturbances[0].t_s=0.0", "disturbances[0].peak_nm=-40.0"]).disturbances[:1]
    p = make(params=link, disturbance_specs=tuple(big), duration_s=0.2)
    for _ in range(500):  # to the middle of the 0.2 s half-sine push: -40 N m
        p.advance()
    assert frames.parse_plant_truth(CODEC, p.emit()[1][1]).tau_ext_nm == pytest.approx(-32.767, abs=1e-9)


def test_disabled_command_with_torque_is_counted_and_applied_as_zero():
    p = make()
    p.emit()
    p.on_frame(*frames.motor_command(CODEC, 1.5, 0, 0, enabled=False), 0.0)
    p.on_frame(*frames.motor_command(CODEC, -2.5, 0, 1, enabled=False), 0.0)
    assert p.invalid_commands == 2 and p.tau_m == 0.0 and p.commands_applied == 2
    assert [ev[1:] for ev in p.events] == [("invalid_command", {"tau_m_nm": 1.5, "enabled": False}),
                                           ("invalid_command", {"tau_m_nm": -2.5, "enabled": False})]
    p.on_frame(*frames.motor_command(CODEC, 0.0, 0, 2, enabled=False), 0.0)  # the rule: disabled = zero
    assert p.invalid_commands == 2 and p.tau_applied_max_nm == 0.0


@pytest.mark.parametrize("tau, applied", [(30.5, 30.0), (-31.0, -30.0), (30.0, 30.0), (-30.0, -30.0)])
def test_command_beyond_the_rig_limit_is_clamped_and_counted(tau, applied):
    p = make(tau_limit_nm=30.0)
    p.emit()
    p.on_frame(*frames.motor_command(CODEC, 1.0, 0, 0), 0.0)
    p.on_frame(*frames.motor_command(CODEC, tau, 0, 1), 0.0)
    over = abs(tau) > 30.0
    assert p.tau_m == applied and p.tau_applied_max_nm == 30.0
    assert p.torque_limit_violations == int(over)
    assert [ev[1:] for ev in p.events] == ([("torque_limit_violation", {"tau_m_nm": tau, "limit_nm": 30.0})]
                                          if over else [])
    p.on_frame(*frames.motor_command(CODEC, 32.0, 0, 2), 0.0)
    assert p.torque_limit_violations == int(over) + 1


def test_largest_applied_torque_is_kept():
    p = make()
    p.emit()
    for i, tau in enumerate((1.0, -3.5, 2.0, 3.5)):
        p.on_frame(*frames.motor_command(CODEC, tau, 0, i), 0.0)
    assert p.tau_applied_max_nm == 3.5


@pytest.mark.parametrize("tau, applied", [(0.8, 0.5), (-0.8, -0.5)])
def test_command_beyond_a_rig_limit_below_one_nm_is_clamped_to_the_limit_of_its_sign(tau, applied):
    p = make(tau_limit_nm=0.5)
    p.emit()
    p.on_frame(*frames.motor_command(CODEC, tau, 0, 0), 0.0)
    assert p.tau_m == applied and p.torque_limit_violations == 1


@pytest.mark.parametrize("rate", [50.0, -50.0])
def test_truth_joint_rate_beyond_the_frame_range_is_clipped(rate):
    p = make(params=WeightedLinkParams())
    p.x = (0.1, rate, 0.1, rate)  # the link swinging faster than the JointRate field can say
    truth = frames.parse_plant_truth(CODEC, p.emit()[1][1])
    assert truth.joint_rate_rad_s == pytest.approx(math.copysign(32.767, rate), abs=1e-9)
    assert truth.joint_angle_rad == pytest.approx(0.1, abs=1e-3)


def test_truth_torques_of_a_batch_clip_each_run_to_the_frame_range():
    tau_s = np.array([-40.0, 0.5, 40.0, -3.0])
    ts, ext = truth_torques(equilibrium_state(PARAMS, tau_s), PARAMS, np.array([1.0, -50.0, 50.0, 0.0]), 32.767)
    assert ts == pytest.approx([-32.767, 0.5, 32.767, -3.0], abs=1e-9)
    assert ext.tolist() == [1.0, -32.767, 32.767, 0.0]
