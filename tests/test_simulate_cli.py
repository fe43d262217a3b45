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
