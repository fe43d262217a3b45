"""The shipped representation (metacal/models/default, `make model`): how it was trained, and
that it beats the trivial predictors offline on held-out shifted data on both tracks."""

import numpy as np
import pytest

from metacal.formats.dataset import load_dataset, save_dataset
from metacal.sim.datagen import generate, preset_config
from metacal.symbolic import representation as rp
from metacal.training.evaluate import evaluate

# a seed of the shifted preset that no training set of `make model` uses (broad 0 and 1)
SHIFTED_SEED = 3


@pytest.fixture(scope="module")
def model():
    return rp.load_representation(rp.default_model_dir())


def test_meta_records_the_recipe_and_the_broad_training_data(model):
    meta = model.meta
    t = meta["training"]
    assert (t["per_axis"], t["prior"], t["constant_feature"]) == (True, True, True)
    assert tuple(t["signals"]) == ("v", "thrust_acc", "d_meas_prev") == model.signals
    assert (t["history"], t["k"], t["support"], t["seed"]) == (10, 10, 10, 0)
    for split, seed in (("train", 0), ("val", 1)):
        info = meta["data"][split]
        assert (info["preset"], info["seed"]) == ("broad", seed)
        assert len(info["sha256"]) == 64
    assert model.prior is not None and np.linalg.norm(model.prior) > 0


@pytest.mark.parametrize("track", ["imu", "velocity"])
def test_beats_hold_and_mean_n_on_unseen_shifted_data(model, track, tmp_path):
    cfg = preset_config("shifted", rollouts=24, seed=SHIFTED_SEED, track=track)
    path = tmp_path / "shifted.npz"
    save_dataset(path, generate(cfg))
    r = evaluate(model, load_dataset(path))
    assert r["segments"] > 500
    assert r["model_mse"] < r["hold_mse"] and r["model_mse"] < r["mean_n_mse"], r
