"""A file a command is to write is checked before the command works towards it: one line naming the flag,
and nothing computed in vain (a training run, a report's runs, a recording)."""

from __future__ import annotations

from pathlib import Path

import pytest

from uavmec.cli import main
from uavmec.preflight import check_output_dir

LINUX_PROC = Path("/proc/self").is_dir()


def test_a_folder_a_file_in_place_of_a_folder_and_a_new_folder(tmp_path: Path) -> None:
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    assert check_output_dir("--out", tmp_path) == [f"--out {tmp_path}: is a folder (name a file)"]
    deep = a_file / "x" / "m.npz"
    assert check_output_dir("--out", deep) == [f"--out {deep}: {a_file} is not a folder"]
    assert check_output_dir("--out", tmp_path / "new" / "deeper" / "m.npz") == []
    assert not (tmp_path / "new").exists()  # checking makes nothing
    assert list(tmp_path.iterdir()) == [a_file]  # and leaves no probe behind


@pytest.mark.skipif(not LINUX_PROC, reason="needs Linux's /proc, where no one (not even root) can make a file")
def test_a_folder_that_takes_no_file_is_found_by_trying_even_as_root() -> None:
    # permission bits say nothing to root (CI runs as root): the check writes a real temporary file
    assert check_output_dir("--save-model", Path("/proc/m.pt")) == ["--save-model /proc/m.pt: /proc is not writable"]


@pytest.mark.skipif(not LINUX_PROC, reason="needs Linux's /proc")
@pytest.mark.parametrize(("argv", "line"), [
    (["train", "--uavs", "3", "--steps", "20", "--episode-slots", "100", "--validation-seeds", "none", "--quiet",
      "--out", "/proc/m.planner"], "--out /proc/m.planner: /proc is not writable"),
    (["sim", "--uavs", "2", "--slots", "5", "--policy", "dqn", "--save-model", "/proc/m.pt", "--out", "OUT"],
     "--save-model /proc/m.pt: /proc is not writable"),
    (["record", "--out", "/proc/r.mcap"], "--out /proc/r.mcap: /proc is not writable"),
    (["report", "--out", "/proc/r", "NOT-READ.mcap"], "--out /proc/r/summary.json: /proc is not writable"),
    (["schema", "export", "/proc/schemas"], "DIR /proc/schemas/schema.json: /proc is not writable"),
])
def test_each_command_says_so_before_it_starts(argv: list[str], line: str, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    argv = [str(tmp_path / "run") if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.err.strip() == f"uavmec: error: {line}", captured.err
    assert "trained" not in captured.out and "recording" not in captured.out
    assert not (tmp_path / "run").exists()


def test_a_file_where_a_folder_goes_is_one_line_not_a_traceback(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    out = a_file / "m.planner"
    assert main(["train", "--uavs", "3", "--steps", "20", "--episode-slots", "100", "--validation-seeds", "none",
                 "--quiet", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == f"uavmec: error: --out {out}: {a_file} is not a folder"
