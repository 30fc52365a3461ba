"""Load-time checks of a run: the real-time limit of the bus, from this host's figure."""

from pathlib import Path

from apac.build import realtime_bus_warnings
from apac.config import load_config
from apac.runtime.host import BusCycleFigure

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _figure(p50_us: dict[int, float], load: float | None = None) -> BusCycleFigure:
    return BusCycleFigure({n: 1e-6 * v for n, v in p50_us.items()}, "2026-11-02T10:00:00+00:00",
                          "benchmarks/lockstep_latency.py --save-host", "/cache/apac/bus.json",
                          load)


def test_realtime_bus_warning_quotes_this_hosts_measured_cycle():
    biped = load_config(CONFIGS / "biped6.toml")  # Tc 0.2 ms, 6 agents
    (line,) = realtime_bus_warnings(biped, "zenoh", _figure({2: 300.0, 6: 640.0}))
    assert line.startswith("warning: realtime over zenoh: the deadline window is 0.16 ms")
    assert "with 6 agents takes 0.64 ms (p50) on this host (measured 2026-11-02 by " in line
    assert "benchmarks/lockstep_latency.py --save-host, /cache/apac/bus.json" in line
    assert "use Tc >= 0.8 ms" in line
    assert "reference machine" not in line
    assert realtime_bus_warnings(biped, "can", _figure({6: 700.0})) == []  # CAN: bus load


def test_an_unmeasured_agent_count_is_read_off_the_line_through_the_measured_ones():
    biped = load_config(CONFIGS / "biped6_1khz.toml")  # window 0.8 ms, 6 agents
    # 2 -> 300 us, 4 -> 500 us: 6 agents on the line at 700 us, inside the window
    assert realtime_bus_warnings(biped, "zenoh", _figure({2: 300.0, 4: 500.0})) == []
    (line,) = realtime_bus_warnings(biped, "zenoh", _figure({2: 400.0, 4: 650.0}))  # 900 us
    assert "takes 0.9 ms (p50) on this host (the line through the 2, 4-agent figures " in line
    assert "use Tc >= 1.1 ms" in line
    (line,) = realtime_bus_warnings(biped, "zenoh", _figure({6: 900.0}, load=3.5))
    assert "(measured 2026-11-02 at load average 3.5 by benchmarks/" in line


def test_without_a_figure_of_this_host_only_the_window_and_the_agents_are_stated():
    two = load_config(CONFIGS / "two_link_1khz.toml")
    for figure in (None, _figure({6: 100.0})):  # none, or one of another agent count
        (line,) = realtime_bus_warnings(two, "zenoh", figure)
        assert line == ("note: realtime over zenoh: the deadline window is 0.8 ms (0.8 x Tc = "
                        "1 ms) for 2 agents; no bus cycle is measured for this host (python "
                        "benchmarks/lockstep_latency.py --save-host records one): a command "
                        "later than the window is held and counted as a deadline miss")
        assert " ms (p50)" not in line and "takes" not in line
    assert realtime_bus_warnings(two, "zenoh", _figure({2: 350.0})) == []  # fits
