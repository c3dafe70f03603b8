"""The examples run end to end (small sizes) and their maps make sense."""

import pytest

from conftest import load_script, require_data

def load(name):
    return load_script("examples", name)


def test_fuse_room(tmp_path, capsys):
    load("fuse_room").main(["-o", str(tmp_path), "--scans", "2"])
    out = capsys.readouterr().out
    assert {"occupancy.npz", "semantic.npz", "counting.npz"} <= {p.name for p in tmp_path.iterdir()}
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.split()[:1] in
            (["occupancy"], ["semantic"], ["counting"])}
    for name, row in rows.items():
        wall_p, air_p = float(row[-2]), float(row[-1])
        assert wall_p > 0.6 and air_p < 0.2, name  # walls read occupied, open air free


def test_intel_mapping_lecture(tmp_path, capsys):
    log = require_data("intel", "intel-corrected.log.gz")
    assert load("intel_mapping_lecture").main([str(log), "-o", str(tmp_path), "--scans", "60"]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    assert names == {"csm_0.135.png", "bki_0.135.png", "bki_0.27.png", "bki_0.5.png"}
    assert "occupied" in capsys.readouterr().out
