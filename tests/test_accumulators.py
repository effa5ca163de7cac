"""One contract for every accumulator (torchmetrics' MetricTester in spirit).

For each accumulator of ``vatools.metrics`` and ``vatools.dpvo_bridge``: feeding it in random batches equals
one update with everything; shards of uneven size merged in any order equal the whole; ``state_dict`` survives
a JSON round trip and pickling, and updating after a reload continues where it left off; metadata (``name``,
``METRIC_INFO`` units and directions) is declared. A test enumerates the accumulator classes, so a new one
cannot be missed.
"""

from __future__ import annotations

import importlib
import inspect
import json
import pickle
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from vatools.dpvo_bridge.consistency import ConsistencyAccumulator
from vatools.metrics.frechet import GaussianStats
from vatools.metrics.pdms import PDMSAccumulator, PDMSResult
from vatools.metrics.planning import OpenLoopAccumulator

T, A = 6, 5


@dataclass
class Case:
    """An accumulator under test: how to make one, items to feed, how to feed a list of them, its result."""

    name: str
    make: Callable[[], Any]
    items: Callable[[np.random.Generator], list]
    feed: Callable[[Any, list], None]
    result: Callable[[Any], Any]
    exact: bool = True


# ----------------------------------------------------------------------------------------------- planning
def _planning_items(rng):
    out = []
    for _ in range(60):
        t = np.arange(1, T + 1) * 0.5
        gt = np.stack([rng.uniform(2, 10) * t, rng.normal(0, 0.3) * t], -1)
        pred = gt + np.cumsum(rng.normal(0, 0.4, (T, 2)), axis=0)
        valid = np.arange(T) < rng.integers(3, T + 1)      # some futures end early
        cat = np.array(["vehicle.car", "human.pedestrian.adult"], dtype=object)[rng.integers(0, 2, A)]
        xy = np.stack([rng.uniform(0, 30, A), rng.uniform(-3, 3, A)], -1)
        out.append((pred, gt, valid, xy, rng.normal(0, 0.2, A), cat))
    return out


def _planning_feed(acc, items):
    pred, gt, valid, xy, yaw, cat = (np.stack(x) for x in zip(*items, strict=True))
    agents = {"xy": np.repeat(xy[:, :, None], T + 1, 2), "yaw": np.repeat(yaw[:, :, None], T + 1, 2),
              "size": np.broadcast_to([4.5, 1.9], (len(items), A, 2)), "category": cat,
              "valid": np.ones((len(items), A, T + 1), bool)}
    acc.update(pred, gt, valid, agents)


def _planning_result(acc):
    out = acc.compute()
    return {k: v for k, v in out.items() if k != "reported_as"}


# ----------------------------------------------------------------------------------------------- others
def _consistency_items(rng):
    items = []
    for _ in range(40):
        ref = np.cumsum(rng.uniform(0.5, 2, (8, 2)) * [1, 0.2], axis=0)
        if rng.random() < 0.1:
            ref[:] = 0.0                                   # stationary reference: flagged and excluded
        items.append((ref * rng.uniform(0.3, 3) + rng.normal(0, 0.1, (8, 2)), ref))
    return items


def _consistency_feed(acc, items):
    vo, ref = (np.stack(x) for x in zip(*items, strict=True))
    acc.update(vo, ref)


def _pdms_items(rng):
    cols = ("no_at_fault_collisions", "drivable_area_compliance", "ego_progress", "time_to_collision_within_bound",
            "comfort", "driving_direction_compliance", "score")
    return [PDMSResult(f"t{i}", valid=False, error="boom") if rng.random() < 0.1 else
            PDMSResult(f"t{i}", **{c: float(rng.choice([0.0, 0.5, 1.0])) if c != "ego_progress" else rng.random()
                                   for c in cols}) for i in range(50)]


def _stats_result(acc):
    out = (acc.n, acc.mean, acc.m2)
    if not acc.keep_features:
        return out
    rows = acc.features   # kept in merge order: compare them as a set
    return (*out, rows[np.lexsort(rows.T[::-1])])


CASES = [
    Case("OpenLoopAccumulator[vatools]", lambda: OpenLoopAccumulator("vatools"), _planning_items, _planning_feed,
         _planning_result),
    Case("OpenLoopAccumulator[uniad_legacy]", lambda: OpenLoopAccumulator("uniad_legacy"), _planning_items,
         _planning_feed, _planning_result),
    Case("ConsistencyAccumulator", lambda: ConsistencyAccumulator("sim2"), _consistency_items, _consistency_feed,
         lambda acc: (acc.compute(), acc.count, acc.excluded)),
    Case("PDMSAccumulator", lambda: PDMSAccumulator(), _pdms_items, lambda acc, items: acc.update(items),
         lambda acc: acc.compute()),
    Case("GaussianStats", lambda: GaussianStats(protocol={"name": "fid_clean", "version": 1, "weights_sha256": "ab"}),
         lambda rng: list(rng.normal(size=(64, 6)) * [1, 2, 3, 4, 5, 6] + 10),
         lambda acc, items: acc.update(np.stack(items)), _stats_result, exact=False),
    Case("GaussianStats[keep_features]", lambda: GaussianStats(keep_features=True),
         lambda rng: list(rng.normal(size=(40, 3))), lambda acc, items: acc.update(np.stack(items)), _stats_result,
         exact=False),
]


def _equal(a, b, exact: bool) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k], exact) for k in a)
    if isinstance(a, (tuple, list)) and not isinstance(a, str):
        return len(a) == len(b) and all(_equal(x, y, exact) for x, y in zip(a, b, strict=True))
    if isinstance(a, (np.ndarray, float, np.floating)):
        a, b = np.asarray(a, float), np.asarray(b, float)
        if exact:
            return a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
        return a.shape == b.shape and np.allclose(a, b, rtol=1e-12, atol=1e-12, equal_nan=True)
    return a == b


def _cuts(rng, n: int, k: int) -> list[tuple[int, int]]:
    points = sorted(rng.choice(np.arange(1, n), size=k - 1, replace=False).tolist())
    edges = [0, *points, n]
    return list(zip(edges, edges[1:], strict=False))


def _fed(case: Case, items) -> Any:
    acc = case.make()
    case.feed(acc, items)
    return acc


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_batched_equals_one_shot(case):
    rng = np.random.default_rng(0)
    items = case.items(rng)
    whole = case.result(_fed(case, items))
    for trial in range(3):
        acc = case.make()
        for a, b in _cuts(np.random.default_rng(trial), len(items), 2 + trial * 2):
            case.feed(acc, items[a:b])
        assert _equal(case.result(acc), whole, case.exact), f"split {trial}"


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_uneven_shards_merge_in_any_order(case):
    rng = np.random.default_rng(1)
    items = case.items(rng)
    whole = case.result(_fed(case, items))
    shards = [_fed(case, items[a:b]) for a, b in _cuts(rng, len(items), 5)]
    for order in (range(5), reversed(range(5)), rng.permutation(5)):
        total = case.make()
        for i in order:
            total.merge(shards[i])
        # exact accumulators are bit-identical; float ones (GaussianStats) equal to round-off
        assert _equal(case.result(total), whole, case.exact)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_state_dict_survives_json_and_pickle_and_keeps_accumulating(case):
    rng = np.random.default_rng(2)
    items = case.items(rng)
    half = len(items) // 2
    first = _fed(case, items[:half])
    text = json.dumps(first.state_dict(), default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
    restored = case.make()
    restored.load_state_dict(json.loads(text))
    assert _equal(case.result(restored), case.result(first), case.exact)
    unpickled = pickle.loads(pickle.dumps(first))
    assert _equal(case.result(unpickled), case.result(first), True)
    for acc in (restored, unpickled):
        case.feed(acc, items[half:])
        assert _equal(case.result(acc), case.result(_fed(case, items)), case.exact)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_metadata_is_declared(case):
    acc = case.make()
    assert isinstance(acc.name, str) and acc.name
    assert acc.METRIC_INFO and all(isinstance(hib, bool) and (unit is None or isinstance(unit, str))
                                   for unit, hib in acc.METRIC_INFO.values())


def test_every_accumulator_class_is_under_the_contract():
    found = set()
    for package in ("vatools.metrics", "vatools.dpvo_bridge"):
        root = importlib.import_module(package)
        for info in pkgutil.walk_packages(root.__path__, prefix=f"{package}."):
            module = importlib.import_module(info.name)
            for _, cls in inspect.getmembers(module, inspect.isclass):
                if cls.__module__ == module.__name__ and all(hasattr(cls, m) for m in (
                        "update", "merge", "state_dict", "load_state_dict")):
                    found.add(cls.__name__)
    covered = {c.name.split("[")[0] for c in CASES}
    assert found == covered, f"accumulators without a contract case: {sorted(found - covered)}"
