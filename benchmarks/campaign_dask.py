"""Wall time of the 16-run smoke campaign (configs/campaigns/smoke.toml) by the local runner
(a process pool over every CPU) and through a Dask LocalCluster with 2 workers on loopback,
and whether both give the same rows (wall_s aside).

    python benchmarks/campaign_dask.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from distributed import LocalCluster

from apac.campaign import load_campaign, run_campaign

SMOKE = Path(__file__).resolve().parents[1] / "configs" / "campaigns" / "smoke.toml"


def main() -> None:
    c = load_campaign(SMOKE)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        local = run_campaign(c, Path(tmp) / "local", progress=False)
        t_local = time.perf_counter() - t0
        with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                          dashboard_address=None) as cluster:
            t0 = time.perf_counter()
            remote = run_campaign(c, Path(tmp) / "dask", progress=False,
                                  scheduler=cluster.scheduler_address)
            t_dask = time.perf_counter() - t0

    def strip(rows):
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]

    print(f"{len(local)} runs: local pool {t_local:.2f} s, Dask LocalCluster (2 worker "
          f"processes) {t_dask:.2f} s; same rows: {strip(local) == strip(remote)}")


if __name__ == "__main__":
    main()
