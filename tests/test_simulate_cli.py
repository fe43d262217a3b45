"""``metacal simulate``: inputs that cannot give a result are refused with one line."""

import json
import shutil
from pathlib import Path

import pytest

from metacal.cli import main as cli_main


@pytest.mark.parametrize("duration, fragment", [("1e-9", "shorter than two loop periods"),
                                                ("1e9", "of memory")])
def test_simulate_refuses_impossible_durations(duration, fragment, tmp_path, capsys):
    out = tmp_path / "out"
    assert cli_main(["simulate", "--scenario", "hover", "--duration", duration,
                     "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert fragment in err and len(err.splitlines()) == 1 and not out.exists()


def bare_copy(model: Path, to: Path) -> Path:
    """``model``'s representation without the gains it carries."""
    to.mkdir()
    for name in ("meta.json", "weights.npz"):
        shutil.copy(model / name, to / name)
    return to


SHIPPED = Path(__file__).resolve().parents[1] / "metacal" / "models" / "default"
ARGS = ["--estimator", "meta-adapt-fc"]
SIM = ["simulate", "--scenario", "hover", *ARGS, "--duration", "0.2"]


def test_simulate_refuses_gains_uncertified_for_the_model(tmp_path, capsys):
    """The built-in adaptive gain P = 1 is certified for an 8-feature basis (models/meta-learn)
    but its concurrent-learning step overshoots on the shipped default's 13 features (it
    diverges in closed loop, docs/science.md): without the gains the model carries, refused in
    one line, nothing written; the same run with the shipped model (its own gains) flies, and
    so does the 8-feature model at the built-in gains. `codegen` is refused the same way."""
    bare = bare_copy(SHIPPED, tmp_path / "bare")
    out = tmp_path / "out"
    for cmd in (SIM, ["codegen", *ARGS]):
        assert cli_main([*cmd, "--model", str(bare), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert "not certified" in err and "k = 13" in err and len(err.splitlines()) == 1
        assert not out.exists()
    assert cli_main([*SIM, "--out", str(out)]) == 0 and (out / "metrics.json").is_file()
    cfg = json.loads((out / "metrics.json").read_text())["config"]
    assert cfg["gains"].endswith("gains/imu/meta-adapt-fc.toml (the model's own)")
    paper = SHIPPED.parent / "meta-learn"
    assert cli_main([*SIM, "--model", str(paper), "--out", str(tmp_path / "p")]) == 0
    assert json.loads((tmp_path / "p" / "metrics.json").read_text())["config"]["gains"] \
        == "defaults"


def test_a_model_carrying_gains_runs_with_them_and_says_so(tmp_path, capsys):
    """Without --gains a command uses the gains the model carries for the estimator and track
    (<model>/gains/<track>/<method>.toml) and records where they came from; given gains still
    win; a track the model has no gains for falls back to the defaults (here refused)."""
    from metacal.symbolic.gains import Gains

    model = bare_copy(SHIPPED, tmp_path / "model")
    own = model / "gains" / "imu" / "meta-adapt-fc.toml"
    own.parent.mkdir(parents=True)
    Gains().with_values(P=0.3).save_toml(own)
    out = tmp_path / "out"
    assert cli_main([*SIM, "--model", str(model), "--out", str(out)]) == 0
    cfg = json.loads((out / "metrics.json").read_text())["config"]
    assert cfg["gains"] == f"{own} (the model's own)"
    given = tmp_path / "p01.toml"
    Gains().with_values(P=0.1).save_toml(given)
    assert cli_main([*SIM, "--model", str(model), "--gains", str(given), "--out",
                     str(tmp_path / "o2")]) == 0
    assert json.loads((tmp_path / "o2" / "metrics.json").read_text())["config"]["gains"] \
        == str(given)
    capsys.readouterr()
    assert cli_main([*SIM, "--model", str(model), "--track", "velocity", "--out",
                     str(tmp_path / "o3")]) == 2
    assert "the default gains are not certified" in capsys.readouterr().err


def test_log_gains_are_certified_at_their_own_rate():
    """Gains already at the log's rate get the same sample-time certificates as re-derived
    ones (metacal.api.logs.gains_at_rate), so `estimate` / `evaluate` cannot run them
    uncertified."""
    from metacal import MetacalError
    from metacal.api.logs import gains_at_rate
    from metacal.symbolic.gains import DEFAULT_GAINS

    assert gains_at_rate(None, DEFAULT_GAINS.dt, "meta-adapt-fc", 8)[0] is DEFAULT_GAINS
    with pytest.raises(MetacalError, match="not certified at dt = 0.02 s for a basis of k = 13"):
        gains_at_rate(None, DEFAULT_GAINS.dt, "meta-adapt-fc", 13)


def test_retraining_a_model_drops_the_gains_tuned_for_its_old_weights(tmp_path):
    """save_artifact replaces the directory whole but keeps other files (a checkpoint); the
    gains/ folder is dropped, since those gains were tuned for the weights being replaced."""
    from metacal.symbolic.representation import save_artifact

    out = tmp_path / "m"
    save_artifact(out, {"w": [1.0]}, {"kind": "phi"})
    (out / "gains" / "imu").mkdir(parents=True)
    (out / "gains" / "imu" / "meta-adapt-fc.toml").write_text("dt = 0.02\n")
    (out / "checkpoint.pt").write_bytes(b"x")
    save_artifact(out, {"w": [2.0]}, {"kind": "phi"})
    assert {p.name for p in out.iterdir()} == {"weights.npz", "meta.json", "checkpoint.pt"}


def test_evaluate_and_estimate_on_a_log_use_the_gains_the_model_carries(tmp_path, capsys):
    """On a flight log without --gains / --gains-dir, `estimate` and `evaluate --logs` take the
    shipped model's own gains (re-certified at the log's rate) and name them."""
    log, cal = tmp_path / "flight.npz", tmp_path / "cal.toml"
    assert cli_main(["simulate", "--scenario", "lemniscate", "--duration", "6", "--export-log",
                     str(log), "--out", str(tmp_path / "sim")]) == 0
    assert cli_main(["calibrate", "--logs", str(log), "--vehicle", "paper", "--out",
                     str(cal)]) == 0     # the exported log has throttle, not thrust
    c = ["--calibration", str(cal)]
    assert cli_main(["estimate", "--log", str(log), *ARGS, *c, "--out",
                     str(tmp_path / "e")]) == 0
    own = "gains/imu/meta-adapt-fc.toml (the model's own)"
    assert json.loads((tmp_path / "e" / "metrics.json").read_text())["gains"].endswith(own)
    assert cli_main(["evaluate", "--logs", str(log), "--estimators", "do,meta-adapt-fc", *c,
                     "--out", str(tmp_path / "ev")]) == 0
    res = json.loads((tmp_path / "ev" / "results.json").read_text())["methods"]
    assert res["meta-adapt-fc"]["gains"].endswith(own) and res["do"]["gains"] == "defaults"
