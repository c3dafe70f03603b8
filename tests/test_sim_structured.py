"""Against the original BGKOctoMap on its own data set (skipped without ../shared)."""
import csv
import gzip

import numpy as np

from conftest import require_data, require_reference
from tibki import FREE, OCCUPIED, UNKNOWN, preset
from tibki.readers import PcdFolder

STATES = {"FREE": FREE, "OCCUPIED": OCCUPIED, "UNKNOWN": UNKNOWN}


def read_scan(index):
    scan = PcdFolder.read(require_data("sim_structured", f"sim_structured_{index}.pcd"))
    return scan.points, scan.origin


def read_csv(path):
    with gzip.open(path, "rt") as handle:
        rows = list(csv.reader(handle))
    return rows[0], rows[1:]


def sort_rows(a):
    return a[np.lexsort(np.round(a, 3).T[::-1])]


def test_scan1_training_set_matches_the_reference(make_map):
    _, rows = read_csv(require_reference("la3dm", "sim_structured_train_scan1.csv.gz"))
    reference = np.array([[float(v) for v in r] for r in rows])
    points, origin = read_scan(1)
    train = make_map(preset("la3dm_sim_structured")).training_from_scan(points, origin=origin)
    assert train.stats.hits == 1720 and train.stats.free == 3826
    for label in (1, 0):
        mine = sort_rows(train.points[train.labels == label].astype(np.float64))
        theirs = sort_rows(reference[reference[:, 3] == label, :3])
        np.testing.assert_allclose(mine, theirs, atol=1e-4)


def test_map_states_agree_with_the_reference(make_map):
    header, rows = read_csv(require_reference("la3dm", "sim_structured_map.csv.gz"))
    m = make_map(preset("la3dm_sim_structured"))
    for index in range(1, 13):
        points, origin = read_scan(index)
        m.insert_scan(points, origin=origin)
    col = {name: i for i, name in enumerate(header)}
    cells = [r for r in rows if abs(float(r[col["size"]]) - 0.1) < 1e-6]
    centres = np.array([[float(r[col[a]]) for a in "xyz"] for r in cells], np.float32)
    expected = np.array([STATES[r[col["state"]]] for r in cells])
    result = m.query(centres)
    agreement = np.mean(result.state == expected)
    assert agreement >= 0.98, f"state agreement {agreement:.4f}"
