"""``apac campaign CAMPAIGN.toml``: a robustness campaign, one in-process run per grid point.

The grid is robots x controllers x drive kinds x drive profiles x seeds x model perturbations.
A perturbation changes the *plant* only (the controllers are configured for the nominal
model, and the drives convert torque with the nominal torque constant): link masses and
inertias, the payload (the last body of the model), joint friction, the motors' torque
constant. Every run writes one row (``ROW_COLUMNS``) to ``runs.csv``; ``boxplots.png`` shows
the error per joint by controller and profile, ``summary.md`` the table of medians and
worst cases (as in ``docs/tracking.md``).

Runs execute in process, over every CPU of this machine (a process pool) or, with
``--scheduler tcp://HOST:8786``, on a Dask distributed cluster (``pip install
apac-bus[campaign]``): the same function runs on its workers, rows come back to the client.
A campaign that was interrupted resumes: rows already in ``runs.csv`` (keyed by the run's
config hash: the grid point, the duration and the bytes of the robot's TOML and URDF) are
skipped.

Campaign file::

    [campaign]
    name = "paper"
    robots = ["../two_link_geared.toml"]      # relative to the campaign file
    controllers = ["apac", "pd"]
    drives = ["torque"]                       # drive kinds (auto mode: the kind's mode)
    profiles = ["ideal", "odrive_like"]
    seeds = [1, 2, 3]                         # the drives' noise_seed
    perturbations = ["nominal", "mass+20"]    # names of PERTURBATIONS
    duration_s = 2.0
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import statistics
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plant_sim.drive import PROFILES, Drive
from plant_sim.model import RobotModel
from plant_sim.simulator import PlantSimulator

from .build import build_model, initial_state
from .config import ConfigError, Field, RunConfig, check_table, load_config, read_toml

# name -> (link mass scale, payload mass scale, friction scale, torque-constant scale)
PERTURBATIONS: dict[str, tuple[float, float, float, float]] = {
    "nominal": (1.0, 1.0, 1.0, 1.0),
    "mass+20": (1.2, 1.0, 1.0, 1.0),
    "mass-20": (0.8, 1.0, 1.0, 1.0),
    "payload+20": (1.0, 1.2, 1.0, 1.0),
    "payload-20": (1.0, 0.8, 1.0, 1.0),
    "friction_x2": (1.0, 1.0, 2.0, 1.0),
    "kt+20": (1.0, 1.0, 1.0, 1.2),
    "kt-20": (1.0, 1.0, 1.0, 0.8),
}
"""Model perturbations by name, unknown to the controllers."""

AXES = ("robot", "controller", "drive", "profile", "seed", "perturbation")
ROW_COLUMNS = ("config_hash", *AXES, "duration_s", "joints", "outcome", "rms_error_deg",
               "max_error_deg", "sat_command", "sat_current_limit", "sat_bus_voltage",
               "wall_s")
"""The columns of ``runs.csv``; per-joint values are ``;``-joined in joint order."""

CAMPAIGN = {
    "name": Field("str", "campaign", doc="name of the campaign (output folder)"),
    "robots": Field("any", doc="run configurations, relative to the campaign file"),
    "controllers": Field("any", ["apac", "pd"]),
    "drives": Field("any", ["torque"]),
    "profiles": Field("any", ["ideal"]),
    "seeds": Field("any", [1]),
    "perturbations": Field("any", ["nominal"]),
    "duration_s": Field("float", 2.0, exclusive_minimum=0.0, doc="length of every run [s]"),
}


@dataclass(frozen=True)
class Campaign:
    """A validated campaign: its grid and where its rows go."""

    name: str
    path: Path
    robots: tuple[str, ...]
    controllers: tuple[str, ...]
    drives: tuple[str, ...]
    profiles: tuple[str, ...]
    seeds: tuple[int, ...]
    perturbations: tuple[str, ...]
    duration_s: float

    def specs(self) -> list[dict[str, Any]]:
        """Every grid point, in grid order, with its config hash and its files.

        A spec holds everything a run needs (:func:`run_one` reads no file of this machine):
        ``files``, the bytes of the robot's TOML and of every file it names (the URDF), by
        path relative to their common folder, and ``config_file``, the TOML's key there. Its
        ``robot`` is the config's robot name (with the file's stem when two robots of the
        campaign share a name)."""
        base = self.path.parent
        bundles = {r: config_bundle(base / r) for r in self.robots}
        names = {r: bundles[r][2] for r in self.robots}
        for r in self.robots:
            if [b[2] for b in bundles.values()].count(bundles[r][2]) > 1:
                names[r] = f"{bundles[r][2]}:{Path(r).stem}"
        out = []
        for robot, ctrl, drive, prof, seed, pert in itertools.product(
                self.robots, self.controllers, self.drives, self.profiles, self.seeds,
                self.perturbations):
            files, config_file, _name = bundles[robot]
            spec: dict[str, Any] = {
                "robot": robot, "controller": ctrl, "drive": drive, "profile": prof,
                "seed": seed, "perturbation": pert, "duration_s": self.duration_s}
            key = json.dumps({**spec, "files": _files_digest(files, config_file)},
                             sort_keys=True)
            spec["config_hash"] = hashlib.sha256(key.encode()).hexdigest()[:16]
            spec["robot"] = names[robot]
            spec["files"] = files
            spec["config_file"] = config_file
            out.append(spec)
        return out


def config_files(config: Path) -> list[Path]:
    """The files a run of ``config`` reads: the TOML and every file it names (the URDF)."""
    cfg = load_config(config)
    return [config.resolve(), Path(cfg.urdf).resolve()]


def config_bundle(config: Path) -> tuple[dict[str, bytes], str, str]:
    """``(files, config_file, robot)``: the bytes of :func:`config_files` by path relative
    to their common folder (``/``-separated), the TOML's key, and the config's robot name."""
    if not config.is_file():
        raise ConfigError(f"campaign.robots: {str(config)!r}: file not found")
    paths = config_files(config)
    root = Path(os.path.commonpath([p.parent for p in paths]))
    files = {p.relative_to(root).as_posix(): p.read_bytes() for p in paths}
    return files, paths[0].relative_to(root).as_posix(), load_config(config).robot


def _files_digest(files: dict[str, bytes], config_file: str) -> str:
    """The digest of a config's bytes then its URDF's (the key of a resumed campaign)."""
    h = hashlib.sha256(files[config_file])
    for name in sorted(files):
        if name != config_file:
            h.update(files[name])
    return h.hexdigest()


def _names(key: str, value: Any, allowed: Iterable[Any] | None, kind: type) -> tuple:
    if not isinstance(value, list) or not value or any(
            not isinstance(v, kind) or isinstance(v, bool) for v in value):
        raise ConfigError(f"campaign.{key} = {value!r}: must be a non-empty list of "
                          f"{kind.__name__}")
    if allowed is not None:
        allowed = tuple(allowed)
        bad = [v for v in value if v not in allowed]
        if bad:
            raise ConfigError(f"campaign.{key}: {bad[0]!r}: must be one of "
                              f"{', '.join(map(str, allowed))}")
    return tuple(value)


def _controllers(value: Any) -> tuple[str, ...]:
    """The controllers axis: installed names or ``module:Class``, each loaded here (one
    line, exit 2, for one that is not a plug-in)."""
    from .controllers import load_plugin

    names = _names("controllers", value, None, str)
    for name in names:
        try:
            load_plugin(name)
        except ConfigError as exc:
            raise ConfigError(f"campaign.controllers: {exc}") from None
    return names


def load_campaign(path: str | os.PathLike[str]) -> Campaign:
    """Read and check a campaign file (one-line :class:`ConfigError` on bad input)."""
    p = Path(path)
    top = check_table("", read_toml(p, "campaign"), {"campaign": Field("table")})
    c = check_table("campaign", top["campaign"], CAMPAIGN)
    from contract.vocabulary import DRIVE_KINDS

    return Campaign(
        name=c["name"], path=p.resolve(), robots=_names("robots", c["robots"], None, str),
        controllers=_controllers(c["controllers"]),
        drives=_names("drives", c["drives"], DRIVE_KINDS, str),
        profiles=_names("profiles", c["profiles"], PROFILES, str),
        seeds=_names("seeds", c["seeds"], None, int),
        perturbations=_names("perturbations", c["perturbations"], PERTURBATIONS, str),
        duration_s=c["duration_s"])


def perturbed_plant(cfg, perturbation: str, nominal: RobotModel | None = None) -> PlantSimulator:
    """The plant of ``cfg`` with ``perturbation`` applied to the robot only: links' masses
    and inertias (and the payload, the last body) scaled, friction and the motors' torque
    constant scaled; the drives keep the nominal actuator (they convert torque with the
    nominal ``h``). ``nominal``: the robot of ``cfg`` already built from its URDF (a copy of
    its Pinocchio model is perturbed; default: the URDF is read again)."""
    mass, payload, friction, kt = PERTURBATIONS[perturbation]
    true_act = {j.name: dataclasses.replace(
        j.actuator, torque_constant=j.actuator.torque_constant * kt,
        coulomb_friction=j.actuator.coulomb_friction * friction,
        viscous_friction=j.actuator.viscous_friction * friction) for j in cfg.joints}
    if nominal is None:
        model = RobotModel.from_urdf(cfg.urdf, true_act, gravity=cfg.gravity,
                                     coulomb_velocity=cfg.coulomb_velocity, name=cfg.robot,
                                     locked=cfg.locked_joints)
    else:  # what from_urdf builds, from a copy of the model it built (gravity included)
        model = RobotModel(copy.deepcopy(nominal.pin_model),
                           [true_act[j] for j in nominal.joint_names], cfg.coulomb_velocity,
                           cfg.robot)
    pm = model.pin_model
    last = len(pm.inertias) - 1
    for i in range(1, len(pm.inertias)):
        s = mass * (payload if i == last else 1.0)
        if s != 1.0:
            inertia = pm.inertias[i]
            inertia.mass = inertia.mass * s
            inertia.inertia = inertia.inertia * s
            pm.inertias[i] = inertia
    drives = [Drive(j.name, j.drive, j.actuator) for j in cfg.joints]
    q0, qdot0 = initial_state(cfg)
    return PlantSimulator(model, drives, cfg.control_period_s, cfg.substeps, cfg.integrator,
                          q0=q0, qdot0=qdot0)


def _joined(xs: Iterable[Any]) -> str:
    return ";".join(repr(float(x)) if isinstance(x, float) else str(x) for x in xs)


def run_one(spec: dict[str, Any]) -> dict[str, Any]:
    """One grid point, in process: its row of ``runs.csv`` (the function Dask workers run).

    The spec's files are written to a temporary folder of this process's machine and the
    config is loaded from there (once a process: :func:`_loaded`): a worker needs no file of
    the client's."""
    return _run_spec(spec)


def _run_spec(spec: dict[str, Any], cycles: int | None = None) -> dict[str, Any]:
    """:func:`run_one`, or (``cycles``) only the first cycles of that run."""
    cfg, nominal = _loaded(spec)
    if cycles is not None:
        cfg = dataclasses.replace(cfg, duration_s=cycles * cfg.control_period_s)
    return _run_config(cfg, spec, nominal)


_LOADED: dict[tuple, tuple[RunConfig, RobotModel]] = {}
"""This process's loaded configs (and their nominal robots) by :func:`_loaded_key`."""
_LOADED_LOCK = threading.Lock()
LOADED_KEEP = 8
"""How many loaded configs a process keeps (the least recently used goes first)."""


def _loaded_key(spec: dict[str, Any]) -> tuple:
    """What a loaded config depends on: its files (names and bytes) and the overrides."""
    files = spec["files"]
    return (tuple(sorted(files)), _files_digest(files, spec["config_file"]),
            spec["config_file"], spec["duration_s"], spec["drive"], spec["profile"])


def _loaded(spec: dict[str, Any]) -> tuple[RunConfig, RobotModel]:
    """The config of ``spec`` and its nominal robot, loaded once per process: the spec's files
    are written to a temporary folder, the config and the URDF read from there (the folder
    goes then: a run reads no file)."""
    import tempfile

    key = _loaded_key(spec)
    with _LOADED_LOCK:  # a Dask worker may run several tasks at once, on threads
        hit = _LOADED.pop(key, None)
        if hit is not None:
            _LOADED[key] = hit  # the most recently used last
            return hit
    with tempfile.TemporaryDirectory(prefix="apac-campaign-") as tmp:
        root = Path(tmp)
        for name, data in spec["files"].items():
            dest = root / name
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(data)
        cfg = load_config(root / spec["config_file"], duration_s=spec["duration_s"],
                          drive_kind=spec["drive"], drive_profile=spec["profile"],
                          raise_substeps=True)  # the substeps the profile needs, as "auto"
        nominal = build_model(cfg)
    with _LOADED_LOCK:
        while len(_LOADED) >= LOADED_KEEP:
            del _LOADED[next(iter(_LOADED))]  # the least recently used
        _LOADED[key] = cfg, nominal
    return cfg, nominal


def _run_config(cfg: RunConfig, spec: dict[str, Any],
                nominal: RobotModel | None = None) -> dict[str, Any]:
    """:func:`run_one` once the config (and its ``nominal`` robot) is loaded."""
    from .runtime.inproc import run_inproc

    cfg = dataclasses.replace(cfg, joints=tuple(
        dataclasses.replace(j, drive=dataclasses.replace(j.drive, noise_seed=spec["seed"]))
        for j in cfg.joints))
    plant = perturbed_plant(cfg, spec["perturbation"], nominal)
    m = run_inproc(cfg, spec["controller"], None, progress=False, warn=lambda line: None,
                   plant=plant).metrics
    outcome = m.get("outcome") or ("ok" if m["stable"] else "diverged")
    sat = m["saturation"]
    return {"config_hash": spec["config_hash"], **{a: spec[a] for a in AXES},
            "duration_s": spec["duration_s"], "joints": _joined(m["joints"]),
            "outcome": outcome, "rms_error_deg": _joined(m["rms_error_deg"]),
            "max_error_deg": _joined(m["max_error_deg"]),
            "sat_command": _joined(sat["command"]),
            "sat_current_limit": _joined(sat["current_limit"]),
            "sat_bus_voltage": _joined(sat["bus_voltage"]), "wall_s": m["wall_s"]}


def read_rows(path: Path) -> list[dict[str, str]]:
    """The rows of a ``runs.csv`` (empty if absent)."""
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def warm_up(specs: list[dict[str, Any]]) -> None:
    """Load, in this process, what the runs of ``specs`` load on their first run: the
    modules of a run and the compiled kernels of its laws and plant (a few cycles of one run
    per controller, drive kind and profile). A pool's workers forked after it inherit them
    instead of each loading them again. A failure is left to the real run, which reports it."""
    for spec in _firsts(specs):
        try:
            _run_spec(spec, WARM_UP_CYCLES)
        except Exception:  # the run of this grid point raises it again, in its place
            pass


WARM_UP_CYCLES = 4
"""Cycles of a warm-up run: enough to call every kernel of the loop once."""


def _firsts(specs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The first spec of each controller, drive kind and profile (what :func:`warm_up`
    runs)."""
    firsts: dict[tuple[str, str, str], dict[str, Any]] = {}
    for s in specs:
        firsts.setdefault((s["controller"], s["drive"], s["profile"]), s)
    return list(firsts.values())


def _local_results(todo: list[dict[str, Any]], jobs: int, stack: ExitStack) -> Iterator[dict]:
    """The rows of ``todo``, in the order they finish, on ``jobs`` local processes (1: in
    this one). With more, the workers start here (before any thread of this process, such as
    the progress bar's): forked, after :func:`warm_up` here, they take runs at once; started
    afresh (``spawn``, ``forkserver``), each warms up in its initializer."""
    if jobs <= 1 or len(todo) <= 1:
        return map(run_one, todo)
    ctx = multiprocessing.get_context()
    workers = min(jobs, len(todo))
    if ctx.get_start_method() == "fork":
        warm_up(todo)
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    else:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=warm_up,
                                   initargs=(_firsts(todo),))
    stack.callback(pool.shutdown, wait=True, cancel_futures=True)  # an interrupted campaign
    # does not run the rest first
    futures = [pool.submit(run_one, s) for s in todo]  # the fork of every worker happens here
    return (fut.result() for fut in as_completed(futures))


def _dask_results(todo: list[dict[str, Any]], scheduler: str):
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        raise ConfigError("--scheduler: needs Dask distributed (pip install "
                          "'apac-bus[campaign]')") from None
    with Client(scheduler) as client:
        futures = client.map(run_one, todo, pure=False)
        for fut in dask_completed(futures):
            yield fut.result()


def run_campaign(campaign: Campaign, out_dir: str | os.PathLike[str], *, jobs: int | None = None,
                 scheduler: str | None = None, progress: bool = True,
                 on_row: Callable[[dict[str, Any]], Any] | None = None) -> list[dict[str, str]]:
    """Run every grid point not yet in ``out_dir/runs.csv``; returns all rows, in grid order.

    Parameters
    ----------
    campaign : Campaign
    out_dir : path-like
        Holds ``runs.csv`` (appended to as runs finish, then rewritten in grid order).
    jobs : int, optional
        Local worker processes (default: every CPU); 1 runs in this process.
    scheduler : str, optional
        A Dask scheduler address (``tcp://HOST:8786``): run on that cluster instead.
    progress : bool
        A progress bar.
    on_row : callable, optional
        Called with every new row (tests interrupt a campaign with it).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "runs.csv"
    specs = campaign.specs()
    done = {r["config_hash"] for r in read_rows(csv_path)}
    todo = [s for s in specs if s["config_hash"] not in done]
    new_file = not csv_path.is_file()
    from tqdm import tqdm

    with ExitStack() as stack:
        results = (_dask_results(todo, scheduler) if scheduler else
                   _local_results(todo, jobs or os.cpu_count() or 1, stack))
        bar = stack.enter_context(tqdm(total=len(specs), initial=len(specs) - len(todo),
                                       disable=not progress, desc=f"campaign {campaign.name}",
                                       unit="run"))
        f = stack.enter_context(csv_path.open("a", newline=""))
        w = csv.DictWriter(f, fieldnames=ROW_COLUMNS)
        if new_file:
            w.writeheader()
        for row in results:
            w.writerow(row)
            f.flush()
            bar.update(1)
            if on_row is not None:
                on_row(row)
    rows = {r["config_hash"]: r for r in read_rows(csv_path)}
    ordered = [rows[s["config_hash"]] for s in specs if s["config_hash"] in rows]
    tmp = csv_path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=ROW_COLUMNS)
        w.writeheader()
        w.writerows(ordered)
    tmp.replace(csv_path)
    return ordered


def _floats(cell: str) -> list[float]:
    return [float(x) for x in cell.split(";")] if cell else []


def summary_table(rows: list[dict[str, str]]) -> str:
    """Markdown: per robot x profile x drive and joint, APAC's rms error (median and worst
    over seeds and perturbations) beside PD's, and PD median / APAC median. A run whose
    outcome is not ok (diverged, tracking lost, faulted) counts as an infinite error, shown as
    ``failed``."""
    groups: dict[tuple[str, str, str], dict[str, list[list[float]]]] = {}
    joints: dict[str, list[str]] = {}
    for r in rows:
        g = groups.setdefault((r["robot"], r["profile"], r["drive"]), {})
        e = _floats(r["rms_error_deg"])
        if r["outcome"] != "ok":
            e = [math.inf] * len(e)
        g.setdefault(r["controller"], []).append(e)
        joints[r["robot"]] = r["joints"].split(";")
    lines = ["| robot | profile | drive | joint | APAC median | APAC worst | PD median | "
             "PD worst | PD/APAC (medians) | runs |", "|---|---|---|---|---|---|---|---|---|---|"]

    def fmt(x: float) -> str:
        return "failed" if math.isinf(x) or math.isnan(x) else f"{x:.3g}"

    for (robot, prof, drive), g in groups.items():
        for k, jn in enumerate(joints[robot]):
            cells = []
            for ctrl in ("apac", "pd"):
                vals = [e[k] for e in g.get(ctrl, [])]
                cells.append((statistics.median(vals), max(vals)) if vals else
                             (math.nan, math.nan))
            (am, aw), (pm, pw) = cells
            ratio = pm / am if am > 0 and math.isfinite(am) and math.isfinite(pm) else math.nan
            n = len(g.get("apac", [])) + len(g.get("pd", []))
            lines.append(f"| {Path(robot).stem} | {prof} | {drive} | {jn} | {fmt(am)} | "
                         f"{fmt(aw)} | {fmt(pm)} | {fmt(pw)} | "
                         f"{'-' if math.isnan(ratio) else f'{ratio:.1f}x'} | {n} |")
    others = [c for c in dict.fromkeys(r["controller"] for r in rows) if c not in ("apac", "pd")]
    if others:
        lines += ["", _plugin_table(groups, joints, others, fmt)]
    return "\n".join(lines) + "\n"


def _plugin_table(groups: dict[tuple[str, str, str], dict[str, list[list[float]]]],
                  joints: dict[str, list[str]], others: list[str],
                  fmt: Callable[[float], str]) -> str:
    """The summary's table of the controllers of the grid other than APAC and PD (plug-ins):
    per robot x profile x drive and joint, each one's rms error, median and worst."""
    head = "".join(f" {c} median | {c} worst |" for c in others)
    lines = ["| robot | profile | drive | joint |" + head + " runs |",
             "|---|---|---|---|" + "---|---|" * len(others) + "---|"]
    for (robot, prof, drive), g in groups.items():
        for k, jn in enumerate(joints[robot]):
            cells = ""
            for c in others:
                vals = [e[k] for e in g.get(c, [])]
                cells += (f" {fmt(statistics.median(vals))} | {fmt(max(vals))} |" if vals
                          else " - | - |")
            n = sum(len(g.get(c, [])) for c in others)
            lines.append(f"| {Path(robot).stem} | {prof} | {drive} | {jn} |{cells} {n} |")
    return "\n".join(lines)


def plot_campaign(rows: list[dict[str, str]], out_png: Path) -> None:
    """Box plots of the rms error per joint (log scale), by controller and profile, one row
    of axes per robot (diverged runs left out, their count in the label)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robots = sorted({r["robot"] for r in rows})
    if not robots:
        return
    ncols = max(len(next(r for r in rows if r["robot"] == rb)["joints"].split(";"))
                for rb in robots)
    fig, axes = plt.subplots(len(robots), ncols, figsize=(3.2 * ncols, 3.4 * len(robots)),
                             squeeze=False)
    for i, rb in enumerate(robots):
        rr = [r for r in rows if r["robot"] == rb]
        jn = rr[0]["joints"].split(";")
        profiles = list(dict.fromkeys(r["profile"] for r in rr))
        for k in range(ncols):
            ax = axes[i][k]
            if k >= len(jn):
                ax.axis("off")
                continue
            data, labels = _box_data(rr, profiles, k)
            ax.boxplot(data)
            ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=6, rotation=90)
            ax.set_yscale("log")
            ax.set_title(f"{Path(rb).stem} {jn[k]}", fontsize=8)
            ax.set_ylabel("rms error, 2nd half [deg]", fontsize=7)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def _box_data(rows: list[dict[str, str]], profiles: list[str],
              k: int) -> tuple[list[list[float]], list[str]]:
    """One robot's rms errors of joint ``k`` per (profile, controller) box, diverged runs
    left out (NaN for a box without a run that converged), and the boxes' labels."""
    data, labels = [], []
    ctrls = list(dict.fromkeys(["apac", "pd", *(r["controller"] for r in rows)]))
    for prof in profiles:
        for ctrl in ctrls:
            sel = [r for r in rows if r["profile"] == prof and r["controller"] == ctrl]
            ok = [_floats(r["rms_error_deg"])[k] for r in sel if r["outcome"] == "ok"]
            bad = len(sel) - len(ok)
            data.append(ok or [np.nan])
            labels.append(f"{ctrl}\n{prof}" + (f"\n({bad} div.)" if bad else ""))
    return data, labels


def write_reports(rows: list[dict[str, str]], out_dir: Path, plots: bool = True) -> None:
    """``summary.md`` and (``plots``) ``boxplots.png`` of a campaign's rows."""
    (out_dir / "summary.md").write_text(summary_table(rows))
    if plots:
        plot_campaign(rows, out_dir / "boxplots.png")


__all__ = ["AXES", "PERTURBATIONS", "ROW_COLUMNS", "Campaign", "load_campaign",
           "perturbed_plant", "plot_campaign", "read_rows", "run_campaign", "run_one",
           "summary_table", "write_reports"]
