"""A user's own controller for one joint of an APAC-bus run, written with moteus.Controller.

    APAC_CAN_ZENOH_ENDPOINT=tcp/127.0.0.1:7460 apac run configs/two_link_moteus.toml \
        --transport can --external joint2 --duration 3
    APAC_CAN_ZENOH_ENDPOINT=tcp/127.0.0.1:7460 python docs/examples/moteus_external.py [SECONDS]

It holds joint 2 of the two-link arm (moteus id 2, a torque drive: position mode with
``kp_scale = kd_scale = 0`` and a feedforward torque) at its starting angle with a PD law in
torque for SECONDS (default 2), or until the run ends, then stops the servo. The first reply
to a command comes with the run's first state (when every joint is ready), so the first
command waits up to the run's start window; after that, no reply for 1 s means the run has
ended (a moteus client does not read APAC's run frame). On a robot, the same script with
``moteus.PythonCan(interface="socketcan", channel="can0")`` drives a real moteus.
"""

import asyncio
import math
import sys

import moteus

SERVO_ID = 2
KP, KD = 100.0, 2.0  # N m/rev, N m/(rev/s): 16 N m/rad, 0.3 N m s/rad
START_TIMEOUT_S = 60.0  # the run's transport.start_timeout_s
REPLY_TIMEOUT_S = 1.0


async def main(duration_s: float) -> int:
    transport = moteus.PythonCan(interface="zenoh_can", channel="apac", fd=True)
    servo = moteus.Controller(id=SERVO_ID, transport=transport)
    state = await asyncio.wait_for(servo.set_stop(query=True), START_TIMEOUT_S)
    while state is None or state.values[moteus.Register.MODE] != 0:
        state = await servo.query()
    target = state.values[moteus.Register.POSITION]
    loop = asyncio.get_running_loop()
    t0, n, worst, ended = loop.time(), 0, 0.0, False
    while loop.time() - t0 < duration_s:
        v = state.values
        err = target - v[moteus.Register.POSITION]
        worst = max(worst, abs(err))
        tau = KP * err - KD * v[moteus.Register.VELOCITY]
        try:
            state = await asyncio.wait_for(servo.set_position(
                position=math.nan, velocity=0.0, kp_scale=0.0, kd_scale=0.0,
                feedforward_torque=tau, query=True),
                START_TIMEOUT_S if n == 0 else REPLY_TIMEOUT_S)
        except TimeoutError:
            ended = True  # no reply: the run is over
            break
        if n == 0:
            t0 = loop.time()  # the run has started: count the duration from here
        n += 1
    if not ended:
        await servo.set_stop()
    transport.close()
    print(f"moteus_external: {n} commands in {loop.time() - t0:.2f} s, "
          f"{'run ended' if ended else 'stopped'}, largest error {360 * worst:.3f} deg",
          flush=True)
    return 0 if n > 0 else 1


if __name__ == "__main__":
    sys.exit(asyncio.run(main(float(sys.argv[1]) if len(sys.argv) > 1 else 2.0)))
