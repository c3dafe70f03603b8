"""Taichi start-up: tibki never calls ti.init behind the host's back."""
import os

import taichi as ti


def taichi_initialized() -> bool:
    """True when the host program has already called ti.init."""
    return ti.lang.impl.get_runtime().prog is not None


def require_taichi(before: str = "creating a map") -> None:
    """Raise a clear error when Taichi has not been initialised (`before`: what needs it)."""
    if not taichi_initialized():
        raise RuntimeError(f"Taichi is not initialised: call ti.init(arch=...) or tibki.init() before {before}")


def init(arch: str = "cpu", threads: int = 0, **kwargs) -> None:
    """Convenience for scripts: ti.init on `arch` ('cpu', 'cuda', 'vulkan', 'metal', 'opengl', 'gpu').

    Refuses to run a second time in a process, since a second ti.init invalidates every
    existing field. threads > 0 limits the CPU backend's threads. OpenGL without a display gets
    EGL_PLATFORM=surfaceless (Mesa's EGL segfaults in Taichi's start-up otherwise).
    """
    if taichi_initialized():
        raise RuntimeError("Taichi is already initialised; a second ti.init would invalidate "
                           "existing fields")
    archs = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan, "metal": ti.metal, "gpu": ti.gpu,
             "opengl": ti.opengl}
    if arch not in archs:
        raise ValueError(f"unknown arch {arch!r}; choose one of {sorted(archs)}")
    if threads > 0:
        kwargs.setdefault("cpu_max_num_threads", threads)
    # "gpu" tries OpenGL too, after CUDA and Vulkan
    if arch in ("opengl", "gpu") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("EGL_PLATFORM", "surfaceless")  # Mesa's EGL without a display; else a crash
    ti.init(arch=archs[arch], **kwargs)


def pointer_snodes_supported() -> bool:
    """Whether the initialised backend has pointer SNodes (CPU and CUDA; not Vulkan, Metal, OpenGL)."""
    require_taichi()
    from ..kernels.grid import pointer_snodes_supported as backend_has_pointers
    return backend_has_pointers()


def cpu_threads() -> int:
    """Threads of the initialised CPU backend (cpu_max_num_threads)."""
    require_taichi()
    return int(ti.lang.impl.current_cfg().cpu_max_num_threads)


def running_arch() -> str:
    """The backend Taichi actually runs on, by tibki's names: 'cpu' (x64 or arm64), 'cuda', 'vulkan',
    'metal', 'opengl', …. Taichi falls back to the CPU without an error when a backend is missing."""
    require_taichi()
    arch = ti.lang.impl.current_cfg().arch
    return "cpu" if arch in (ti.x64, ti.arm64) else arch.name


def grid_budget():
    """The kernels' GridBudget from the environment: TIBKI_MAX_TREES (pointer trees in a process,
    default 12), TIBKI_DENSE_BYTES (bytes of one dense window or hashed pool, default half the physical memory, at least 2 GiB) and
    TIBKI_POINTER_BYTES (Taichi's pointer memory in a process on the CPU, default 1.875 GiB)."""
    from ..kernels.grid import DEFAULT_BUDGET, GridBudget

    return GridBudget(max_trees=int(os.environ.get("TIBKI_MAX_TREES", DEFAULT_BUDGET.max_trees)),
                      dense_bytes=int(float(os.environ.get("TIBKI_DENSE_BYTES", DEFAULT_BUDGET.dense_bytes))),
                      pointer_bytes=int(float(os.environ.get("TIBKI_POINTER_BYTES", DEFAULT_BUDGET.pointer_bytes))))


def budget_hint(exc: Exception) -> str:
    """A grid's budget error with the environment variable that sets the budget."""
    name = "TIBKI_MAX_TREES" if isinstance(exc, RuntimeError) else "TIBKI_DENSE_BYTES"
    value = grid_budget().max_trees if name == "TIBKI_MAX_TREES" else grid_budget().dense_bytes
    return f"{exc} ({name}={value} sets this budget)"


BACKENDS = ("cpu", "cuda", "vulkan", "metal", "opengl", "gpu", "auto")


def start_backend(arch: str, threads: int = 0) -> tuple:
    """(backend that runs, a note or None): Taichi started on `arch` unless the host program already
    started it (then its backend). Taichi falls back to the CPU without an error when a backend is
    missing: a named backend that does not start is refused (TibkiError); "auto" takes CUDA where
    it starts and the CPU otherwise, with a note."""
    from .errors import TibkiError

    if arch not in BACKENDS:
        raise TibkiError(f"--arch must be one of {', '.join(BACKENDS)}, got {arch!r}")
    if taichi_initialized():
        return running_arch(), None
    init("cuda" if arch == "auto" else arch, threads=threads)
    running = running_arch()
    if arch == "auto":
        return running, ("--arch auto: CUDA did not start here; running on the CPU" if running == "cpu" else None)
    if running != arch and not (arch == "gpu" and running != "cpu"):
        raise TibkiError(f"--arch {arch}: Taichi could not start {arch} here and fell back to {running}; "
                         f"pass --arch auto to accept that, or --arch {running}")
    return running, None
