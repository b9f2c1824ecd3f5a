"""A run whose per-slot log cannot fit in memory (a --slots typo) is refused up front in one line, instead of
running for days and failing at the end."""

from __future__ import annotations

from pathlib import Path

import pytest

import uavmec.preflight as preflight
from uavmec.cli import main
from uavmec.preflight import check_run_memory

BYTES_PER_SLOT_K9 = 16 + 10 * 9 * 8
"""RunLog at K = 9: two float64 per slot (urgency, weighted power) and ten int64/float64 per slot and UAV."""
GIB = 2**30


def test_the_log_is_measured_against_the_memory_free(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(preflight, "available_memory_bytes", lambda: GIB)
    fits = GIB // BYTES_PER_SLOT_K9
    assert check_run_memory(fits, 9) == []
    assert check_run_memory(fits + 1, 9) == [
        f"--slots {fits + 1}: the run's per-slot log at 9 UAVs needs 1.0 GiB of memory, and this machine has "
        f"1.0 GiB free (give fewer slots)"]
    assert check_run_memory(fits + 1, 1) == []  # the log scales with the fleet


def test_unknown_free_memory_refuses_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(preflight, "available_memory_bytes", lambda: None)
    assert check_run_memory(10**12, 9) == []


@pytest.mark.skipif(not Path("/proc/meminfo").is_file(), reason="needs Linux's /proc/meminfo")
def test_this_machine_reports_its_free_memory() -> None:
    free = preflight.available_memory_bytes()
    assert free is not None and 0 < free < 2**50
    assert check_run_memory(10_000, 9) == []  # the default run: 7 MB


@pytest.mark.parametrize("command", ["sim", "up"])
def test_a_slots_typo_is_one_line_before_anything_runs(command: str, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str],
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(preflight, "available_memory_bytes", lambda: 64 * GIB)
    out = tmp_path / "run"
    assert main([command, "--slots", "100000000000", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("uavmec: error: --slots 100000000000: the run's per-slot log at 9 UAVs needs 68545.3 GiB of "
                   "memory, and this machine has 64.0 GiB free (give fewer slots)"), err
    assert not out.exists()  # no run folder, no service started
