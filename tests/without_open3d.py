"""open3d made unimportable, as on a machine without libusb-1.0: in this process or in a child.

The import fails the way open3d's wheel fails there (ImportError naming libusb-1.0.so.0), not as
a missing module, so the code under test sees what a bare machine gives it.
"""
import importlib.abc
import os
import subprocess
import sys
from pathlib import Path

LIBUSB_ERROR = "libusb-1.0.so.0: cannot open shared object file: No such file or directory"
TESTS = Path(__file__).resolve().parent


class BlockOpen3d(importlib.abc.MetaPathFinder):
    """A meta-path finder that fails every import of open3d and its submodules."""

    def find_spec(self, name, path=None, target=None):
        if name == "open3d" or name.startswith("open3d."):
            raise ImportError(LIBUSB_ERROR)
        return None


def block_open3d(monkeypatch) -> None:
    """Make `import open3d` fail in this process for one test (also when it was imported before)."""
    for name in [n for n in sys.modules if n == "open3d" or n.startswith("open3d.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setattr(sys, "meta_path", [BlockOpen3d(), *sys.meta_path])


def open3d_or_skip():
    """The open3d module, or skip the test where it cannot be imported (not installed, or no libusb-1.0)."""
    import pytest

    try:
        import open3d
    except (ImportError, OSError) as exc:
        pytest.skip(f"open3d is not importable: {exc}")
    return open3d


# the child refuses to run when open3d can still be imported, so a passing test cannot be vacuous
CHILD = """
import sys
sys.meta_path.insert(0, __import__("without_open3d").BlockOpen3d())
try:
    import open3d
except ImportError as exc:
    assert "libusb" in str(exc), exc
else:
    sys.exit("open3d was importable: the test would prove nothing")
from tibki.run.cli import main
sys.argv = ["tibki", *sys.argv[1:]]
main()
"""


def run_cli_without_open3d(args, timeout: float = 600) -> subprocess.CompletedProcess:
    """`tibki ARGS…` in a child process where open3d cannot be imported."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-c", CHILD, *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=timeout, cwd=TESTS)  # not the repository root: see conftest.CHILD_CWD
