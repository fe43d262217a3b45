"""Conventions every ``metacal`` subcommand shares (docs/cli.md): defaults in the help, one
flag name per concept, --config, -q/-v through logging, a closed stdout."""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest

from metacal import MetacalError
from metacal.cli import COMMANDS, HelpFormatter, _build, apply_config, main, save_config
from metacal.cli.bench import SUBCOMMANDS

LEAVES = [(c,) for c in COMMANDS if c != "bench"] + [("bench", t) for t in SUBCOMMANDS]
COMMON = {"help", "verbose", "quiet", "config"}

# Breaches of the conventions listed so that the test guards against new ones; delete an
# entry once its module is fixed.
KNOWN_VIOLATIONS: set[str] = set()

# Commands that run the simulator: their --track offers every track (``ideal`` included);
# every other command reads recorded logs or builds code for a real vehicle: imu | velocity.
SIMULATING = {"simulate", "datagen", "demo"} | {f"bench {t}" for t in SUBCOMMANDS}
# Outputs that are one file or a trained model (never a default under results/): required or
# derived from another flag.
OUT_NOT_DEFAULTED = {"datagen", "train", "import", "calibrate"}
# One type per concept: one run's seed vs a number of Monte-Carlo seeds, counts, durations.
FLAG_TYPES = {"--seed": "nonneg_int", "--seeds": "positive_int", "--tuning-seeds": "positive_int",
              "--batch": "positive_int", "--repeat": "positive_int", "--rollouts": "positive_int",
              "--duration": "positive_float", "--dt": "positive_float", "--rate": "positive_float",
              **{f: "Path" for f in ("--out", "--model", "--drag-model", "--gains", "--data",
                                     "--logs", "--calibration", "--force-file")}}
# Spellings of one concept that must not appear (the one to use in brackets).
RENAMED = {"--repeats": "--repeat", "--n-seeds": "--seeds", "--output": "--out"}


def _leaf(argv) -> argparse.ArgumentParser:
    return _build(list(argv))[1]


def _options(parser):
    return [a for a in parser._actions if a.option_strings and a.dest not in COMMON]


@pytest.mark.parametrize("argv", LEAVES, ids=" ".join)
def test_every_flag_help_shows_its_default(argv):
    parser = _leaf(argv)
    fmt = HelpFormatter(prog="metacal")
    for action in _options(parser):
        text = fmt._expand_help(action)
        assert "default" in text.lower() or "(required)" in text, (argv, action.option_strings)


def _type_name(action) -> str:
    return getattr(action.type, "__name__", "str") if action.type else "str"


def convention_violations() -> dict[str, str]:
    """Every breach (key -> details) of: one type per concept (:data:`FLAG_TYPES`; other flags:
    the type and choices most subcommands give them); ``--track`` choices by whether the
    command simulates (:data:`SIMULATING`); ``--model`` always an artifact directory (never
    a choice); one spelling per concept (:data:`RENAMED`); output under
    ``results/<command>[/<target>]`` unless the output is a single file or a model; and
    ``--drag-model`` wherever ``--model`` selects a learned estimator."""
    from metacal.cli.common import LOG_TRACKS
    from metacal.symbolic.measurement import TRACKS

    uses = defaultdict(list)
    out = {}
    for argv in LEAVES:
        parser = _leaf(argv)
        name = " ".join(argv)
        opts = {a.option_strings[-1]: a for a in _options(parser)}
        for flag, action in opts.items():
            uses[flag].append((name, action))
            if flag in FLAG_TYPES and _type_name(action) != FLAG_TYPES[flag]:
                out[f"{flag} type in {name}"] = f"{_type_name(action)}, not {FLAG_TYPES[flag]}"
            if flag in RENAMED:
                out[f"{flag} in {name}"] = f"spelled {RENAMED[flag]} elsewhere"
        out_flag = opts.get("--out")
        if out_flag is not None and out_flag.default is None and "--force" in opts:
            out_flag = argparse.Namespace(default=parser.get_default("_out_default"))
        if out_flag is not None:
            want = Path("results", *argv)
            if name in OUT_NOT_DEFAULTED:
                if out_flag.default is not None:
                    out[f"--out default of {name}"] = f"{out_flag.default}: a file or model"
            elif out_flag.default is None or Path(out_flag.default) != want:
                out[f"--out default of {name}"] = f"{out_flag.default}, not {want}"
        track = opts.get("--track")
        if track is not None:
            want = TRACKS if name in SIMULATING else LOG_TRACKS
            if tuple(sorted(track.choices)) != tuple(sorted(want)):
                out[f"--track choices in {name}"] = f"{track.choices}, not {want}"
        model = opts.get("--model")
        if model is not None and model.choices:
            out[f"--model choices in {name}"] = "--model is an artifact directory"
        if model is not None and "--drag-model" not in opts and \
                ({"--estimator", "--estimators", "--methods"} & set(opts)):
            out[f"--drag-model missing in {name}"] = "has --model but no --drag-model"
    for flag, where in uses.items():
        aspects = [("choices", lambda a: tuple(sorted(map(str, a.choices or ()))))]
        if flag not in FLAG_TYPES:
            aspects.append(("type", _type_name))
        for aspect, key in aspects:
            if flag == "--track" and aspect == "choices":
                continue
            variants = Counter(key(action) for _, action in where)
            common = variants.most_common(1)[0][0]
            for name, action in where:
                if key(action) != common:
                    out[f"{flag} {aspect} in {name}"] = f"{key(action)} (most: {common})"
    return out


def test_one_flag_name_per_concept():
    found = convention_violations()
    new = {k: v for k, v in found.items() if k not in KNOWN_VIOLATIONS}
    assert not new, new


def test_the_rules_catch_a_breach(monkeypatch):
    """The checker is not vacuous: a count typed as a plain int, a seed count spelled
    ``--repeats`` and ``ideal`` offered where a log is read are each reported."""
    import metacal.cli.estimate as estimate

    real = estimate.add_arguments

    def broken(p):
        real(p)
        p.add_argument("--repeats", type=int, default=1)
        p.add_argument("--seeds", type=int, default=1)
        next(a for a in p._actions if a.dest == "track").choices = ("imu", "velocity", "ideal")

    monkeypatch.setattr(estimate, "add_arguments", broken)
    found = convention_violations()
    assert {"--repeats in estimate", "--seeds type in estimate",
            "--track choices in estimate"} <= set(found), found


@pytest.mark.parametrize("argv", LEAVES, ids=" ".join)
def test_estimator_and_scenario_names_in_help(argv):
    """A flag that takes estimator or scenario names lists them (from the registry) in its
    help, not only in an error."""
    from metacal.sim import scenarios
    from metacal.sim.mujoco_scenarios import SCENE_SCENARIOS
    from metacal.symbolic import registry

    parser = _leaf(argv)
    fmt = HelpFormatter(prog="metacal")
    for action in _options(parser):
        flag = action.option_strings[-1]
        text = fmt._expand_help(action) + " " + " ".join(map(str, action.choices or ()))
        if flag in ("--estimator", "--estimators"):
            names = registry.NAMES
        elif flag == "--methods":
            names = registry.BENCHMARK_METHODS
        elif flag == "--scenario":
            names = scenarios.SCENARIOS + SCENE_SCENARIOS
        elif flag == "--scenarios":
            names = SCENE_SCENARIOS
        else:
            continue
        missing = [n for n in names if n not in text]
        assert not missing, (argv, flag, missing)


def test_config_file_sets_defaults_and_refuses_unknown_keys(tmp_path):
    parser, leaf = _build(["simulate"])
    cfg = tmp_path / "run.toml"
    cfg.write_text('scenario = "circle"\nduration = 3\nfeedforward = true\nout = "o"\n')
    apply_config(leaf, cfg)
    args = parser.parse_args(["simulate", "--duration", "5"])   # the command line wins
    assert (args.scenario, args.duration, args.feedforward, args.out) == \
        ("circle", 5.0, True, Path("o"))
    saved = save_config(args, tmp_path / "res")
    parser2, leaf2 = _build(["simulate"])
    apply_config(leaf2, saved)
    again = parser2.parse_args(["simulate"])
    assert {k: v for k, v in vars(again).items() if k != "config"} == \
        {k: v for k, v in vars(args).items() if k != "config"}
    for text, msg in (('bogus = 1\n', "unknown key(s) bogus"),
                      ('scenario = "oval"\n', "'oval' is not one of"),
                      ('duration = "long"\n', "config key 'duration'"),
                      ('feedforward = 1\n', "expected true or false")):
        cfg.write_text(text)
        with pytest.raises(MetacalError, match=msg.replace("(", r"\(").replace(")", r"\)")):
            apply_config(_build(["simulate"])[1], cfg)


def test_config_error_is_one_line_exit_2(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('nonsense = 1\n')
    assert main(["verify", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("metacal verify: error:") and err.count("\n") == 1


def test_verbosity_sets_the_metacal_logger():
    from metacal.cli import _setup_logging

    for flags, level in (([], logging.INFO), (["-q"], logging.WARNING), (["-qq"], logging.ERROR),
                         (["-v"], logging.DEBUG), (["-v", "verify", "-v"], logging.DEBUG)):
        argv = flags if "verify" in flags else [*flags, "verify"]
        parser, _ = _build(argv)
        _setup_logging(parser.parse_args(argv))
        logger = logging.getLogger("metacal")
        assert logger.level == level, flags
        assert logger.handlers[0].stream is sys.stderr


def test_closed_stdout_ends_quietly():
    """``metacal verify --json | head -c 1``: the reader is gone before the output is written."""
    proc = subprocess.Popen([sys.executable, "-m", "metacal", "verify", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait() == 141 and err == "", err


def test_saved_config_repeats_the_run(tmp_path):
    """``simulate`` saves its resolved settings beside the results; ``--config`` of that file
    (only ``--out`` changed) reproduces the same metrics."""
    import json

    first, again = tmp_path / "a", tmp_path / "b"
    assert main(["simulate", "--scenario", "circle", "--duration", "0.6", "--estimator", "do",
                 "--feedforward", "--track", "velocity", "--seed", "3", "--out",
                 str(first)]) == 0
    saved = first / "config.toml"
    text = saved.read_text()
    assert 'scenario = "circle"' in text and "seed = 3" in text and 'track = "velocity"' in text
    assert main(["simulate", "--config", str(saved), "--out", str(again)]) == 0

    def metrics(d):
        m = json.loads((d / "metrics.json").read_text())
        m.pop("wall_time_s")
        return m

    assert metrics(first) == metrics(again)
    assert metrics(first)["config"]["seed"] == 3


@pytest.mark.parametrize("argv", [
    ["bench", "table1", "--methods", "do", "--seeds", "1", "--tuning-seeds", "1",
     "--gains-source", "paper", "--duration", "0.2"],
    ["bench", "sim", "--batch", "1", "--duration", "0.1", "--repeat", "1"]], ids=lambda a: a[1])
def test_results_carry_provenance_and_relative_paths(argv, tmp_path, capsys):
    """Every benchmark's results.json records the package version and dependency versions,
    and names artifacts relative to its own directory (never an absolute path). Progress
    lines go to stderr (the ``metacal`` logger), the results to stdout."""
    import json

    import metacal
    from metacal.symbolic import representation as rp

    out = tmp_path / "res"
    assert main([*argv, "--out", str(out)]) == 0
    printed = capsys.readouterr()
    if argv[1] == "table1":
        assert "table1:" in printed.err and "table1:" not in printed.out
        assert "| do" in printed.out
    res = json.loads((out / "results.json").read_text())
    prov = res["provenance"]
    assert prov["metacal_version"] == metacal.__version__
    assert prov["dependencies"]["numpy"] == np.__version__
    assert (out / "config.toml").is_file()
    if "config" in res and "models" in res["config"]:
        models = res["config"]["models"]
        for key, real in (("model_dir", rp.default_model_dir()),
                          ("drag_dir", rp.default_drag_dir())):
            assert not Path(models[key]).is_absolute(), models[key]
            assert (out / models[key]).resolve() == Path(real).resolve()



def test_quiet_run_writes_nothing_on_stderr(tmp_path, capsys):
    """``-q`` silences the progress lines of a benchmark (its table still goes to stdout);
    without it they are on stderr (test_results_carry_provenance_and_relative_paths)."""
    assert main(["-q", "bench", "table1", "--methods", "do", "--seeds", "1", "--gains-source",
                 "paper", "--duration", "0.2", "--out", str(tmp_path / "t1")]) == 0
    res = capsys.readouterr()
    assert "| do" in res.out and res.err == ""
