"""Conventions every ``metacal`` subcommand shares (docs/cli.md): defaults in the help, one
flag name per concept, --config, -q/-v through logging, a closed stdout."""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

import pytest

from metacal import MetacalError
from metacal.cli import COMMANDS, HelpFormatter, _build, apply_config, main, save_config
from metacal.cli.bench import SUBCOMMANDS

LEAVES = [(c,) for c in COMMANDS if c != "bench"] + [("bench", t) for t in SUBCOMMANDS]
COMMON = {"help", "verbose", "quiet", "config"}

# Breaches of the conventions in subcommand modules of other owners, listed so that the test
# guards against new ones; delete an entry once its module is fixed.
KNOWN_VIOLATIONS = {
    "--sensing choices in codegen", "--sensing choices in estimate",
    "--sensing choices in evaluate", "--sensing choices in train",
    "--seeds in bench push", "--seeds in bench table1", "--seeds in bench scenarios",
    "--out default of bench sim", "--out default of bench estimators",
    "--drag-model missing in simulate", "--drag-model missing in estimate",
    "--drag-model missing in codegen",
    "--model type in verify", "--gains type in verify", "--dt type in bench push",
    "--rollouts type in bench datagen", "--rollouts type in datagen",
    "--preset choices in bench datagen", "--preset choices in datagen",
    "--repeat type in bench mpc",
}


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
    """Every breach (key -> details) of: one meaning per flag name (the type and choices most
    subcommands give it); one spelling per concept (``--seed``, not also ``--seeds``); output
    under ``results/<command>``; ``--drag-model`` wherever ``--model`` selects a learned
    estimator."""
    uses = defaultdict(list)
    out = {}
    for argv in LEAVES:
        parser = _leaf(argv)
        name = " ".join(argv)
        opts = {a.option_strings[-1]: a for a in _options(parser)}
        for flag, action in opts.items():
            uses[flag].append((name, action))
        out_flag = opts.get("--out")
        if out_flag is not None and out_flag.default is not None:
            want = Path("results", *argv)
            if Path(out_flag.default) != want:
                out[f"--out default of {name}"] = f"{out_flag.default}, not {want}"
        if "--model" in opts and "--drag-model" not in opts and \
                ({"--estimator", "--methods"} & set(opts)):
            out[f"--drag-model missing in {name}"] = "has --model but no --drag-model"
    for flag, where in uses.items():
        for aspect, key in (("type", _type_name),
                            ("choices", lambda a: tuple(sorted(map(str, a.choices or ()))))):
            variants = Counter(key(action) for _, action in where)
            common = variants.most_common(1)[0][0]
            for name, action in where:
                if key(action) != common:
                    out[f"{flag} {aspect} in {name}"] = f"{key(action)} (most: {common})"
    if "--seed" in uses:
        for name, _ in uses.get("--seeds", []):
            out[f"--seeds in {name}"] = "a seed concept also spelled --seed"
    return out


def test_one_flag_name_per_concept():
    found = convention_violations()
    new = {k: v for k, v in found.items() if k not in KNOWN_VIOLATIONS}
    assert not new, new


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
