"""The examples run end to end (small sizes) and their maps make sense."""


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


def test_station_keeping_settles(capsys):
    table = load("station_keeping").main(["--counts", "1,4,8", "--beams", "12", "--azimuths", "256"])
    occupied = {n: table["tibki"][n][0] for n in (1, 4, 8)}
    auc = {n: table["tibki"][n][1] for n in (1, 4, 8)}
    assert abs(occupied[8] - occupied[4]) < 0.15 * occupied[8]   # repeated views do not keep growing the map
    assert auc[8] >= auc[4] - 0.01 and auc[8] > table["counting"][8][1]
    assert "tibki AUC" in capsys.readouterr().out


def test_taichi_robot_reads_the_map_from_its_own_kernels():
    row = load("taichi_robot").main(["--steps", "3", "--particles", "3000", "--azimuths", "256"])
    assert row["stopped"] > 0 and row["moved"] > 0          # particles met occupied voxels, others flew on
    assert row["beams_hit"] > 50 and row["median_error_m"] < 0.3   # the virtual LiDAR sees the walls the map holds
