"""Drive kinds, watchdog, current servo and H-bridge electrical dynamics."""

import math
from pathlib import Path

import numpy as np
import pytest

from contract.vocabulary import FAULT_STOPPED, FAULT_WATCHDOG
from joint_agent.modes import ModeError, select_mode
from plant_sim.drive import Drive, DriveConfig, DriveError, watchdog_latches
from plant_sim.model import ActuatorParams, RobotModel
from plant_sim.simulator import PlantSimulator

URDF = Path(__file__).resolve().parents[1] / "configs" / "two_link.urdf"
ACT = ActuatorParams(gear_ratio=2.0, torque_constant=0.5, back_emf_constant=0.5,
                     resistance=2.0, inductance=0.01, rotor_inertia=0.001)


def test_capabilities_per_kind():
    t = Drive("j", DriveConfig("torque"), ACT).capabilities
    assert (t.kind, t.has_current_servo, t.torque_constant_known, t.torque_constant) == (
        "torque", True, True, 1.0)
    c = Drive("j", DriveConfig("current"), ACT).capabilities
    assert (c.has_current_servo, c.torque_constant_known, c.torque_constant) == (True, False, None)
    v = Drive("j", DriveConfig("voltage"), ACT).capabilities
    assert (v.has_current_servo, v.current_bandwidth_hz, v.command_unit) == (False, None, "V")
    v2 = Drive("j", DriveConfig("voltage", advertise_torque_constant=True), ACT).capabilities
    assert v2.torque_constant == 1.0


def test_auto_mode_and_refusals():
    caps = {k: Drive("j", DriveConfig(k), ACT).capabilities
            for k in ("torque", "current", "voltage")}
    assert [select_mode("auto", caps[k]) for k in caps] == ["torque", "current", "voltage"]
    assert select_mode("current", caps["torque"]) == "current"
    with pytest.raises(ModeError, match="current mode refused: its voltage drive"):
        select_mode("current", caps["voltage"])
    with pytest.raises(ModeError, match="torque mode refused"):
        select_mode("torque", caps["current"])


def test_accept_rejects_wrong_mode_and_non_finite():
    d = Drive("j", DriveConfig("current", max_command=5.0), ACT)
    assert not d.accept("voltage", 1.0, 0.0)
    assert not d.accept("current", math.nan, 0.0)
    assert d.rejected == 2 and d.current_reference() == 0.0
    assert d.accept("current", 9.0, 0.0) and d.current_reference() == 5.0 and d.saturated == 1
    assert d.command_cycle is None  # no cycle given (direct use of the drive)
    assert d.accept("current", 1.0, 0.0, cycle=7) and d.command_cycle == 7
    assert not d.accept("current", math.inf, 0.0, cycle=8) and d.command_cycle == 7  # held
    torque = Drive("j", DriveConfig("torque"), ACT)
    torque.accept("torque", 3.0, 0.0)
    assert torque.current_reference() == 3.0 / ACT.joint_torque_constant


def test_watchdog_latches_zero_output_until_cleared():
    d = Drive("j", DriveConfig("voltage", watchdog_s=0.01), ACT)
    d.accept("voltage", 12.0, 0.0)
    assert not d.check_watchdog(0.01)
    assert d.check_watchdog(0.0101)
    assert d.fault == FAULT_WATCHDOG and d.fault_time_s == 0.0101 and d.voltage() == 0.0
    d.accept("voltage", 12.0, 0.011)
    assert d.voltage() == 0.0  # latched: a new command does not re-arm
    d.clear_fault(0.02)
    d.accept("voltage", 12.0, 0.02)
    assert d.voltage() == 12.0


def test_watchdog_latches_is_check_watchdog_of_every_drive():
    """``watchdog_latches`` (what the plant calls every period) against ``check_watchdog``
    drive by drive: five drives, commanded at different times, one stopped (a stop is not a
    watchdog fault: it still latches one later), one cleared and re-commanded; same
    indices, fault bits, fault times and held commands at every time step."""
    def drives():
        ds = [Drive(f"j{k}", DriveConfig("torque", watchdog_s=0.01 * (k + 1)), ACT)
              for k in range(5)]
        for k, d in enumerate(ds):
            d.accept("torque", 1.0 + k, 0.002 * k)
        ds[3].latch(FAULT_STOPPED, 0.004)
        return ds

    batched, single = drives(), drives()
    seen = []
    for c in range(80):
        t = 0.001 * c
        if c == 40:
            for ds in (batched, single):
                ds[0].clear_fault(t)
                ds[0].accept("torque", 2.0, t)
        got = watchdog_latches(batched, t)
        assert got == [k for k, d in enumerate(single) if d.check_watchdog(t)], t
        seen += got
        assert [(d.fault, d.fault_time_s, d.command_mode, d.current_reference())
                for d in batched] == [(d.fault, d.fault_time_s, d.command_mode,
                                       d.current_reference()) for d in single]
    assert sorted(seen) == [0, 0, 1, 2, 3, 4]  # each latched once, drive 0 twice
    assert batched[3].fault == FAULT_STOPPED | FAULT_WATCHDOG


def test_bad_drive_config():
    with pytest.raises(DriveError, match="drive.kind"):
        DriveConfig("pwm")
    with pytest.raises(DriveError, match="watchdog_s"):
        DriveConfig(watchdog_s=0)


def _sim(kind, bandwidth=500.0):
    m = RobotModel.from_urdf(URDF, {"joint1": ACT, "joint2": ACT}, gravity=(0, 0, 0))
    drives = [Drive(j, DriveConfig(kind, current_bandwidth_hz=bandwidth), ACT)
              for j in m.joint_names]
    return m, drives, PlantSimulator(m, drives, 0.001, substeps=2)


def test_current_servo_is_first_order_at_its_bandwidth():
    _, drives, sim = _sim("current", bandwidth=100.0)
    for d in drives:
        d.accept("current", 1.0, 0.0)
    sim.advance()
    expected = 1.0 - math.exp(-2 * math.pi * 100.0 * 0.001)
    assert sim.current == pytest.approx([expected, expected], rel=1e-12)


def test_h_bridge_current_follows_the_armature_equation():
    m, drives, sim = _sim("voltage")
    for _ in range(100):
        for d in drives:
            d.accept("voltage", 4.0, sim.t)
        i0, v0 = sim.current.copy(), sim.qdot.copy()
        sim.advance()
    # L i' + R i + B q' = u over the last period (midpoint rule)
    residual = (m.L * (sim.current - i0) / 0.001 + m.R * 0.5 * (sim.current + i0)
                + m.B * 0.5 * (sim.qdot + v0) - 4.0)
    assert np.max(np.abs(residual)) < 0.01 * 4.0
    assert np.all(sim.current > 0)


def _noise(joint: str, seed: int = 0, n: int = 64) -> list[float]:
    d = Drive(joint, DriveConfig("torque", current_noise_a=0.1, noise_seed=seed), ACT)
    return [d.sense_current(0.0) for _ in range(n)]


def test_each_joints_noise_is_its_own_and_reproducible():
    """The drive's generator is seeded with the seed and the joint's name: two joints of one
    config draw different noise, and each draws the same noise in every run."""
    a, b = _noise("joint1"), _noise("joint2")
    assert a == _noise("joint1") and b == _noise("joint2")
    assert all(x != y for x, y in zip(a, b))
    assert _noise("joint1", seed=1) != a  # and the seed counts too
