"""open3d, imported only where it is needed (reading PLY scans, estimating scene flow), with a one-line
reason when it fails.

open3d's Linux wheel links the system library libusb-1.0, which a bare machine lacks: there
`import open3d` raises `ImportError: libusb-1.0.so.0 ...` although pip installed it. Nothing else
in tibki needs open3d (the simulator casts rays in Taichi, PLY files are written with trimesh) but
`--flow estimate`, which clusters and registers objects with it.
"""
from ..core.errors import TibkiError

SYSTEM_PACKAGE = "libusb-1.0-0"  # Debian / Ubuntu package of the library open3d's wheel links


def open3d_problem(needed_for: str, exc: BaseException) -> str:
    """One line: what needs open3d, why it cannot be imported, and how to fix that."""
    reason = (str(exc).splitlines() or [type(exc).__name__])[0]
    if isinstance(exc, ModuleNotFoundError):
        fix = "pip install open3d"
    else:
        fix = f"install the system package {SYSTEM_PACKAGE} (Debian/Ubuntu: apt-get install {SYSTEM_PACKAGE})"
    return f"{needed_for} need open3d, which cannot be imported ({reason}): {fix}"


def import_open3d(needed_for: str):
    """The open3d module, or TibkiError with open3d_problem's line."""
    try:
        import open3d
    except (ImportError, OSError) as exc:
        raise TibkiError(open3d_problem(needed_for, exc)) from None
    return open3d
