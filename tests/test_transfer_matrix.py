"""examples/transfer_matrix.py --smoke: the sim-to-sim transfer driver runs the project's
commands end to end and writes a complete matrix."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

DRIVER = Path(__file__).resolve().parents[1] / "examples" / "transfer_matrix.py"


@pytest.mark.slow
def test_transfer_matrix_smoke(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("transfer_matrix", DRIVER)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main([str(tmp_path), "--smoke"]) == 0
    m = json.loads((tmp_path / "transfer.json").read_text())
    assert set(m["query_mse"]) == set(m["logs"]) == {"casadi", "mujoco"}
    for src in ("casadi", "mujoco"):
        assert set(m["query_mse"][src]) == {"meta-learn", "payload"}
        assert set(m["logs"][src]) == {"lemniscate", "payload"}
        cells = [v for c in m["query_mse"][src].values() for v in c.values()]
        cells += [v for c in m["logs"][src].values() for v in c.values()]
        assert all(math.isfinite(v) and v > 0 for v in cells)
    # the baselines do not depend on the representation: one number per target
    for tgt in ("meta-learn", "payload"):
        assert m["query_mse"]["casadi"][tgt]["hold"] == m["query_mse"]["mujoco"][tgt]["hold"]
    assert m["logs"]["casadi"]["payload"]["do"] == m["logs"]["mujoco"]["payload"]["do"]
    # the two representations differ (trained on different simulators)
    assert (m["query_mse"]["casadi"]["payload"]["model"]
            != m["query_mse"]["mujoco"]["payload"]["model"])
    assert "trained on" in capsys.readouterr().out
