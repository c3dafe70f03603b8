"""The map-model seam (tibki/models): a model registered in MODELS gets its hooks in order with the
map's narrow host view, its added points go into the scan's scatter exactly, and its state goes
through a map file; models combine, and a map with any of them refuses to merge."""
import numpy as np
import pytest

import tibki.models as models
from conftest import assert_counts_close
from tibki import MapConfig
from tibki.models import Clamping, Forgetting, MapModel, ModelHost, SceneFlow, enabled_models, scan_inputs


class Echo(MapModel):
    """Adds one point of class 1 at the scan's first hit, one metre up; records what it is called with."""

    calls = []
    merges = True

    @classmethod
    def enabled(cls, config) -> bool:
        return config.num_class == 3

    def before_scan(self, time):
        Echo.calls.append(("before", time, isinstance(self.host, ModelHost)))

    def added_training(self):
        Echo.calls.append(("added",))
        return self.point, np.ones(1, np.int32)

    def after_scatter(self, training):
        Echo.calls.append(("after", len(training.points)))

    def state(self):
        return {"echo_scans": np.array(len([c for c in Echo.calls if c[0] == "after"]))}

    def restore(self, arrays):
        Echo.calls.append(("restore", int(arrays["echo_scans"])))


def test_a_registered_model_runs_its_hooks_in_order_and_its_points_are_scattered(make_map, monkeypatch, rng, tmp_path):
    monkeypatch.setattr(models, "MODELS", models.MODELS + (Echo,))
    Echo.calls = []
    config = MapConfig(num_class=3, resolution=0.2, ell=0.4)
    m = make_map(config)
    hits = rng.uniform(-2, 2, (300, 3)).astype(np.float32)
    labels = rng.integers(1, 3, 300)
    Echo.point = (hits[:1] + np.float32([0, 0, 1])).astype(np.float32)  # local = world here (origin 0)
    training = m.training_from_scan(hits, origin=[0, 0, 0], labels=labels)
    m.insert_scan(hits, origin=[0, 0, 0], labels=labels, time=5.0)
    assert [c[0] for c in Echo.calls] == ["before", "added", "after"]
    assert Echo.calls[0] == ("before", 5.0, True) and Echo.calls[2] == ("after", len(training.points))
    monkeypatch.setattr(models, "MODELS", models.MODELS[:-1])  # the same map without the model
    plain_map = make_map(config)
    plain_map.insert_training(np.concatenate([training.points, Echo.point]),
                              np.concatenate([training.labels, [1]]))
    mine, theirs = m.extract(), plain_map.extract()
    assert assert_counts_close(theirs.keys, theirs.counts, mine.keys, mine.counts, rtol=1e-6, atol=1e-6) > 0
    monkeypatch.setattr(models, "MODELS", models.MODELS + (Echo,))
    m.save(tmp_path / "echo.npz")
    loaded = type(m).load(tmp_path / "echo.npz")
    try:
        assert Echo.calls[-1] == ("restore", 1)
    finally:
        loaded.destroy()


def test_models_are_enabled_by_their_fields_and_say_what_scans_need():
    assert enabled_models(MapConfig()) == [] and scan_inputs(MapConfig()) == frozenset()
    both = MapConfig(forget_half_life=3.0, forget_unit="seconds", max_mass=5.0)
    assert enabled_models(both) == [Forgetting, Clamping] and scan_inputs(both) == {"time"}
    dbki = MapConfig(num_class=3, spatiotemporal=True, moving_classes=[2], max_mass=5.0)
    assert enabled_models(dbki) == [SceneFlow, Clamping] and scan_inputs(dbki) == {"flow"}
    assert scan_inputs(MapConfig(forget_half_life=3.0)) == frozenset()  # per scan: no times needed


def test_forgetting_and_clamping_combine_in_hook_order(make_map):
    """Forgetting scales before the scan, clamping caps after it. A voxel that gets counts c from each
    of two equal scans holds, with half-life 1 scan, 0.5·c + c = 1.5·c, and clamped at 1.2·Σc it holds
    1.2·c (scaled together); were the order otherwise it would hold 1.5·c or 0.6·c + c."""
    scan = dict(points=np.array([[0.25, 0.25, 0.25], [1.25, 0.25, 0.25]], np.float32), origin=[0.25, 0.25, 3.25])
    plain = make_map(MapConfig(resolution=0.5, ell=1.0))
    plain.insert_scan(**scan)
    table = plain.extract()
    target = np.all(table.keys == [0, 0, 0], axis=1)
    c = table.counts[target][0]
    cap = 1.2 * float(c.sum())
    combined = make_map(MapConfig(resolution=0.5, ell=1.0, forget_half_life=1.0, max_mass=cap))
    for _ in range(2):
        combined.insert_scan(**scan)
    table = combined.extract()
    np.testing.assert_allclose(table.counts[np.all(table.keys == [0, 0, 0], axis=1)][0], 1.2 * c, rtol=1e-5)
    forgetting = make_map(MapConfig(resolution=0.5, ell=1.0, forget_half_life=1.0))
    for _ in range(2):
        forgetting.insert_scan(**scan)
    table = forgetting.extract()
    np.testing.assert_allclose(table.counts[np.all(table.keys == [0, 0, 0], axis=1)][0], 1.5 * c, rtol=1e-5)


def test_a_map_with_a_model_refuses_to_merge(make_map):
    plain, forgetting = make_map(MapConfig()), make_map(MapConfig(forget_half_life=2.0))
    with pytest.raises(ValueError, match="temporal model"):
        plain.merge(forgetting)
