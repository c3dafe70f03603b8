"""Figures of a comparison: ROC curves, and horizontal slices of occupancy and variance."""
import numpy as np

from ..io.fileio import atomic_write


def _save(figure, path) -> None:
    import io

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    atomic_write(path, lambda handle: handle.write(buffer.getvalue()))


def roc_figure(results: dict, path, title: str = "") -> None:
    """ROC curve of every map in compare_maps results, AUC in the legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(4.8, 4.4))
    for name, metrics in results.items():
        if name == "voxels":
            continue
        fpr, tpr = metrics["roc"]
        axes.plot(fpr, tpr, label=f"{name} (AUC {metrics['auc']:.3f})")
    axes.plot([0, 1], [0, 1], color="0.7", linestyle=":")
    axes.set(xlabel="false positive rate", ylabel="true positive rate", xlim=(0, 1), ylim=(0, 1),
             title=title or f"occupancy ROC on {results['voxels']['scored']:,} scored voxels")
    axes.legend(loc="lower right", fontsize=8)
    _save(figure, path)
    plt.close(figure)


def slice_image(keys, values, z_key: int, lo, hi) -> np.ndarray:
    """(ny, nx) image of `values` at voxels of height key z_key within xy key bounds [lo, hi); NaN elsewhere."""
    keys = np.asarray(keys)
    image = np.full((hi[1] - lo[1], hi[0] - lo[0]), np.nan)
    pick = (keys[:, 2] == z_key) & np.all(keys[:, :2] >= lo, axis=1) & np.all(keys[:, :2] < hi, axis=1)
    image[keys[pick, 1] - lo[1], keys[pick, 0] - lo[0]] = np.asarray(values)[pick]
    return image


def slices_figure(panels: list, path, resolution: float, height: float, lo, hi, label: str, cmap: str,
                  where: str = "") -> None:
    """Side-by-side horizontal slices at `height` metres: panels = [(title, keys, values)]. where: what
    the colour bar says of the slice (default "at z = HEIGHT m")."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    z_key = int(np.floor(height / resolution))
    figure, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 3.8), squeeze=False)
    extent = (lo[0] * resolution, hi[0] * resolution, lo[1] * resolution, hi[1] * resolution)
    finite = [np.asarray(v)[np.isfinite(v)] for _, _, v in panels]
    vmax = max([float(f.max()) for f in finite if len(f)] + [1e-12]) if cmap != "RdYlGn_r" else 1.0
    for ax, (title, keys, values) in zip(axes[0], panels):
        image = slice_image(keys, values, z_key, lo, hi)
        shown = ax.imshow(image, origin="lower", extent=extent, cmap=cmap, vmin=0.0, vmax=vmax,
                          interpolation="nearest")
        ax.set_facecolor("0.85")
        ax.set(title=title, xlabel="x (m)")
    axes[0][0].set_ylabel("y (m)")
    figure.colorbar(shown, ax=axes[0].tolist(), shrink=0.8, label=f"{label} {where or f'at z = {height:.2f} m'} (grey: unobserved)")
    _save(figure, path)
    plt.close(figure)


def occupied_columns(keys, state, z_lo: int, z_hi: int):
    """(keys at height z_lo, value) per (x, y) column of the voxels with z keys in [z_lo, z_hi]: 1 where
    one of them is OCCUPIED, else 0 where one is FREE; columns with neither are left out."""
    from ..kernels.keys import pack_keys, unpack_keys
    from .compare import union_of
    from .metrics import FREE, OCCUPIED

    keys, state = np.asarray(keys), np.asarray(state)
    pick = (keys[:, 2] >= z_lo) & (keys[:, 2] <= z_hi) & ((state == OCCUPIED) | (state == FREE))
    columns = pack_keys(keys[pick, :2])
    occupied = union_of([columns[state[pick] == OCCUPIED]])
    seen = union_of([columns])
    value = np.zeros(len(seen))
    value[np.searchsorted(seen, occupied)] = 1.0
    flat = unpack_keys(seen, 2)
    return np.column_stack([flat, np.full(len(flat), z_lo)]), value
