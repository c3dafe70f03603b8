"""Against the original semantic BKI on its authors' own annotated scans (skipped without ../shared)."""
import csv
import gzip

import numpy as np

from conftest import require_data, require_reference
from original_configs import SBKI_DATASET, SBKI_METHOD, write_config
from tibki.io.config_files import layer_configs
from tibki.kernels.keys import pack_keys
from tibki.readers import PcdFolder


def read_reference(path):
    """Keys (M, 3), predicted class and state of the reference map's leaves."""
    with gzip.open(path, "rt") as handle:
        rows = list(csv.DictReader(handle))
    xyz = np.array([[float(r["x"]), float(r["y"]), float(r["z"])] for r in rows])
    return (np.floor(xyz / 0.1).astype(np.int64), np.array([int(r["pred"]) for r in rows]),
            np.array([int(r["state"]) for r in rows]))


def test_class_agreement_with_the_original_semantic_bki_map(make_map, tmp_path):
    """With the authors' two parameter files, the class of each voxel (its class where occupied, else 0)
    agrees with the original's on ≥ 97 % of the voxels both maps observed; the rest is the original's
    kernel cut to a block and its face neighbours."""
    folder = require_data("sim_unstructured_annotated")
    layered = layer_configs([write_config(tmp_path, "semantic_bki.yaml", SBKI_METHOD),
                             write_config(tmp_path, "sim_unstructured_annotated.yaml", SBKI_DATASET)])
    reader = PcdFolder(folder)
    assert len(reader) == 12
    m = make_map(layered.config)
    for scan in reader:
        assert scan.labels is not None and set(np.unique(scan.labels)) <= {1, 2, 3}
        scan.insert_into(m)
    table = m.extract()
    keys, pred, state = read_reference(require_reference("sbki", "sim_unstructured_annotated_bki_map.csv.gz"))
    common, theirs, mine = np.intersect1d(pack_keys(keys), pack_keys(table.keys.astype(np.int64)),
                                          return_indices=True)
    assert len(common) > 0.9 * len(table)
    classes = np.where(table.state[mine] == 1, table.label[mine], 0)
    assert np.mean(classes == pred[theirs]) >= 0.97
    assert np.mean(table.state[mine] == state[theirs]) >= 0.97
