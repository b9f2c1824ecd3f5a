"""`up`'s "first slot N s after up started" counts from the process's start, or from the launcher's import
when the process began as a shell that exec'd Python (the README's Run line: `... && uavmec up ...`)."""

from __future__ import annotations

import subprocess
import sys

PRINT = "from uavmec.launcher import seconds_since_start; print(seconds_since_start())"


def test_a_shell_that_execs_python_does_not_count_its_own_time() -> None:
    # bash runs the last command of a list in its own process: here the process is 4 s older than Python
    out = subprocess.run(["bash", "-c", f"sleep 4 && exec {sys.executable} -c '{PRINT}'"], capture_output=True,
                         text=True, timeout=60, check=True)
    assert 0.0 <= float(out.stdout) < 1.5, out.stdout


def test_the_interpreters_own_start_up_counts() -> None:
    out = subprocess.run([sys.executable, "-c", f"import time; time.sleep(0.3); {PRINT}"], capture_output=True,
                         text=True, timeout=60, check=True)
    assert 0.3 <= float(out.stdout) < 3.0, out.stdout  # the sleep comes before the launcher is imported
