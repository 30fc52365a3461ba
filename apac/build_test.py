"""Load-time checks of a run: the real-time limit of the bus."""

from pathlib import Path

from apac.build import realtime_bus_warnings, reference_cycle_latency_s
from apac.config import load_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_reference_latency_matches_the_measured_points():
    assert abs(reference_cycle_latency_s(2) - 0.35e-3) < 1e-9
    assert abs(reference_cycle_latency_s(6) - 0.87e-3) < 1e-9


def test_realtime_bus_warning_names_the_numbers():
    biped = load_config(CONFIGS / "biped6.toml")  # Tc 0.2 ms, 6 agents
    (line,) = realtime_bus_warnings(biped, "zenoh")
    assert "window is 0.16 ms" in line and "6 agents" in line and "0.87 ms" in line
    assert "use Tc >= 1.1 ms" in line
    assert realtime_bus_warnings(load_config(CONFIGS / "two_link_1khz.toml"), "zenoh") == []
    assert realtime_bus_warnings(biped, "can") == []  # CAN reports its bus load instead
