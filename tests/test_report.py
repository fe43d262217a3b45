"""The report's statistics (paired differences, grid-edge flags), its figures and provenance."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from metacal.bench import figures, provenance, report
from metacal.sim import metrics, plots


def test_paired_difference_hand_computed():
    # d = a - b = [0.5, 0.5, 1.0, 0.5]: mean 0.625, sample sd 0.25, n = 4,
    # t_{0.975, 3} = 3.182446305284263 -> half width 3.182446305284263 * 0.25 / 2
    a = [1.0, 2.0, 3.0, 4.0]
    b = [0.5, 1.5, 2.0, 3.5]
    p = report.paired_difference(a, b)
    half = 3.182446305284263 * 0.25 / 2.0
    assert p["n"] == 4
    assert p["mean"] == pytest.approx(0.625, abs=1e-12)
    assert p["low"] == pytest.approx(0.625 - half, abs=1e-9)
    assert p["high"] == pytest.approx(0.625 + half, abs=1e-9)
    assert p["relative"] == pytest.approx(0.625 / 1.875, abs=1e-12)
    assert p["tie"] is False


def test_paired_difference_calls_a_tie_a_tie():
    # d = [1, -1, 0.5, -0.5]: mean 0, the interval straddles 0
    p = report.paired_difference([1.0, 2.0, 3.0, 4.0], [0.0, 3.0, 2.5, 4.5])
    assert p["mean"] == pytest.approx(0.0, abs=1e-12)
    assert p["low"] < 0 < p["high"]
    assert p["tie"] is True
    assert "**tie**" in report.delta_cell(p)
    # d = [1.0, -0.5, 0.8, -0.9]: mean +0.1 but sd 0.92, so the interval contains 0: a tie
    q = report.paired_difference([2.0, 2.5, 3.8, 3.1], [1.0, 3.0, 3.0, 4.0])
    assert q["mean"] == pytest.approx(0.1, abs=1e-12) and q["tie"] is True
    assert q["low"] < 0 < q["high"]


def test_pairing_separates_a_consistent_difference_from_noise():
    # Large seed-to-seed spread, but a is below b by 0.001 on every seed: the unpaired
    # spreads overlap completely, the paired difference does not contain 0.
    b = np.array([0.050, 0.060, 0.070, 0.080, 0.065])
    a = b - np.array([0.0010, 0.0012, 0.0009, 0.0011, 0.0010])
    p = report.paired_difference(a, b)
    assert p["tie"] is False and p["high"] < 0
    # one seed's value missing (diverged): dropped pairwise, n counts the finite pairs
    p2 = report.paired_difference(np.r_[a[:4], np.nan], b)
    assert p2["n"] == 4
    # a single seed has no interval and no verdict
    p1 = report.paired_difference([0.1], [0.2])
    assert p1["mean"] == pytest.approx(-0.1) and p1["low"] is None and p1["tie"] is None


def _push_res(methods: dict, grid="full") -> dict:
    cfg = {"force": "synthetic", "track": "imu", "duration": 42.0, "seeds": [0, 1, 2, 3],
           "gains_source": "tuned", "grid": grid}
    return {"methods": methods, "config": cfg}


def _row(seeds, values=None, source="tuned (full grid)"):
    return {"status": "ok", "estimation_rmse": {"mean": float(np.mean(seeds)), "std": 0.0},
            "estimation_rmse_seeds": list(seeds), "estimation_rmse_axes": [0.1, 0.1, 0.1],
            "lag_s": 0.0, "gains": {"source": source, "values": values or {}}}


def test_push_table_has_the_paired_column_and_ties():
    res = _push_res({
        "do": _row([1.0, 2.0, 3.0, 4.0], {"L": 16.0}),
        "meta-adapt-fc": _row([0.0, 3.0, 2.5, 4.5], {"P": 0.3, "n_c": 5, "L": 16.0}),
        "l1": _row([1.5, 2.5, 3.5, 4.5], {"a_s": -1.0, "cutoff": 10.0})})
    text = report.push_markdown(res)
    rows = {line.split("|")[1].strip(): line for line in text.splitlines()
            if line.startswith("| ") and "method" not in line}
    assert "**tie**" in rows["meta-adapt-fc"]
    assert "+0.500 [+0.500, +0.500]" in rows["l1"] and "tie" not in rows["l1"]
    assert rows["do"].split("|")[3].strip() == "–"          # no difference to itself
    assert "Δ vs do" in text


def test_tuned_gains_at_the_grid_edge_are_flagged():
    # l1's grid: a_s in (-1, ..., -40), cutoff in (1, ..., 40); -1 is an end, 10 is not
    r = _row([1.0], {"a_s": -1.0, "cutoff": 10.0})
    assert report.grid_edges("l1", r, "full") == ["a_s"]
    res = _push_res({"l1": r})
    assert "a_s=-1 (grid edge), cutoff=10 |" in report.push_markdown(res)
    assert "l1 (a_s)" in report.edge_note(res)
    # the coarse grid keeps every other value and the last one: 5 is not an end there either
    assert report.grid_edges("l1", _row([1.0], {"a_s": -40.0, "cutoff": 5.0}), "coarse") == \
        ["a_s"]
    # the authors' gains are not tuned: never flagged
    paper = _row([1.0], {"a_s": -1.0, "cutoff": 1.0}, source="paper")
    assert report.grid_edges("l1", paper, "full") == []
    # a record that carries its own verdict wins
    rec = _row([1.0], {"a_s": -5.0})
    rec["gains"]["at_grid_edge"] = ["a_s"]
    assert report.grid_edges("l1", rec, "full") == ["a_s"]


def test_per_seed_rmse_from_pooled_error_norms_matches_the_metric():
    rng = np.random.default_rng(3)
    e = rng.normal(size=(4, 50, 3)) * np.array([1.0, 2.0, 3.0, 4.0])[:, None, None]
    pooled = np.linalg.norm(e, axis=-1).ravel()
    np.testing.assert_allclose(figures.seeds_from_series(pooled, 50), metrics.rmse(e),
                               rtol=1e-12)


def test_common_colour_scale_is_set_by_neither_none_nor_a_diverged_run():
    t = np.linspace(0.0, 1.0, 101)
    ok = {"do": 0.1 * t, "meta-ls-fc": 0.05 * t}
    scale = plots.common_scale({**ok, "none": 5.0 + t, "meta-adapt": 1e3 * t}, 0.99,
                               exclude=("none",))
    assert scale == pytest.approx(np.quantile(0.1 * t, 0.99), rel=1e-12)
    assert plots.common_scale({"a": np.zeros(3)}, 0.99) == 1.0


def test_figures_png_and_svg_without_touching_the_backend(tmp_path, monkeypatch):
    import matplotlib

    def refuse(*args, **kwargs):
        raise AssertionError("the library must not switch the matplotlib backend")

    monkeypatch.setattr(matplotlib, "use", refuse)
    t = np.linspace(0, 1, 51)
    e = {"do": np.c_[np.sin(t), np.cos(t), t], "meta-adapt-fc": 0.5 * np.c_[t, t, t]}
    plots.plot_error_traces(t, e, tmp_path / "err.png", "errors")
    plots.plot_seed_rmse([("est", "RMSE", {"do": [0.2, 0.3], "hold": [0.1, np.nan]})],
                         tmp_path / "seeds.png")
    p_ref = np.c_[np.cos(t), np.sin(t), t]
    plots.plot_trajectories_3d(p_ref, {"none": p_ref + 5.0, "do": p_ref + 0.1},
                               tmp_path / "traj.png")
    for stem in ("err", "seeds", "traj"):
        assert (tmp_path / f"{stem}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert b"<svg" in (tmp_path / f"{stem}.svg").read_bytes()[:2000]
    assert not list(tmp_path.glob(".*"))          # no temporary files left behind


def test_provenance_records_version_commit_and_dependencies(tmp_path):
    import numpy

    rec = provenance.provenance()
    json.dumps(rec)                                # serializable as is
    assert rec["metacal_version"] == __import__("metacal").__version__
    assert rec["dependencies"]["numpy"] == numpy.__version__
    assert set(provenance.DEPENDENCIES) <= set(rec["dependencies"])
    root = Path(provenance.__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        head = None
    assert rec["git_commit"] == head
    assert provenance.git_state(tmp_path) == (None, None)     # not a checkout
    assert provenance.dependency_versions(("no-such-distribution-xyz",)) == \
        {"no-such-distribution-xyz": None}


def test_report_paths_are_relative_to_the_output_dir(tmp_path):
    out = tmp_path / "results" / "demo"
    model = tmp_path / "models" / "default"
    assert provenance.relative_path(model, out) == str(Path("..") / ".." / "models" / "default")
    assert provenance.relative_path(None, out) == "none"


def test_a_refined_tuning_names_the_bound_it_reached_not_the_grid_edge():
    r = _row([1.0], {"lam": 1.0, "forgetting": 0.99998, "L": 4.0})
    r["gains"].update(at_grid_edge=["forgetting"],
                      bounds_reached={"forgetting": "search limit above 0.99998"})
    res = _push_res({"meta-ls-fc": r})
    text = report.push_markdown(res)
    assert "forgetting=0.99998 (bound)" in text and "lam=1 |" not in text.replace(", ", "|")
    note = report.edge_note(res)
    assert "stopped at a bound: meta-ls-fc (forgetting: search limit above 0.99998)" in note
    assert "edge of the grid" not in note          # lam = 1 is a grid end, but was searched past
