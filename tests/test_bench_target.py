"""``metacal bench target``: the single-precision library on an emulated Cortex-M (QEMU)
against the host double build, with instruction counts."""

import json
import shutil

import pytest

from metacal.bench import target as T
from metacal.cli import main as cli_main

HAVE_TOOLS = all(shutil.which(t) for t in ("qemu-system-arm", "arm-none-eabi-gcc"))
needs_tools = pytest.mark.skipif(not HAVE_TOOLS,
                                 reason=f"needs QEMU and the Arm toolchain ({T.APT})")


@pytest.mark.slow
@needs_tools
def test_cortex_m4_closed_loop_matches_the_host_double_build(tmp_path):
    steps = 8
    r = T.run_target("cortex-m4", tmp_path / "t", steps=steps)
    saved = json.loads((tmp_path / "t" / "results.json").read_text())
    assert saved["entry_points"].keys() == r["entry_points"].keys()
    assert r["steps"] == steps and r["status"]["equal_steps"] == steps
    assert r["status"]["mpc_failed_emulated"] == r["status"]["mpc_failed_host"] == 0
    dev = r["max_abs_deviation"]
    # float against double on the same inputs: the estimate to ~1e-6 m/s^2, thrusts to mN
    assert dev["d_hat"] < 1e-4 and dev["thrust"] < 1e-3 and dev["u"] < 1e-3
    assert dev["u0"] < 1e-2 and dev["R_des"] < 1e-4 and dev["ok_outer"] == dev["ok_inner"] == 0
    c = r["counting"]
    # the calibration loop of known length reproduces icount's fixed time per instruction
    assert c["ticks_per_instruction"] == pytest.approx(c["expected_ticks_per_instruction"],
                                                       rel=1e-4)
    e = r["entry_points"]
    assert all(v["instructions_median"] > 100 for v in e.values())
    # the checked step is the raw step plus its input guard
    assert 0 < e["step_checked"]["instructions_median"] - e["step"]["instructions_median"] < 2000
    assert e["mpc_step"]["instructions_median"] > 50 * e["step"]["instructions_median"]
    assert r["host_estimator_step"]["step"]["ns_median"] > 0


def test_bad_cpi_is_a_one_line_error_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "t"
    assert cli_main(["bench", "target", "--cpi", "-1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--cpi must be a positive number" in err[0]
    assert not out.exists()


def test_unknown_target_is_exit_2(tmp_path):
    with pytest.raises(SystemExit) as exc:
        cli_main(["bench", "target", "--target", "cortex-m9", "--out", str(tmp_path / "t")])
    assert exc.value.code == 2


def test_host_target_is_refused_with_one_line(tmp_path, capsys):
    assert cli_main(["bench", "target", "--target", "host", "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "choose cortex-m4 or cortex-m7" in err[0]
    assert not (tmp_path / "t").exists()
