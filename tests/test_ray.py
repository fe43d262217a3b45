"""Scale-out (metacal/backend.py, metacal/bench/distributed.py): sharded data generation
and sharded benchmark batches (tuning and evaluation runs) give identical results on one
process, local processes and a local Ray (``ray.init(num_cpus=2)``)."""

from __future__ import annotations

import numpy as np
import pytest

from metacal import MetacalError
from metacal.backend import map_shards, session
from metacal.bench import common, distributed
from metacal.bench.table1 import Table1Runner, run_table1
from metacal.sim import datagen
from metacal.symbolic.gains import DEFAULT_GAINS
from metacal.symbolic.params import preset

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


@pytest.fixture(scope="module")
def ray_up():
    """One local Ray (2 CPUs) for the module's Ray tests."""
    pytest.importorskip("ray")  # the optional [ray] extra
    with session("ray", 2):
        yield dict(backend="ray", workers=2, address=None)


@pytest.mark.slow
def test_ray_equals_local(serial, ray_up):
    shards = datagen.shard_configs(CFG, 2)
    out = datagen.merge_shards(CFG, map_shards(datagen.generate, shards, backend="ray",
                                               workers=2))
    assert _same(out, serial)


P = preset("paper")


def _logs_equal(a, b) -> bool:
    """Every log array bit for bit (the sensors' NaNs included)."""
    return set(a.arrays) == set(b.arrays) and all(
        np.array_equal(a[k], b[k], equal_nan=True) for k in a.arrays)


def test_batch_split_by_seed_is_the_batch_in_one_piece():
    """Rollouts grouped by seed, cut into shards, run apart and put back in order: bit for
    bit the batch run in one piece (the seeds out of order and repeated, two gain sets)."""
    runner = Table1Runner(P, "imu", 0.3, "dfbc")
    models = common.Models.load(P)
    g = [DEFAULT_GAINS, DEFAULT_GAINS.with_values(L=8.0)]
    gains, seeds = [g[0], g[1], g[1], g[0]], [3, 1, 3, 2]
    index = distributed.split_by_seed(seeds, 2)
    assert [i.tolist() for i in index] == [[0, 1, 2], [3]]   # seeds 3, 1 | 2
    assert sorted(np.concatenate(index).tolist()) == [0, 1, 2, 3]
    est = models.make_estimator("do", g[0], "imu")
    whole = runner(est, gains, seeds, feedforward=True)
    shards = [distributed.Shard(runner.recipe, "do", P, "imu", models.model_dir,
                                models.drag_dir, [gains[i] for i in idx],
                                [seeds[i] for i in idx], {"feedforward": True})
              for idx in index]
    merged = distributed.merge_logs([distributed.run_shard(s) for s in shards], index, 4)
    assert _logs_equal(merged, whole)
    assert not np.array_equal(whole["d_hat"][0], whole["d_hat"][3])   # seeds differ


def _methods(res: dict) -> dict:
    return {m: {k: v for k, v in row.items() if k != "gains"}
            for m, row in res["methods"].items()}


@pytest.mark.slow
def test_bench_table1_and_scene_batches_on_ray_equal_local(tmp_path, ray_up):
    """``bench table1`` (tuning sweep + evaluation seeds) sharded on Ray gives the results of
    the local run exactly; so does a batch of the MuJoCo scene ``wind``."""
    from metacal.bench.scenarios import SceneRunner

    kw = dict(track="imu", seeds=3, tuning_seeds=2, duration=0.6, grid="coarse",
              methods=("hold", "do"), figures=False)
    models = common.Models.load(P)
    local = run_table1(P, out=tmp_path / "local", models=models, **kw)
    on_ray = run_table1(P, out=tmp_path / "ray", models=models,
                        shard=distributed.sharding(models, **ray_up), **kw)
    assert _methods(on_ray) == _methods(local)
    assert on_ray["methods"]["do"]["gains"]["values"] == local["methods"]["do"]["gains"]["values"]
    scene = SceneRunner("wind", P, "imu", 0.4, "dfbc")
    est = models.make_estimator("do", DEFAULT_GAINS, "imu")
    a = scene(est, [DEFAULT_GAINS] * 3, [0, 1, 2], feedforward=True)
    sharded = distributed.ShardedRunner(scene, models, "imu", workers=2)
    b = sharded(est, [DEFAULT_GAINS] * 3, [0, 1, 2], feedforward=True)
    assert sharded.shards_run == 2 and _logs_equal(a, b)
    scene.plant.close()


def test_backend_bad_input_one_line():
    with pytest.raises(MetacalError, match="needs --backend ray"):
        map_shards(abs, [1], address="10.0.0.1:6379")
    with pytest.raises(MetacalError, match="unknown backend"):
        map_shards(abs, [1], backend="dask")
    assert map_shards(abs, [-1, -2]) == [1, 2]


def test_bench_backend_flags_bad_input_one_line(tmp_path, capsys):
    from metacal.cli import main

    assert main(["bench", "table1", "--address", "10.0.0.1:6379", "--out",
                 str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs --backend ray" in err[0]
    with pytest.raises(MetacalError, match="already open"), session(), session():
        pass


@pytest.mark.slow
def test_tune_on_logs_on_ray_equals_local(tmp_path, ray_up):
    """``metacal tune --logs`` with the logs sharded on Ray: the same scores and winners."""
    from metacal.api.logs import load_logs
    from metacal.bench.logtuning import tune_on_logs
    from metacal.formats.flightlog import scoring_reference
    from metacal.sim.logexport import CLEAN, WIND_CONDITIONS, save_exported_log, simulate_condition

    paths = []
    for i, sim in enumerate(simulate_condition(P, next(iter(WIND_CONDITIONS)), [0, 1],
                                               duration=1.5)):
        paths.append(tmp_path / f"log{i}.npz")
        save_exported_log(paths[-1], sim, P, CLEAN, seed=i)
    logs = load_logs(paths)
    refs = [scoring_reference(lg, "auto")[1] for lg in logs]
    kw = dict(grid="coarse")
    local = tune_on_logs("do", logs, refs, P, "velocity", None, **kw)
    on_ray = tune_on_logs("do", logs, refs, P, "velocity", None, **ray_up, **kw)
    assert on_ray.table == local.table and on_ray.best_values == local.best_values
