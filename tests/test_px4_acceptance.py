"""Acceptance on the PX4 sample logs (``tests/data/px4``, and ``sample.ulg`` where the shared
data folder has it): import ulog -> log info -> calibrate (refused where the log barely flew,
accepted with a residual below the gate where it flew) -> estimate."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from metacal.cli import main
from metacal.formats.thrustfit import MAX_RESIDUAL_REL
from metacal.formats.thrustmap import Calibration

DATA = Path(__file__).parent / "data" / "px4"
SHARED = Path("/work/shared/data/px4")
# file -> (extra import flags, calibrate verdict)
SAMPLES = {"sample_px4_events.ulg": ([], "accepted"),
           "sample_logging_tagged_and_default_params.ulg": (["--keep-flagged"], "refused"),
           "sample.ulg": (["--keep-flagged"], "refused")}


def _path(name: str) -> Path:
    for d in (DATA, SHARED):
        if (d / name).is_file():
            return d / name
    pytest.skip(f"{name} not available")


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SAMPLES))
def test_px4_sample_import_info_calibrate_estimate(tmp_path, capsys, name):
    flags, verdict = SAMPLES[name]
    log = tmp_path / "log.npz"
    assert main(["import", "ulog", str(_path(name)), "--vehicle", "paper", "--out", str(log),
                 *flags]) == 0
    capsys.readouterr()
    assert main(["log", "info", str(log), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["source"] == "ulog" and info["plausibility"] == []
    assert info["signals"]["accel"]["rate_hz"] > info["rate_hz"]      # downsampled ...
    assert info["signals"]["accel"]["method"] == "lowpass+linear"     # ... with anti-aliasing
    for model in ("quadratic", "hover"):
        cal = tmp_path / f"cal-{model}.toml"
        rc = main(["calibrate", "--logs", str(log), "--vehicle", "paper", "--thrust-map", model,
                   "--out", str(cal)])
        err = capsys.readouterr().err
        if verdict == "refused":
            assert rc == 2 and "calibration refused" in err and "barely flew" in err
            assert info["in_air_s"] < 1.0
        else:
            assert rc == 0, err
            fit = Calibration.load(cal).fit
            assert fit["residual_rel"] < MAX_RESIDUAL_REL and "forced" not in fit
            assert 0 < fit["delay_grid_s"][-1] and fit["in_air_s"] == pytest.approx(
                info["in_air_s"], abs=0.1)
    if verdict == "accepted":
        # PX4's land detector says "in air" from the spool-up; the contact test trims it
        assert "vehicle_land_detected" in info["in_air_source"]
        assert 5.0 < info["in_air_s"] < 12.0
        est = tmp_path / "est"
        assert main(["estimate", "--log", str(log), "--estimator", "do", "--calibration",
                     str(cal), "--out", str(est)]) == 0
        metrics = json.loads((est / "metrics.json").read_text())
        assert metrics["samples"] == info["samples"]


def test_px4_log_without_a_position_fix_names_keep_flagged(tmp_path, capsys):
    """PX4 flags every position sample invalid without a fix: import says so and names the
    flag that imports the log anyway, and writes nothing."""
    log = tmp_path / "log.npz"
    path = _path("sample_logging_tagged_and_default_params.ulg")
    assert main(["import", "ulog", str(path), "--vehicle", "paper", "--out", str(log)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "0 valid sample(s)" in err[0] and "--keep-flagged" in err[0], err
    assert not log.exists()
