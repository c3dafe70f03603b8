"""Many-class (K = 20) 3-D maps (tests/scripts/many_class_cases.py), in a pytest process of their own: why is
said there."""
import re
import subprocess
import sys
from pathlib import Path

from conftest import CHILD_CWD

CASES = Path(__file__).parent / "scripts" / "many_class_cases.py"


def test_many_class_cases_pass_in_a_process_of_their_own(request):
    """Every case of many_class_cases.py passes (none skipped on the CPU), with this session's --arch and
    --taichi-debug."""
    options = ["--arch", request.config.getoption("--arch")]
    if request.config.getoption("--taichi-debug"):
        options.append("--taichi-debug")
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(CASES)] + options,
                         capture_output=True, text=True, timeout=900, cwd=CHILD_CWD)
    assert run.returncode == 0, f"rc {run.returncode}\n{run.stdout[-4000:]}{run.stderr[-2000:]}"
    passed = re.search(r"(\d+) passed", run.stdout)
    assert passed and int(passed.group(1)) >= (5 if request.config.getoption("--arch") == "cpu" else 1), run.stdout[-2000:]
