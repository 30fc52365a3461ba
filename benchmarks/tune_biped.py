"""Per-joint gain tuning of the six-link biped, as the paper describes (Section 4.1, after its
ref. [42]): raise each gain from its starting value towards the limit at which the instability
occurs, then scale it down.

Procedure (deterministic: the same command gives the same result)::

    for gain in --gains (default: rho, Q_Delta, Q_D=Q_C, K, Lambda, Q_u):
        for joint in the robot's joints (stance ankle first):
            v_i = v_0 * step**i, i = 1 .. max_steps  (rho: v_0 / step**i; 1/rho is the gain)
            run each v_i (APAC, 4 s, torque AND voltage mode) until the first "unstable" one:
                the run diverged (metrics["stable"] false), or the loader's sampled-data check
                warns, or any joint's rms error grows above 2x the current configuration's, or
                any command grows above 10x the current configuration's, or a command chatters
                at the sampling rate (chatter_index > 0.01 and > 2x the start's: a limit
                cycle, which the rms error alone does not show); for K and Lambda also
                when PD with the same gains comes within --min-ratio (8x) of APAC on some
                joint (the issue's target is 5x; PD uses K and Lambda only)
            that v_i is the limit; back off: keep the best-scoring value among v_0 and the
            values at least `--backoff` times below the limit (no limit found within
            max_steps: the best of all tried values); never go below v_0
    score = mean over joints and both modes of log10(rms error over the second half)

Run from the repository root::

    python benchmarks/tune_biped.py                       # tune from configs/biped6.toml
    python benchmarks/tune_biped.py --gains rho --joints stance_ankle   # a part of it
    python benchmarks/tune_biped.py --check configs/biped6_tuned.toml   # evaluate a config

It prints one line per trial, then the tuned gains as TOML tables to paste into a config, and a
table of APAC and PD rms errors per joint in torque and voltage mode. Runs are sequential (one
simulation at a time); the full tuning takes about 17 minutes on one core (600 simulations) and
reproduces configs/biped6_tuned.toml.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from apac.build import build_model, sampled_data_warnings  # noqa: E402
from apac.config import load_config  # noqa: E402
from apac.runtime.inproc import run_inproc  # noqa: E402

TUNED_DRIVES = ("torque", "voltage")
DEFAULT_GAINS = ("rho", "Q_Delta", "Q_D=Q_C", "K", "Lambda", "Q_u")
PD_GAINS = ("K", "Lambda")


def with_gains(cfg, gains: dict):
    """``cfg`` with joint gains replaced: ``gains[joint][name] = value``; PD keeps using the
    joint's K, Lambda and K_v ("PD with the same gains")."""
    joints = []
    for j in cfg.joints:
        g = gains.get(j.name, {})
        apac = replace(j.apac, **g)
        pd = replace(j.pd, K=apac.K, Lambda=apac.Lambda, K_v=apac.K_v)
        joints.append(replace(j, apac=apac, pd=pd))
    return replace(cfg, joints=tuple(joints))


class Evaluator:
    """Runs a gain set in both modes (cached) and scores it."""

    def __init__(self, config: Path, duration: float | None):
        self.cfgs = {m: load_config(config, drive_kind=m, duration_s=duration)
                     for m in TUNED_DRIVES}
        self.model = build_model(self.cfgs["torque"])
        self.names = self.cfgs["torque"].joint_names
        self.cache = {}
        self.runs = 0
        self.wall = 0.0

    def run(self, gains: dict, controller: str, mode: str) -> dict:
        key = (controller, mode, tuple(sorted((j, tuple(sorted(g.items())))
                                              for j, g in gains.items())))
        if key in self.cache:
            return self.cache[key]
        cfg = with_gains(self.cfgs[mode], gains)
        warnings = sampled_data_warnings(cfg, self.model, [mode] * len(cfg.joints))
        t0 = time.perf_counter()
        outcome = run_inproc(cfg, controller, None, progress=False, warn=lambda line: None)
        m = outcome.metrics
        self.wall += time.perf_counter() - t0
        self.runs += 1
        out = {"rms": np.array(m["rms_error_deg"]), "max_cmd": np.array(m["max_abs_command"]),
               "stable": bool(m["stable"]) and bool(np.all(np.isfinite(m["rms_error_deg"]))),
               "warnings": warnings, "chatter": chatter_index(outcome.recorder)}
        self.cache[key] = out
        return out

    def apac(self, gains: dict) -> dict:
        return {mode: self.run(gains, "apac", mode) for mode in TUNED_DRIVES}

    def pd(self, gains: dict) -> dict:
        return {mode: self.run(gains, "pd", mode) for mode in TUNED_DRIVES}


def chatter_index(recorder) -> np.ndarray:
    """Per joint: the command's sampling-rate oscillation relative to its size, over the second
    half: ``median |u[n] - 2 u[n-1] + u[n-2]| / 4 / rms(u)``. A smooth command gives ~1e-6, a
    limit cycle at the sampling rate ~0.05-0.5; the median ignores isolated spikes."""
    u = recorder.command[: recorder.count]
    h = u[len(u) // 2:]
    if len(h) < 3:
        return np.zeros(u.shape[1])
    d2 = np.median(np.abs(np.diff(h, 2, axis=0)), axis=0) / 4.0
    size = np.sqrt(np.mean(h ** 2, axis=0))
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(size > 0, d2 / size, 0.0)
    return np.nan_to_num(out, nan=1e9, posinf=1e9)


def score(res: dict) -> float:
    """Mean log10 rms error [deg] over joints and modes (lower is better)."""
    return float(np.mean([np.log10(np.maximum(r["rms"], 1e-12)) for r in res.values()]))


CHATTER_LIMIT = 0.01


def verdict(res: dict, ref: dict, pd: dict | None, min_ratio: float,
            start: dict | None = None) -> str | None:
    """Why a trial counts as unstable (None: it does not)."""
    for mode, r in res.items():
        if not r["stable"]:
            return f"{mode}: diverged"
        if r["warnings"]:
            return f"{mode}: sampled-data warning"
        if np.any(r["rms"] > 2.0 * ref[mode]["rms"]):
            return f"{mode}: rms error > 2x"
        if np.any(r["max_cmd"] > 10.0 * ref[mode]["max_cmd"]):
            return f"{mode}: command > 10x"
        limit = np.maximum(CHATTER_LIMIT, 2.0 * (start or ref)[mode]["chatter"])
        if np.any(r["chatter"] > limit):
            k = int(np.argmax(r["chatter"] / limit))
            return f"{mode}: command chatters (joint {k}: {r['chatter'][k]:.2f})"
        if pd is not None:
            ratio = pd[mode]["rms"] / r["rms"]
            if np.any(ratio < min_ratio):
                return f"{mode}: PD within {min_ratio:g}x (min {ratio.min():.1f}x)"
    return None


def fmt(a) -> str:
    return "[" + " ".join(f"{x:.4f}" for x in a) + "]"


def tune(ev: Evaluator, gain_names, joint_names, step: float, backoff: float,
         max_steps: int, min_ratio: float) -> dict:
    base_cfg = ev.cfgs["torque"]
    gains = {j.name: {} for j in base_cfg.joints}
    current = {j.name: {"rho": j.apac.rho, "Q_Delta": j.apac.Q_Delta, "Q_D": j.apac.Q_D,
                        "Q_C": j.apac.Q_C, "K": j.apac.K, "Lambda": j.apac.Lambda,
                        "Q_u": j.apac.Q_u, "K_v": j.apac.K_v}
               for j in base_cfg.joints}
    ref = ev.apac(gains)
    start = ref
    print(f"start: score {score(ref):+.3f}  torque {fmt(ref['torque']['rms'])}  "
          f"voltage {fmt(ref['voltage']['rms'])} deg", flush=True)
    for gname in gain_names:
        names = gname.split("=")
        lower_is_higher_gain = names[0] == "rho"
        for jn in joint_names:
            v0 = current[jn][names[0]]
            tried, limit = _raise_until_unstable(ev, gains, jn, gname, v0, ref, start, step,
                                                 max_steps, min_ratio)
            allowed, note = _backed_off(tried, limit, v0, backoff, lower_is_higher_gain)
            best = min(allowed, key=lambda t: t[2])
            gains[jn].update({n: best[0] for n in names})
            for n in names:
                current[jn][n] = best[0]
            ref = best[1]
            print(f"-> {jn} {gname} = {best[0]:.4g} ({note}); score {best[2]:+.3f}", flush=True)
    return gains


def _raise_until_unstable(ev: Evaluator, gains: dict, jn: str, gname: str, v0: float,
                          ref: dict, start: dict, step: float, max_steps: int,
                          min_ratio: float) -> tuple[list, float | None]:
    """Raise gain ``gname`` (``A=B``: both) of joint ``jn`` from ``v0`` by ``step`` per trial
    (rho: divided) until the first unstable trial (:func:`verdict`), printing each: the
    stable values tried as (value, result, score), ``v0`` first, and the unstable value
    (None: none within ``max_steps``)."""
    names = gname.split("=")
    lower_is_higher_gain = names[0] == "rho"
    tried = [(v0, ref, score(ref))]
    for i in range(1, max_steps + 1):
        v = v0 / step ** i if lower_is_higher_gain else v0 * step ** i
        trial = {k: dict(g) for k, g in gains.items()}
        trial[jn].update({n: v for n in names})
        res = ev.apac(trial)
        pd = ev.pd(trial) if names[0] in PD_GAINS else None
        why = verdict(res, ref, pd, min_ratio, start)
        sc = score(res)
        print(f"  {jn:13s} {gname:8s} = {v:<11.4g} score {sc:+.3f}  torque "
              f"{fmt(res['torque']['rms'])}  voltage {fmt(res['voltage']['rms'])}"
              + (f"  UNSTABLE ({why})" if why else ""), flush=True)
        if why:
            return tried, v
        tried.append((v, res, sc))
    return tried, None


def _backed_off(tried: list, limit: float | None, v0: float, backoff: float,
                lower_is_higher_gain: bool) -> tuple[list, str]:
    """The tried values allowed after the back-off (``v0`` and those at least ``backoff``
    times below the limit; all without a limit), and a note saying which."""
    if limit is None:
        return tried, f"no limit up to {tried[-1][0]:.4g}"
    if lower_is_higher_gain:
        allowed = [t for t in tried if t[0] == v0 or t[0] >= limit * backoff]
    else:
        allowed = [t for t in tried if t[0] == v0 or t[0] <= limit / backoff]
    return allowed, f"limit {limit:.4g}, back off {backoff:g}x"


def report(ev: Evaluator, gains: dict, title: str) -> None:
    res, pd = ev.apac(gains), ev.pd(gains)
    print(f"\n{title}: rms error over the second half [deg]")
    print(f"{'joint':14s}" + "".join(f"{'APAC ' + m:>14s}{'PD ' + m:>12s}{'PD/APAC':>9s}"
                                     for m in TUNED_DRIVES))
    for k, jn in enumerate(ev.names):
        row = f"{jn:14s}"
        for m in TUNED_DRIVES:
            a, p = res[m]["rms"][k], pd[m]["rms"][k]
            row += f"{a:14.4f}{p:12.4f}{p / a:8.1f}x"
        print(row)
    for m in TUNED_DRIVES:
        worst = res[m]["rms"].max()
        ratio = (pd[m]["rms"] / res[m]["rms"]).min()
        print(f"{m}: APAC worst {worst:.4f} deg, PD/APAC min {ratio:.1f}x, stable "
              f"{res[m]['stable']}, max |command| {fmt(res[m]['max_cmd'])}, chatter "
              f"{fmt(res[m]['chatter'])}, warnings {len(res[m]['warnings'])}")


def toml_tables(gains: dict, names) -> str:
    out = []
    for jn in names:
        g = gains.get(jn)
        if not g:
            continue
        out.append(f"[joints.{jn}.controller]")
        for k in ("Lambda", "K", "Q_D", "Q_C", "Q_Delta", "rho", "K_v", "Q_u"):
            if k in g:
                out.append(f"{k} = {g[k]:.6g}")
        out.append("")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "biped6.toml"))
    ap.add_argument("--check", metavar="CONFIG", default=None,
                    help="only evaluate CONFIG (APAC and PD, torque and voltage mode)")
    ap.add_argument("--gains", default=",".join(DEFAULT_GAINS),
                    help="comma-separated, in order; A=B tunes A and B together")
    ap.add_argument("--joints", default=None, help="comma-separated (default: all)")
    ap.add_argument("--step", type=float, default=2.0, help="factor between trials")
    ap.add_argument("--backoff", type=float, default=4.0, help="margin below the limit")
    ap.add_argument("--max-steps", type=int, default=10)
    ap.add_argument("--min-ratio", type=float, default=8.0,
                    help="K/Lambda: PD must stay this many times worse than APAC")
    ap.add_argument("--duration", type=float, default=None)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if args.check:
        ev = Evaluator(Path(args.check), args.duration)
        report(ev, {}, str(args.check))
    else:
        ev = Evaluator(Path(args.config), args.duration)
        names = args.joints.split(",") if args.joints else ev.names
        report(ev, {}, f"start ({args.config})")
        gains = tune(ev, [g for g in args.gains.split(",") if g], names, args.step,
                     args.backoff, args.max_steps, args.min_ratio)
        print("\ntuned gains (TOML, per joint):\n")
        print(toml_tables(gains, ev.names))
        report(ev, gains, "tuned")
    print(f"\n{ev.runs} simulations, {ev.wall:.0f} s simulating, "
          f"{time.perf_counter() - t0:.0f} s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
