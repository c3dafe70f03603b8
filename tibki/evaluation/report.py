"""Text tables of evaluation results."""

COLUMNS = (("auc", "AUC", "{:.3f}"), ("auc_common", "AUC∩", "{:.3f}"), ("occupied_precision", "occ P", "{:.3f}"), ("occupied_recall", "occ R", "{:.3f}"),
           ("free_precision", "free P", "{:.3f}"), ("free_recall", "free R", "{:.3f}"),
           ("coverage", "cover", "{:.3f}"), ("miou", "mIoU", "{:.3f}"), ("occupied_voxels", "occupied", "{:,}"),
           ("seconds_fuse", "fuse s", "{:.2f}"))


def metrics_table(results: dict, points: int = 0) -> str:
    """The comparison as a fixed-width text table (one row per map)."""
    names = [name for name in results if name != "voxels"]
    first = max([18] + [len(name) + 2 for name in names])  # long map names are not cut
    rows = [f"{'map':<{first}}" + "".join(f"{title:>10}" for _, title, _ in COLUMNS)
            + (f"{'M pts/s':>9}" if points else "")]
    for name in names:
        metrics = results[name]
        cells = [_cell(metrics.get(key), fmt, "–") for key, _, fmt in COLUMNS]
        rate = f"{points / max(metrics['seconds_fuse'], 1e-9) / 1e6:>9.2f}" if points else ""
        rows.append(f"{name:<{first}}" + "".join(f"{c:>10}" for c in cells) + rate)
    voxels = results["voxels"]
    rows.append(f"scored on {voxels['scored']:,} voxels ({voxels['occupied']:,} occupied, {voxels['free']:,} free "
                f"by truth) of the {voxels['union']:,} that any map observed; voxels a map lacks score p = 0.5; "
                f"AUC∩ on the {voxels['common']:,} that every map observed")
    return "\n".join(rows)


def points_table(results: dict) -> str:
    """SemanticKITTI point-protocol results: one row per class (IoU of each map, n/a where the class is
    in neither truth nor prediction), then mIoU and accuracy."""
    maps = [name for name, metrics in results.items() if isinstance(metrics, dict)]
    width = max([len(n) + 3 for n in results["classes"]] + [len("mIoU (classes present)")]) + 2
    columns = {m: max(16, len(m) + 2) for m in maps}  # a map's full name heads its column
    rows = [f"SemanticKITTI protocol on {results['points']:,} labelled points of {results['scans']:,} scan"
            f"{'s' if results['scans'] != 1 else ''} (truth class 0 ignored; a voxel not occupied predicts 0)",
            f"{'class':<{width}}{'points':>12}" + "".join(f"{m:>{columns[m]}}" for m in maps)]
    for c, name in enumerate(results["classes"]):
        if c == 0:
            continue
        cells = "".join(f"{_cell(results[m]['iou'][c]):>{columns[m]}}" for m in maps)
        rows.append(f"{f'{c:>2} {name}':<{width}}{results['truth_points'][c]:>12,}" + cells)
    for key, title in (("miou", "mIoU (classes present)"), ("accuracy", "accuracy")):
        rows.append(f"{title:<{width}}{'':>12}" + "".join(f"{_cell(results[m][key]):>{columns[m]}}" for m in maps))
    return "\n".join(rows)


def _cell(value, fmt: str = "{:.3f}", undefined: str = "n/a") -> str:
    """value in fmt; `undefined` for None (evaluate_files' NaN) or NaN."""
    return undefined if value is None or value != value else fmt.format(value)


def format_results(results: dict) -> str:
    """Either table, by the kind of results."""
    return points_table(results) if results.get("protocol") == "semantickitti" else metrics_table(results)


DYNAMIC_COLUMNS = (("ghosts", "ghosts", "{:,}"), ("ghosts_removed", "removed", "{:.1%}"),
                   ("moving_iou", "moving IoU", "{:.3f}"), ("static_auc", "static AUC", "{:.3f}"),
                   ("static_iou", "static IoU", "{:.3f}"), ("static_miou", "static mIoU", "{:.3f}"),
                   ("seconds_fuse", "fuse s", "{:.2f}"))


def dynamic_table(results: dict, baseline: str = "bki") -> str:
    """score_dynamic results as a fixed-width text table (one row per map; skipped maps say why);
    ghosts_removed is against the map named `baseline`."""
    width = 13
    rows = [f"{'map':<12}" + "".join(f"{title:>{width}}" for _, title, _ in DYNAMIC_COLUMNS)]
    for name, metrics in results.items():
        if not isinstance(metrics, dict) or name in ("voxels", "static_scene"):
            continue
        if "skipped" in metrics:
            rows.append(f"{name:<12}  {metrics['skipped']}")
            continue
        cells = [fmt.format(metrics[key]) if metrics.get(key) == metrics.get(key) else "–"   # NaN: –
                 for key, _, fmt in DYNAMIC_COLUMNS]
        rows.append(f"{name:<12}" + "".join(f"{c:>{width}}" for c in cells))
    voxels = results["voxels"]
    rows.append(f"at t = {results['time']:g} s on the {voxels['union']:,} voxels any map holds: ghosts are voxels "
                f"called occupied where a moving object was and is no more ({voxels['swept_free']:,} such voxels); "
                f"removed: the share of {baseline}'s ghosts gone; moving IoU on the {voxels['moving_now']:,} voxels the "
                f"moving objects fill now; static: the {voxels['static_scored']:,} scored voxels no moving object "
                f"came near")
    return "\n".join(rows)
