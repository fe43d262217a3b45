"""``metacal simulate``: inputs that cannot give a result are refused with one line."""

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


def test_simulate_refuses_gains_uncertified_for_the_model(tmp_path, capsys):
    """The default adaptive gain P = 1 is certified for the default basis (k = 8) but its
    concurrent-learning step overshoots on the broad model's 13 features (it diverges in
    closed loop, docs/science.md): refused in one line, nothing written; the same run with
    the default model flies."""
    from metacal.symbolic import representation as rp

    broad = rp.default_model_dir().parent / "broad"
    out = tmp_path / "out"
    args = ["simulate", "--scenario", "hover", "--estimator", "meta-adapt-fc", "--duration",
            "0.2"]
    assert cli_main([*args, "--model", str(broad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "not certified" in err and "k = 13" in err and len(err.splitlines()) == 1
    assert not out.exists()
    assert cli_main([*args, "--out", str(out)]) == 0 and (out / "metrics.json").is_file()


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
