"""``metacal bench mpc --acados PYTHON``: metacal's MPC against acados on the same problem,
and :class:`metacal.clib.compiled_mpc.CompiledMPC`, the compiled step the comparison times
from Python."""

import os
from pathlib import Path

import numpy as np
import pytest

from metacal import MetacalError
from metacal.bench import mpc_acados
from metacal.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
ACADOS_PYTHON = os.environ.get("METACAL_ACADOS_PYTHON") or str(ROOT / ".venv-acados/bin/python")
HAVE_ACADOS = Path(ACADOS_PYTHON).exists()


def test_without_acados_the_comparison_is_skipped_with_one_line(capsys, tmp_path):
    rec = mpc_acados.run(None, tmp_path)
    assert rec == {"skipped": mpc_acados.SKIP_LINE}
    assert capsys.readouterr().out.strip() == mpc_acados.SKIP_LINE


def test_bad_acados_interpreter_is_a_one_line_error_before_any_work(tmp_path, capsys):
    out = tmp_path / "b"
    assert cli_main(["bench", "mpc", "--acados", str(tmp_path / "nope"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--acados: no interpreter" in err[0]
    assert not (out / "results.json").exists()
    with pytest.raises(MetacalError, match="cannot import acados"):
        mpc_acados.check_interpreter(os.sys.executable)      # metacal's own: no acados


def test_compiled_mpc_follows_the_python_step():
    from metacal.clib.compiled_mpc import CompiledMPC
    from metacal.mpc.batch import BatchMPC
    from metacal.mpc.rti import MPC
    from metacal.mpc.settings import MPCSettings
    from metacal.sim import scenarios
    from metacal.symbolic import quadrotor as quad
    from metacal.symbolic.params import preset

    params, settings, dt = preset("paper"), MPCSettings(), 0.02
    sc = scenarios.build_scenario("lemniscate", params, "none")
    refs = BatchMPC(params, settings, trajectory=sc.trajectory)
    plant = quad.build_discrete_dynamics(params, dt)
    py, cm = MPC(params, settings), CompiledMPC(params, settings, dt)
    x = np.array(sc.x0[0], dtype=float)
    ref0 = refs.horizon_reference(0.0, sc.trajectory)[0]
    py.cold_start(x, ref0, np.zeros(3))
    cm.warm_start(py.X, py.U)
    worst = 0.0
    for k in range(25):
        ref = refs.horizon_reference(k * dt, sc.trajectory)[0]
        r = py.step(x, ref, np.zeros(3), elapsed=dt) if k else py.iterate(x, ref, np.zeros(3))
        u, status = cm.step(x, ref.stacked() if k % 2 else ref, np.zeros(3))
        assert status == 0 and r.status == 0
        worst = max(worst, float(np.max(np.abs(u - r.u))))
        x = np.array(plant(x, r.u, np.zeros(3))).ravel()
    assert worst < 1e-6
    np.testing.assert_allclose(cm.X, py.X, atol=1e-6)
    assert cm.U.shape == (settings.horizon, 4)
    with pytest.raises(MetacalError, match="warm start needs"):
        cm.warm_start(np.zeros((3, 13)), cm.U)


@pytest.mark.slow
@pytest.mark.skipif(not HAVE_ACADOS, reason="needs the acados venv: run `make acados` "
                                            "(or set METACAL_ACADOS_PYTHON)")
def test_side_by_side_with_acados_small(tmp_path):
    r = mpc_acados.compare(ACADOS_PYTHON, tmp_path, rounds=1, steps=30, agreement_problems=5)
    assert set(r["solvers"]) == {*mpc_acados.VARIANTS, *mpc_acados.METACAL}
    best = min(r["solvers"][n]["round_medians_ms"][0] for n in mpc_acados.VARIANTS)
    for name, s in r["solvers"].items():
        assert s["failed"] == 0, name
        assert s["round_ratios_to_best_acados"][0] == pytest.approx(
            s["round_medians_ms"][0] / best)
        assert 0 < s["p90_ms"] <= s["p99_ms"] and s["median_ms"] > 0
    # the same problem: the same closed loop up to the integrators' difference
    rm = [s["tracking_rmse"] for s in r["solvers"].values()]
    assert max(rm) - min(rm) < 1e-4
    a = r["first_input_agreement"]
    assert a["problems"] == 5
    assert a["acados_discrete_max_abs_du_N"] < 1e-6     # metacal's own map in acados
    assert a["acados_erk_max_abs_du_N"] < 1e-2          # acados' RK4 keeps |q| != 1
    assert a["c_step_max_abs_du_N"] < 1e-8
