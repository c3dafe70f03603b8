"""Runs tests/test_dynamics.py in a child pytest on the same backend: its spatiotemporal maps build
Taichi trees of their own (flow grids of 3K channels), which the main process's budget has no room for."""
import os
import subprocess
import sys

from conftest import CHILD_CWD


def test_dynamics_suite_passes_in_a_child_process(request):
    arch = request.config.getoption("--arch")
    env = {**os.environ, "TIBKI_CHILD_SUITE": "dynamics"}
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--arch", arch,
                          "test_dynamics.py"], cwd=CHILD_CWD, env=env, capture_output=True, text=True, timeout=1200)
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-3000:]
    assert " passed" in run.stdout and " skipped" not in run.stdout.splitlines()[-1], run.stdout[-2000:]
