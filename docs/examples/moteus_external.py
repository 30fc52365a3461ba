"""A user's own controller for one joint of an APAC-bus run, written with moteus.Controller.

    APAC_CAN_ZENOH_ENDPOINT=tcp/127.0.0.1:7460 apac run configs/two_link_moteus.toml \
        --transport can --external joint2 --duration 3
    APAC_CAN_ZENOH_ENDPOINT=tcp/127.0.0.1:7460 python docs/examples/moteus_external.py

It holds joint 2 of the two-link arm (moteus id 2, d/q current mode) at its starting angle
with a PD law in current for 2 s, then stops the servo. On a robot, the same script with
``moteus.PythonCan(interface="socketcan", channel="can0")`` drives a real moteus.
"""

import asyncio
import sys

import moteus

SERVO_ID = 2
KP, KD = 100.0, 2.0  # A/rev, A/(rev/s): 16 N m/rad, 0.3 N m s/rad with h = 1 N m/A
DURATION_S = 2.0


async def main() -> int:
    transport = moteus.PythonCan(interface="zenoh_can", channel="apac", fd=True)
    qr = moteus.QueryResolution()
    qr.q_current = moteus.F32
    servo = moteus.Controller(id=SERVO_ID, transport=transport, query_resolution=qr)
    state = await asyncio.wait_for(servo.set_stop(query=True), 30)  # also the drive's "ready"
    while state is None or state.values[moteus.Register.MODE] != 0:
        state = await servo.query()
    target = state.values[moteus.Register.POSITION]
    loop = asyncio.get_running_loop()
    t0, n, worst = loop.time(), 0, 0.0
    while loop.time() - t0 < DURATION_S:
        v = state.values
        err = target - v[moteus.Register.POSITION]
        worst = max(worst, abs(err))
        i_q = KP * err - KD * v[moteus.Register.VELOCITY]
        state = await asyncio.wait_for(servo.set_current(q_A=i_q, d_A=0.0, query=True), 1.0)
        n += 1
    await servo.set_stop()
    transport.close()
    print(f"moteus_external: {n} commands in {DURATION_S:g} s, mode "
          f"{int(state.values[moteus.Register.MODE])}, largest error {360 * worst:.3f} deg")
    return 0 if state.values[moteus.Register.MODE] == 9 else 1


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
