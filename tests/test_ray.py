"""Scale-out (metacal/backend.py): sharded data generation gives identical datasets on one
process, local processes and a local Ray (``ray.init(num_cpus=2)``)."""

from __future__ import annotations

import numpy as np
import pytest

from metacal import MetacalError
from metacal.backend import map_shards
from metacal.sim import datagen

CFG = datagen.preset_config("meta-learn", rollouts=4, seed=5, duration=(0.6, 1.0))


def _same(a: dict, b: dict) -> bool:
    return set(a) == set(b) and all(
        np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f") for k in a)


@pytest.fixture(scope="module")
def serial():
    shards = datagen.shard_configs(CFG, 2)
    return datagen.merge_shards(CFG, map_shards(datagen.generate, shards))


def test_shards_split_rollouts_and_keep_seed():
    shards = datagen.shard_configs(CFG, 3)
    assert [s.rollouts for s in shards] == [2, 1, 1]
    assert shards[0].seed == CFG.seed and len({s.seed for s in shards}) == 3
    assert datagen.merge_shards(CFG, [datagen.generate(CFG)])["p"].shape[0] == 4
    with pytest.raises(MetacalError):
        datagen.shard_configs(CFG, 5)


def test_one_shard_is_the_unsharded_run():
    one = map_shards(datagen.generate, datagen.shard_configs(CFG, 1))
    assert _same(datagen.merge_shards(CFG, one), datagen.generate(CFG))


@pytest.mark.slow
def test_local_processes_equal_serial(serial):
    shards = datagen.shard_configs(CFG, 2)
    par = datagen.merge_shards(CFG, map_shards(datagen.generate, shards, workers=2))
    assert _same(par, serial)


@pytest.mark.slow
def test_ray_equals_local(serial):
    ray = pytest.importorskip("ray")  # the optional [ray] extra
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        shards = datagen.shard_configs(CFG, 2)
        out = datagen.merge_shards(CFG, map_shards(datagen.generate, shards, backend="ray",
                                                   workers=2))
    finally:
        ray.shutdown()
    assert _same(out, serial)


def test_backend_bad_input_one_line():
    with pytest.raises(MetacalError, match="needs --backend ray"):
        map_shards(abs, [1], address="10.0.0.1:6379")
    with pytest.raises(MetacalError, match="unknown backend"):
        map_shards(abs, [1], backend="dask")
    assert map_shards(abs, [-1, -2]) == [1, 2]
