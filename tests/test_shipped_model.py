"""The shipped default representation (metacal/models/default, `make model-default`, trained
on broad randomization): how it was trained, the gains it carries, and how it does offline on
held-out shifted data on both tracks."""

import numpy as np
import pytest

from metacal.formats.dataset import load_dataset, save_dataset
from metacal.sim.datagen import generate, preset_config
from metacal.symbolic import representation as rp
from metacal.training.evaluate import evaluate

# a seed of the shifted preset that no training set of `make model-default` uses (broad 0, 1)
SHIFTED_SEED = 3


@pytest.fixture(scope="module")
def model():
    return rp.load_representation(rp.default_model_dir())


def test_meta_records_the_recipe_and_the_broad_training_data(model):
    meta = model.meta
    t = meta["training"]
    assert (t["per_axis"], t["prior"], t["constant_feature"]) == (True, True, True)
    assert tuple(t["signals"]) == ("v", "thrust_acc", "d_meas_prev") == model.signals
    assert (model.history, t["k"], t["support"], t["seed"]) == (10, 13, 10, 0)
    # the recipe of `train --logs`: one feature per axis linear in the window, offsets
    assert (meta["architecture"]["linear"], t["offset"]) == (1, 1.0)
    for split, seed in (("train", 0), ("val", 1)):
        info = meta["data"][split]
        assert (info["preset"], info["seed"]) == ("broad", seed)
        assert len(info["sha256"]) == 64
    assert model.prior is not None and np.linalg.norm(model.prior) > 0


@pytest.fixture(scope="module", params=["imu", "velocity"])
def shifted(request, model, tmp_path_factory):
    cfg = preset_config("shifted", rollouts=24, seed=SHIFTED_SEED, track=request.param)
    path = tmp_path_factory.mktemp("shifted") / f"{request.param}.npz"
    save_dataset(path, generate(cfg))
    r = evaluate(model, load_dataset(path))
    assert r["segments"] > 500
    return request.param, r


def test_beats_mean_n_on_unseen_shifted_data(shifted):
    track, r = shifted
    assert r["model_mse"] < r["mean_n_mse"], (track, r)


# On the IMU track the accelerometer measures the disturbance almost directly every sample, so
# holding the last measurement is a strong predictor of the shifted set's fast forces: the
# broad model trained on slower forces lost to it (query MSE 0.048 vs 0.042 on 200 rollouts of
# seed 3). Trained on forces reaching shifted's band (tests/test_datamix.py) it wins on both
# tracks; a model that loses to hold fails here.
def test_beats_hold_on_unseen_shifted_data(shifted):
    track, r = shifted
    assert r["model_mse"] < r["hold_mse"], (track, r)
