"""Scenario configuration: MODEL.md defaults, TOML round trip, validation naming the field."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from core.config import ConfigError, Scenario, load_scenario, save_scenario, scenario_from_dict


def test_defaults_are_the_papers_scenario() -> None:
    s = Scenario()
    assert (s.area.width_m, s.area.height_m) == (600.0, 400.0)
    assert s.sensors.count == 20000 and (s.sensors.rate_min_bits, s.sensors.rate_max_bits) == (250.0, 300.0)
    assert s.upload_cap_bits == 1000.0 and s.slot_s == 0.5
    assert s.fleet.coverage_radius_m == 60.0 and s.fleet.step_m == 8.0 and s.fleet.slots_per_step == 5
    assert s.compute.f_max_hz == 2e9 and s.compute.kappa == 1e-26 and s.compute.cycles_per_bit == 3000
    assert s.radio.bandwidth_hz == 2e6 and s.radio.p_max_w == 5.0 and s.radio.g0 == 1e-4
    assert s.radio.noise_w_per_hz == pytest.approx(1.995e-20, rel=1e-3)
    assert s.radio.bw_floor == 1e-3 and s.radio.distance_mode == "gateway"
    assert s.lyapunov.V == 6e9
    assert s.learning.grid == 84 and s.learning.overlap_penalty == 8000 and s.learning.discount == 0.8
    assert (s.learning.eps_start, s.learning.eps_decay, s.learning.eps_reset_slots) == (0.97, 0.92, 300)
    assert (s.learning.replay_size, s.learning.batch_size, s.learning.target_sync) == (100_000, 32, 100)
    assert s.learning.side_m == 252.0


def test_toml_round_trip(tmp_path: Path) -> None:
    s = Scenario(seed=7).with_(fleet={"count": 6}, learning={"sight_m": 2}, radio={"distance_mode": "fixed"})
    path = tmp_path / "s.toml"
    save_scenario(s, path)
    assert load_scenario(path) == s


def test_partial_file_keeps_defaults(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text("seed = 3\n[fleet]\ncount = 6\n")
    s = load_scenario(path)
    assert s.seed == 3 and s.fleet.count == 6 and s.sensors == Scenario().sensors


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"fleet": {"count": "nine"}}, "fleet.count"),
        ({"fleet": {"count": 9.5}}, "fleet.count"),
        ({"sensors": {"rate_min_bits": -1.0}}, "sensors.rate_min_bits"),
        ({"sensors": {"rate_min_bits": 400.0}}, "Sensors.rate_min_bits"),
        ({"radio": {"p_max_w": float("nan")}}, "radio.p_max_w"),
        ({"fleet": {"count": 100}, "radio": {"bw_floor": 0.02}}, "radio.bw_floor"),
        ({"fleet": {"speed": 3}}, "fleet.speed"),
        ({"colour": "red"}, "colour"),
        ({"radio": {"distance_mode": "orbit"}}, "radio.distance_mode"),
        ({"terrain": {"environments": ["moon"]}}, "Terrain.environments"),
        ({"learning": {"alpha_balance": 1}}, "learning.alpha_balance"),
        ({"fleet": 3}, "fleet."),
    ],
)
def test_bad_values_name_the_field(data: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(data)
    assert err.value.field.lower() == field.rstrip(".").lower() or err.value.field.startswith(field.rstrip("."))


def test_replace_is_validated_too() -> None:
    with pytest.raises(ConfigError, match=r"fleet|Fleet"):
        dataclasses.replace(Scenario().fleet, count=0)


def test_bad_toml_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("seed = = 3")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scenario(bad)
    with pytest.raises(FileNotFoundError):
        load_scenario(tmp_path / "missing.toml")


@pytest.mark.parametrize("command", ["sim", "train", "planner-report", "up"])
def test_a_bad_config_file_is_one_line_naming_the_flag(command: str, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    from uavmec.cli import main

    binary = tmp_path / "scenario.toml"
    binary.write_bytes(b"\xff\xfe\x00seed")
    missing = tmp_path / "missing.toml"
    for path in (missing, tmp_path, binary):
        assert main([command, "--config", str(path), "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"uavmec: error: --config {missing}: no such file (give a scenario TOML file)",
        f"uavmec: error: --config {tmp_path}: no such file (give a scenario TOML file)",
        f"uavmec: error: --config {binary}: not a text file (give a scenario TOML file)"]
    assert not (tmp_path / "out").exists()
