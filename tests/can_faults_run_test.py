"""Second senders on the CAN command path, with real processes: ``apac run --transport can``
on the ``zenoh_can`` bus (loopback, multicast scouting off) and a python-can bus of the test's
own on the run's channel, that sees every frame and forges or replays some.

CAN has no sender authentication (docs/DESIGN.md section 4, "What CAN can and cannot
protect"): the plant and the agents check what the frames let them check, and a run with a
forged frame applied never reports ``ok``. Each test names the forgery; every process has a
deadline and is killed by its PID at the end (``tests/conftest.py``).
"""

from __future__ import annotations

import json
import os
import re
import struct
import time
from collections.abc import Callable, Iterable

import can
import pytest

from apac.config import load_config
from apac.runtime.inproc import run_inproc
from apac.telemetry import read_mcap_cycles
from bus.can.apac import codec as cc
from bus.can.apac.port import encode_agent_ready
from bus.can.interfaces.zenoh_can import ENV_ENDPOINT
from bus.can.odrive import codec as od
from bus.can.vendor_run import RUN_FRAME_ID, RUN_TICK, decode_run_frame
from bus.zenoh.session import endpoint, free_tcp_port

from .conftest import CONFIGS

F32 = struct.Struct("<f")
FORGED = F32.unpack(F32.pack(0.123456))[0]  # a forged torque the agents never command

React = Callable[[can.Message], Iterable[can.Message]]


def std(arb: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False)


def run_with_rogue(run_apac, tmp_path, config, react: React, *args: str, timeout=150):
    """``apac run`` over CAN with a rogue bus on its channel: every frame the rogue sees goes
    to ``react``, which returns the frames to send. The exit code, stderr, metrics, folder."""
    ep = endpoint(free_tcp_port())
    out = tmp_path / "c"
    rogue = can.Bus(interface="zenoh_can", channel="apac", endpoint=ep)
    try:
        p = run_apac("run", config, "--transport", "can", "--can-allow-overload", *args,
                     "--out", out, "--no-plots", "--no-progress", out_dir=out,
                     env=dict(os.environ, **{ENV_ENDPOINT: ep}))
        deadline = time.monotonic() + timeout
        while p.poll() is None and time.monotonic() < deadline:
            msg = rogue.recv(0.2)
            if msg is not None:
                for forged in react(msg):
                    rogue.send(forged)
        _, stderr = p.communicate(timeout=60)
    finally:
        rogue.shutdown()
    return p.returncode, stderr, json.loads((out / "metrics.json").read_text()), out


def sync_cycle(msg: can.Message) -> int | None:
    """The cycle of an apac SYNC, else None."""
    if msg.is_extended_id or msg.arbitration_id != 0:
        return None
    return cc.decode_frame(msg.arbitration_id, msg.data).cycle


def tick_cycle(msg: can.Message) -> int | None:
    """The cycle of a vendor run tick, else None."""
    if not (msg.is_extended_id and msg.arbitration_id == RUN_FRAME_ID):
        return None
    cycle, kind = decode_run_frame(bytes(msg.data))
    return cycle if kind == RUN_TICK else None


@pytest.mark.timeout(200)
def test_a_forged_command_that_comes_first_never_leaves_the_run_ok(run_apac, tmp_path):
    """For each SYNC of cycles 200-399 the rogue sends a Set_Input_Torque for node 2 at once,
    ahead of joint2's agent (which waits for its state frames). Where the forged command came
    first and closed the lockstep cycle, the agent's own command answers a closed cycle: it is
    node 2's second command for that cycle, a ``bus_conflict`` (once counted as a late
    ``stale_cycle``, and the run ``ok``). Every cycle whose applied command is the forged one
    is named; the run is ``faulted``, exit 1."""
    sent: list[int] = []

    def react(msg):
        c = sync_cycle(msg)
        if c is not None and 200 <= c < 400:
            sent.append(c)
            yield std(*cc.encode_command(2, "torque", FORGED, c))

    code, stderr, m, out = run_with_rogue(run_apac, tmp_path, CONFIGS / "two_link.toml", react,
                                          "--duration", "0.25")
    assert code == 1, stderr
    assert len(sent) == 200 and m["outcome"] == "faulted" and m["cycles"] == 1000
    telemetry = read_mcap_cycles(out / "telemetry.mcap")
    applied = {c for c in range(1000) if telemetry[c]["command"][1] == FORGED}
    named = {int(x) for c in m["can"]["bus_conflicts"]
             for x in re.findall(r"node 2 for cycle (\d+)", c["what"])}
    assert applied, "no forged command came first (the race this test is about)"
    assert applied <= named, sorted(applied - named)[:10]
    assert any(r.startswith("joint2: bus_conflict at cycle") for r in m["reasons"])


@pytest.mark.timeout(200)
def test_a_forged_sync_far_ahead_and_a_forged_mode_change_do_not_stop_the_run(run_apac,
                                                                              tmp_path):
    """At SYNC 200 the rogue sends SYNC 700, at SYNC 300 an Agent_Ready of node 2 in voltage
    mode. Both agents drop the SYNC as beyond their allowance (``cycle_jump``, once a 20 s
    stall and ``aborted``); the plant refuses the mode change after the start
    (``mode_change``, once every later command of joint2 dropped as ``wrong_mode``). Every
    cycle runs; the foreign SYNC is a ``bus_conflict``: ``faulted``."""
    def react(msg):
        c = sync_cycle(msg)
        if c == 200:
            yield std(*cc.encode_sync(700))
        elif c == 300:
            yield std(*encode_agent_ready(2, "voltage", 4242))

    code, stderr, m, out = run_with_rogue(run_apac, tmp_path, CONFIGS / "two_link.toml", react,
                                          "--duration", "0.25")
    assert code == 1, stderr
    assert m["cycles"] == 1000 and m["outcome"] == "faulted"
    d = m["can"]["dropped"]
    assert d["mode_change"] == 1 and d["wrong_kind"] == 1 and "wrong_mode" not in d
    assert m["modes"] == ["torque", "torque"]
    for joint in ("joint1", "joint2"):
        record = json.loads((out / f"agent-{joint}.json").read_text())
        assert record["port_dropped"].get("cycle_jump") == 1, record
        assert record["commands"] == 1000
    assert any("SyncFrame of node 0 that this plant did not send" in r for r in m["reasons"])


@pytest.mark.timeout(200)
@pytest.mark.parametrize("frame, what", [
    (od.encode_estop(2), "Estop"),
    (od.encode_set_axis_state(2, od.IDLE), "Set_Axis_State(IDLE)"),
    (od.encode_set_controller_mode(2, od.POSITION_CONTROL),
     "Set_Controller_Mode(POSITION_CONTROL, PASSTHROUGH)"),
])
def test_an_odrive_state_change_during_the_run_ends_it_faulted(run_apac, tmp_path, frame,
                                                               what):
    """A foreign Estop, IDLE or position mode for joint2's axis (node 2) at tick 100: the
    axis applies it, as an ODrive does (the frame names no sender); the plant counts it and
    ends the run ``faulted`` naming it (once applied in silence: joint2 limp, no fault, no
    counter)."""
    def react(msg):
        if tick_cycle(msg) == 100:
            yield std(*frame)

    code, stderr, m, _ = run_with_rogue(run_apac, tmp_path, CONFIGS / "two_link_odrive.toml",
                                        react, "--duration", "0.5")
    assert code == 1, stderr
    assert m["outcome"] == "faulted" and not m["completed"]
    assert 100 <= m["cycles"] < 110
    assert m["can"]["dropped"]["drive_state_change"] == 1
    (fault,) = [f for f in m["faults"] if f["kind"] == "drive_state"]
    assert fault["joint"] == "joint2" and fault["what"] == f"{what} (node 2) during the run"
    assert m["reasons"][0].startswith("joint2: drive state changed at cycle 10")
    assert "plant exited" not in stderr and "Traceback" not in stderr


@pytest.mark.timeout(200)
def test_a_replayed_odrive_command_ends_truthfully_with_the_counters(run_apac, tmp_path):
    """ODrive frames carry no cycle: a Set_Input_Torque of node 2 replayed once, at once after
    tick 100 (ahead of the agent's own), is taken as cycle 100's command, and joint2's own
    commands then come one tick late for the rest of the run (one per tick: nothing the
    frames let the plant tell from an agent that answers). The law diverges; the state no
    longer fits float32 and the run is ``diverged`` with the plant's counters (once a crash
    of the plant, ``aborted``, nothing counted). Where the replay came second in its tick, it
    is a second command in one tick, a ``bus_conflict``: ``faulted``."""
    last = {}

    def react(msg):
        if not msg.is_extended_id and msg.arbitration_id == od.arbitration_id(
                2, od.SET_INPUT_TORQUE):
            last["frame"] = bytes(msg.data)
        if tick_cycle(msg) == 100 and "frame" in last:
            yield std(od.arbitration_id(2, od.SET_INPUT_TORQUE), last["frame"])

    code, stderr, m, _ = run_with_rogue(run_apac, tmp_path, CONFIGS / "two_link_odrive.toml",
                                        react, "--duration", "1")
    assert code == 1, stderr
    assert m["outcome"] in ("diverged", "faulted"), m["reasons"]
    assert "plant exited" not in stderr and "Traceback" not in stderr
    assert m["can"]["protocol"] == "odrive" and m["can"]["received"] > 0
    if m["outcome"] == "diverged":
        assert "diverged" in m["reasons"][0]
    else:
        assert m["can"]["dropped"]["bus_conflict"] >= 1


@pytest.mark.timeout(120)
def test_a_diverging_can_run_is_diverged_as_in_process(run_apac, tmp_path):
    """At Tc = 10 ms the two-link's gains diverge: in process and over Zenoh at cycle 5. Over
    CAN the agents' commands beyond float32 go out as its extreme (the drives saturate them,
    as in process) and the run is ``diverged`` with the same first reason and the plant's
    counters (once ``aborted`` after a 20 s wait for commands that were never sent)."""
    out = tmp_path / "d"
    p = run_apac("run", CONFIGS / "two_link.toml", "--transport", "can", "--control-period",
                 "0.01", "--out", out, "--no-plots", "--no-progress", out_dir=out)
    _, stderr = p.communicate(timeout=100)
    assert p.returncode == 1, stderr
    m = json.loads((out / "metrics.json").read_text())
    cfg = load_config(CONFIGS / "two_link.toml", control_period_s=0.01)
    ref = run_inproc(cfg, "apac", None, progress=False, warn=lambda line: None).metrics
    assert m["outcome"] == ref["outcome"] == "diverged"
    assert m["reasons"][0] == ref["reasons"][0]
    assert m["can"]["cycles"] == 5 and m["can"]["dropped"] == {}
    assert "plant exited" not in stderr
