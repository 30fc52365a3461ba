"""Distributed ``--live``: what a gain change set from Foxglove's parameter panel does.

Starts ``apac run CONFIG --transport zenoh --live PORT`` (the plant serves, the agents apply),
connects the stdlib WebSocket client of ``benchmarks/ws_client.py``, sets ``joint1/K`` to
``2 K``, ``K`` and ``3 K`` at about 0.5 s of wall time apart, and, for each change, prints:

- the cycle it was applied at (the plant's tag, the agent's own "from cycle" line),
- the plant's delay from the request to the close of that cycle (``param_apply_delay_s``: the
  commands computed with the new gain are in),
- the client's delay from its ``setParameters`` to the ``parameterValues`` the server sends
  back once the change is applied.

Then it replays the run's log (``--params-from``) over Zenoh and in process and prints the rms
of each beside the live run's (equal to the last bit, or it says so).

    python benchmarks/live_params.py [--config configs/two_link.toml] [--duration 4]
        [--clock realtime]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from apac.config import load_config  # noqa: E402
from benchmarks.ws_client import connect, text_message, until  # noqa: E402
from bus.zenoh.session import free_tcp_port  # noqa: E402


def apac(*args: object) -> list[str]:
    return [sys.executable, "-m", "apac.cli", *map(str, args)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "two_link.toml"))
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                    help="realtime: no replay (a real-time run is not reproducible)")
    args = ap.parse_args()
    cfg = load_config(args.config, duration_s=args.duration)
    K0 = cfg.joints[0].apac.K
    tmp = Path(tempfile.mkdtemp(prefix="apac-live-"))
    port = free_tcp_port()
    out = tmp / "live"
    proc = subprocess.Popen(apac("run", args.config, "--transport", "zenoh", "--duration",
                                 args.duration, "--live", port, "--out", out, "--no-plots",
                                 "--no-progress", "--clock", args.clock),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    client_delays = []
    try:
        ws = connect(port, proc, 60.0)
        until(ws, lambda o, p: text_message(o, p, "serverInfo"), "serverInfo")
        ws.send_json({"op": "subscribeParameterUpdates", "parameterNames": ["joint1/K"]})
        for value in (2.0 * K0, K0, 3.0 * K0):
            time.sleep(0.5)
            t0 = time.monotonic()
            ws.send_json({"op": "setParameters", "id": "s", "parameters": [
                {"name": "joint1/K", "value": value, "type": "float64"}]})
            until(ws, lambda o, p, v=value: (m := text_message(o, p, "parameterValues")) and any(
                x["name"] == "joint1/K" and x["value"] == v for x in m["parameters"]),
                "the change published back", timeout=30.0)
            client_delays.append(time.monotonic() - t0)
        ws.close()
        _, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if proc.returncode != 0:
        sys.exit(f"the live run failed ({proc.returncode}):\n{err}")
    m = json.loads((out / "metrics.json").read_text())
    applied = [int(x) for x in re.findall(r"apac agent joint1: K = \S+ from cycle (\d+)", err)]
    print(f"{cfg.robot} over zenoh/{args.clock}, --live, {m['cycles']} cycles of "
          f"{1e3 * cfg.control_period_s:g} ms, lead {m['param_lead_cycles']} cycles")
    for ch, d, a, cd in zip(m["param_changes"], m["param_apply_delay_s"], applied,
                            client_delays, strict=True):
        print(f"  {ch['joint']}/{ch['name']} = {ch['value']:g}: tagged cycle {ch['cycle']}, "
              f"agent applied at cycle {a}; request -> cycle closed {1e3 * d['delay_s']:.1f} "
              f"ms (plant), setParameters -> parameterValues {1e3 * cd:.1f} ms (client)")
    print(f"  live rms error [rad]: {m['rms_error_rad']}")
    for transport in ("zenoh", "inproc") if args.clock == "lockstep" else ():
        replay = tmp / f"replay-{transport}"
        subprocess.run(apac("run", args.config, "--transport", transport, "--duration",
                            args.duration, "--params-from", out / "metrics.json", "--out",
                            replay, "--no-plots", "--no-progress"),
                       check=True, timeout=600, cwd=ROOT, stdout=subprocess.DEVNULL)
        r = json.loads((replay / "metrics.json").read_text())
        same = r["rms_error_rad"] == m["rms_error_rad"]
        print(f"  replay over {transport}: rms error [rad] {r['rms_error_rad']} "
              f"({'equal to the last bit' if same else 'DIFFERENT'})")


if __name__ == "__main__":
    main()
