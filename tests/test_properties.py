"""Exact, recursive updates: order invariance, merges, K = 2 semantics equals occupancy."""
import numpy as np
import pytest

from conftest import assert_counts_close
from tibki import MapConfig
from tibki.sim.synthetic import drive


@pytest.fixture(scope="module")
def scans():
    return drive(scans=4, beams=8, azimuths=180)


def fused(make_map, config, scan_list, semantic=False):
    m = make_map(config)
    for points, labels, origin in scan_list:
        m.insert_scan(points, origin=origin, labels=labels if semantic else None)
    return m


def test_scan_order_does_not_matter(make_map, scans):
    cfg = MapConfig(max_range=20.0)
    forward = fused(make_map, cfg, scans).extract()
    backward = fused(make_map, cfg, scans[::-1]).extract()
    assert_counts_close(forward.keys, forward.counts, backward.keys, backward.counts, rtol=1e-5, atol=1e-5)


def test_merged_partial_maps_equal_one_map(make_map, scans):
    cfg = MapConfig(num_class=5, max_range=20.0)
    whole = fused(make_map, cfg, scans, semantic=True).extract()
    first = fused(make_map, cfg, scans[:2], semantic=True)
    second = fused(make_map, cfg, scans[2:], semantic=True)
    first.merge(second)
    merged = first.extract()
    assert len(merged) == len(whole)
    assert_counts_close(whole.keys, whole.counts, merged.keys, merged.counts, rtol=1e-5, atol=1e-5)
    assert first.scans_inserted == 4


def test_merge_refuses_other_grids(make_map):
    with pytest.raises(ValueError, match="resolution"):
        make_map(MapConfig()).merge(make_map(MapConfig(resolution=0.2)))
    with pytest.raises(ValueError, match="num_class"):
        make_map(MapConfig()).merge(make_map(MapConfig(num_class=5)))


def test_semantic_map_collapses_to_the_occupancy_map(make_map, scans):
    occupancy = fused(make_map, MapConfig(max_range=20.0), scans).extract()
    semantic = fused(make_map, MapConfig(num_class=5, max_range=20.0), scans, semantic=True).extract()
    collapsed = np.stack([semantic.counts[:, 0], semantic.counts[:, 1:].sum(axis=1)], axis=1)
    assert_counts_close(occupancy.keys, occupancy.counts, semantic.keys, collapsed, rtol=1e-5, atol=1e-5)


def test_semantic_k2_with_labels_is_the_occupancy_model(make_map, scans):
    plain = fused(make_map, MapConfig(max_range=20.0), scans).extract().sorted()
    labelled = make_map(MapConfig(max_range=20.0))
    for points, _, origin in scans:
        labelled.insert_scan(points, origin=origin, labels=np.ones(len(points), int))
    labelled = labelled.extract().sorted()
    np.testing.assert_array_equal(plain.keys, labelled.keys)
    np.testing.assert_allclose(plain.counts, labelled.counts, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(plain.state, labelled.state)
