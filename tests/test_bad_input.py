"""Every subcommand through bad input: a table of case -> argv, expected exit code and message
fragment. A handled case prints exactly one line on stderr (``metacal <cmd>: error: ...``),
exits with the expected code and never shows a traceback. Security cases (crafted checkpoints,
tampered model directories) are in the same table.

A case found unhandled may be marked ``xfail(strict=True)`` with the reason until it is fixed
(it must be unmarked as soon as it passes); today every case is handled.
"""

from __future__ import annotations

import json
import os
import shutil
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from metacal.cli import main as cli_main
from metacal.symbolic import representation as rep


@dataclass
class Case:
    id: str
    argv: list
    code: int
    fragment: str
    xfail: str | None = None
    check: object = None          # callable(files) -> None, extra assertion after the run
    env: dict = field(default_factory=dict)


def _rehash(model: Path) -> None:
    meta = json.loads((model / "meta.json").read_text())
    meta["weights_sha256"] = rep.file_sha256(model / "weights.npz")
    (model / "meta.json").write_text(json.dumps(meta))


def _edit_meta(model: Path, **changes) -> None:
    meta = json.loads((model / "meta.json").read_text())
    for key, val in changes.items():
        if "." in key:
            a, b = key.split(".")
            meta[a][b] = val
        else:
            meta[key] = val
    (model / "meta.json").write_text(json.dumps(meta))


def _edit_weights(model: Path, edit) -> None:
    with np.load(model / "weights.npz") as f:
        w = {k: f[k] for k in f.files}
    edit(w)
    np.savez(model / "weights.npz", **w)
    _rehash(model)


def _flip(path: Path, frac: float = 0.5) -> None:
    b = bytearray(path.read_bytes())
    b[int(len(b) * frac)] ^= 0xFF
    path.write_bytes(bytes(b))


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _object_weights(model: Path) -> None:
    with np.load(model / "weights.npz") as f:
        w = {k: f[k] for k in f.files}
    w["W0"] = np.array([{"a": 1}, None], dtype=object)
    np.savez(model / "weights.npz", **w, allow_pickle=True)
    _rehash(model)


MODEL_TAMPER = {
    # meta.json
    "meta-invalid-json": (lambda d: (d / "meta.json").write_text("{"), "not valid JSON"),
    "meta-truncated": (lambda d: _truncate(d / "meta.json"), "not valid JSON"),
    "meta-sha": (lambda d: _edit_meta(d, weights_sha256="0" * 64), "does not match"),
    "meta-no-sha": (lambda d: _edit_meta(d, weights_sha256=None), "does not match"),
    "meta-history-negative": (lambda d: _edit_meta(d, history=-1), "'history'"),
    "meta-history-string": (lambda d: _edit_meta(d, history="3"), "'history'"),
    "meta-history-huge": (lambda d: _edit_meta(d, history=10**9), "'history'"),
    "meta-k-bool": (lambda d: _edit_meta(d, k=True), "'k'"),
    "meta-signals-unknown": (lambda d: _edit_meta(d, signals=["x"]), "unknown"),
    "meta-signals-string": (lambda d: _edit_meta(d, signals="v"), "'signals'"),
    "meta-layers": (lambda d: _edit_meta(d, **{"architecture.layers": "24"}), "layers"),
    "meta-activation": (lambda d: _edit_meta(d, **{"architecture.activation": "relu"}),
                        "activation"),
    "meta-constant": (lambda d: _edit_meta(d, **{"architecture.constant_feature": "yes"}),
                      "constant_feature"),
    "meta-format": (lambda d: _edit_meta(d, format="other"), "not a metacal model"),
    "meta-version": (lambda d: _edit_meta(d, version=99), "version"),
    "meta-kind": (lambda d: _edit_meta(d, kind="drag_model"), "kind"),
    "meta-missing": (lambda d: (d / "meta.json").unlink(), "no meta.json"),
    # weights.npz
    "weights-flip-byte": (lambda d: _flip(d / "weights.npz"), "does not match"),
    "weights-truncated": (lambda d: _truncate(d / "weights.npz"), "does not match"),
    "weights-empty": (lambda d: (d / "weights.npz").write_bytes(b""), "does not match"),
    "weights-missing": (lambda d: (d / "weights.npz").unlink(), "no weights.npz"),
    "weights-garbage-rehashed": (lambda d: ((d / "weights.npz").write_bytes(b"PK\x03\x04junk"),
                                            _rehash(d)), "not a readable .npz"),
    "weights-nan-rehashed": (lambda d: _edit_weights(d, lambda w: w["W0"].__setitem__(
        (0, 0), np.nan)), "not finite"),
    "weights-object-rehashed": (_object_weights, "dtype object"),
    "weights-complex-rehashed": (lambda d: _edit_weights(d, lambda w: w.__setitem__(
        "W0", w["W0"] * (1 + 1j))), "real numbers"),
    "weights-extra-rehashed": (lambda d: _edit_weights(d, lambda w: w.__setitem__(
        "evil", np.zeros(3))), "unexpected"),
    "weights-shape-rehashed": (lambda d: _edit_weights(d, lambda w: w.__setitem__(
        "W0", w["W0"][:, :-1])), "do not match"),
    "weights-std-zero-rehashed": (lambda d: _edit_weights(d, lambda w: w["x_std"].__setitem__(
        0, 0.0)), "positive"),
}


class _Evil:
    """Unpickling this runs code (creates the marker file)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.makedirs, (self.marker,))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    f = {"tmp": str(root)}
    # a short flight log from the simulator, and its variants
    sim = root / "sim"
    assert cli_main(["simulate", "--scenario", "hover", "--duration", "0.6", "--out",
                     str(sim)]) == 0
    with np.load(sim / "log.npz") as data:
        log = {k: data[k] for k in data.files}

    def variant(name, **changes):
        path = root / f"log_{name}.npz"
        np.savez(path, **{**log, **changes})
        f[f"log_{name}"] = str(path)

    f["log"] = str(sim / "log.npz")
    T = log["t"].shape[0]
    variant("nan_v", v=np.full((T, 3), np.nan))
    variant("nan_q", q=np.full((T, 4), np.nan))
    variant("nan_thrust", thrust=np.full(T, np.nan), rotor_thrust=np.full((T, 4), np.nan))
    variant("complex", v=log["v"] + 1j)
    variant("mass_empty", mass=np.zeros(0))
    (root / "empty.npz").write_bytes(b"")
    f["empty_npz"] = str(root / "empty.npz")
    (root / "trunc.npz").write_bytes((sim / "log.npz").read_bytes()[:300])
    f["trunc_npz"] = str(root / "trunc.npz")
    np.savez(root / "noarrays.npz")
    f["noarrays_npz"] = str(root / "noarrays.npz")
    # an existing regular file (where a directory is expected)
    (root / "afile").write_text("keep me\n")
    f["afile"] = str(root / "afile")
    os.makedirs(root / "adir.npz")
    f["adir_npz"] = str(root / "adir.npz")
    # vehicles
    for name, body in {"mass_empty": "mass = []", "inertia_abc": 'inertia = "abc"',
                       "inertia_ragged": "inertia = [[1e-3, 2e-3], [3e-3]]",
                       "drag_nan": "drag = [nan, 0.0, 0.0]",
                       "drag_inf": "drag = [0.0, inf, 0.0]"}.items():
        (root / f"veh_{name}.toml").write_text(f"[vehicle]\n{body}\n")
        f[f"veh_{name}"] = str(root / f"veh_{name}.toml")
    # gains
    (root / "gains_nc.toml").write_text("[adaptive]\nn_c = 100000\n")
    f["gains_nc"] = str(root / "gains_nc.toml")
    (root / "gains_negdef.toml").write_text(
        "[observer]\nL = [[-4.0, 0.0, 0.0], [0.0, -4.0, 0.0], [0.0, 0.0, -4.0]]\n")
    f["gains_negdef"] = str(root / "gains_negdef.toml")
    # a tiny dataset for train
    from metacal.formats.dataset import save_dataset
    from metacal.sim import datagen

    save_dataset(root / "data.npz", datagen.generate(datagen.preset_config(
        "meta-learn", rollouts=4, seed=0, duration=(1.0, 1.5))))
    f["data"] = str(root / "data.npz")
    # crafted checkpoints
    for name, obj in {"evil": {"config": _Evil(str(root / "PWNED"))},
                      "wrong": {"config": {}, "net": 3}}.items():
        d = root / f"ckpt_{name}"
        d.mkdir()
        import torch

        torch.save(obj, d / "checkpoint.pt")
        f[f"ckpt_{name}"] = str(d)
    f["marker"] = str(root / "PWNED")
    (root / "ckpt_none").mkdir()
    f["ckpt_none"] = str(root / "ckpt_none")
    # tampered copies of the shipped model
    clean = root / "model_clean"
    shutil.copytree(rep.default_model_dir(), clean)
    f["model_clean"] = str(clean)
    for name, (edit, _) in MODEL_TAMPER.items():
        d = root / f"model_{name}"
        shutil.copytree(clean, d)
        edit(d)
        f[f"model_{name}"] = str(d)
    f["missing"] = str(root / "does-not-exist")
    # weights scaled by 1e300 (finite, rehashed): no finite feature bound
    big = root / "model_weights-1e300"
    shutil.copytree(clean, big)
    _edit_weights(big, lambda w: [w.__setitem__(k, w[k] * 1e300) for k in list(w)
                                  if k.startswith("W")])
    f["model_big"] = str(big)
    # logs: version stored as text, two samples only
    variant("version_text", version=np.array("2"))
    np.savez(root / "log_2.npz", **{k: (v[:2] if v.ndim and v.shape[0] == T else v)
                                     for k, v in log.items()})
    f["log_2"] = str(root / "log_2.npz")
    # an output directory holding the results of an earlier run
    old = root / "old"
    shutil.copytree(sim, old)
    f["old"] = str(old)
    f["old_snapshot"] = _snapshot(old)
    # settings files with sizes too large to allocate
    for name, body in {"seeds": 'seeds = 1000000000\nmethods = "do"\ngains_source = "paper"\n',
                       "hidden": 'hidden = "100000,100000"\n'}.items():
        (root / f"cfg_{name}.toml").write_text(body)
        f[f"cfg_{name}"] = str(root / f"cfg_{name}.toml")
    # a CSV flight record, its column map and broken variants
    names = {"p": ["x", "y", "z"], "v": ["vx", "vy", "vz"], "q": ["qw", "qx", "qy", "qz"],
             "omega": ["wx", "wy", "wz"]}
    header = ["time", *sum(names.values(), []), "thrust"]
    rows = np.column_stack([log["t"], log["p"], log["v"], log["q"], log["omega"],
                            log["thrust"]])
    (root / "rec.csv").write_text(",".join(header) + "\n" + "\n".join(
        ",".join(f"{x:.9g}" for x in r) for r in rows) + "\n")
    f["csv"] = str(root / "rec.csv")
    cols = "\n".join(f"{k} = {v!r}".replace("'", '"') for k, v in names.items())
    for name, body in {"good": f'[columns]\nt = "time"\n{cols}\nthrust = "thrust"\n',
                       "short": f'[columns]\nt = "time"\n{cols}\n',
                       "count": f'[columns]\nt = "time"\n{cols}\nthrust = "thrust"\n'
                                'accel = ["ax", "ay"]\n',
                       "absent": f'[columns]\nt = "time"\n{cols}\nthrust = "T_total"\n',
                       "unit": f'[columns]\nt = "time"\n{cols}\nthrust = "thrust"\n'
                               '[units]\nt = "minutes"\n',
                       "toml": "[columns\n",
                       "mass": f'[columns]\nt = "time"\n{cols}\nthrust = "thrust"\n'
                               '[vehicle]\nmass = "heavy"\n'}.items():
        (root / f"cols_{name}.toml").write_text(body)
        f[f"cols_{name}"] = str(root / f"cols_{name}.toml")
    return f


def _snapshot(directory) -> dict:
    """name -> bytes of every file under ``directory`` (what a refused run must not touch)."""
    d = Path(directory)
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def _old_intact(f):
    assert _snapshot(f["old"]) == f["old_snapshot"], "a refused run changed --out"
    assert not [p for p in Path(f["old"]).parent.iterdir() if p.name.startswith(".old.")], \
        "a refused run left a temporary beside --out"


def _out(name):
    return "{tmp}/out_" + name


EST = ["estimate", "--estimator", "do", "--log"]
SIM = ["simulate", "--scenario", "hover", "--duration", "0.2"]


def _marker_absent(f):
    assert not Path(f["marker"]).exists(), "the crafted checkpoint ran code"


def _cases() -> list[Case]:
    c = []
    # ---------------------------------------------------------------- security
    train = ["train", "--data", "{data}", "--epochs", "1", "--history", "1", "--support", "3",
             "--hidden", "4", "--no-progress"]
    c += [Case("train-resume-code-in-checkpoint", [*train, "--resume", "--out", "{ckpt_evil}"],
               2, "not a valid metacal checkpoint", check=_marker_absent),
          Case("train-resume-malformed-checkpoint", [*train, "--resume", "--out", "{ckpt_wrong}"],
               2, "not a metacal checkpoint"),
          Case("train-resume-without-checkpoint", [*train, "--resume", "--out", "{ckpt_none}"],
               2, "no checkpoint")]
    for name, (_, frag) in MODEL_TAMPER.items():
        model = "{model_" + name + "}"
        c += [Case(f"estimate-model-{name}", [*EST, "{log}", "--estimator", "meta-adapt-fc",
                                              "--model", model, "--out", _out("e")], 2, frag),
              Case(f"simulate-model-{name}", [*SIM, "--estimator", "meta-adapt-fc", "--model",
                                              model, "--out", _out("s")], 2, frag),
              Case(f"codegen-model-{name}", ["codegen", "--model", model, "--out", _out("c")],
                   2, frag)]
    # ---------------------------------------------------------------- --out is a file
    c += [Case("simulate-out-file", [*SIM, "--out", "{afile}"], 2, "not a directory"),
          Case("estimate-out-file", [*EST, "{log}", "--out", "{afile}"], 2, "not a directory"),
          Case("codegen-out-file", ["codegen", "--estimator", "do", "--out", "{afile}"], 2,
               "not a directory"),
          Case("codegen-out-below-file", ["codegen", "--estimator", "do", "--out",
                                          "{afile}/sub"], 2, "not a directory"),
          Case("train-out-file", [*train, "--out", "{afile}"], 2, "not a directory"),
          Case("datagen-out-directory", ["datagen", "--preset", "meta-learn", "--rollouts", "1",
                                         "--out", "{adir_npz}"], 2, "directory"),
          Case("datagen-out-below-file", ["datagen", "--preset", "meta-learn", "--rollouts",
                                          "1", "--out", "{afile}/d.npz"], 2, "not a directory"),
          Case("evaluate-out-file", ["evaluate", "--model", "{model_clean}", "--data", "{data}",
                                     "--out", "{afile}"], 2, "not a directory"),
          Case("verify-synthesize-below-file", ["verify", "--synthesize", "{afile}/g"], 2,
               "not a directory"),
          Case("bench-sim-out-file", ["bench", "sim", "--batch", "1", "--duration", "0.1",
                                      "--out", "{afile}"], 2, "not a directory"),
          Case("bench-estimators-out-file", ["bench", "estimators", "--repeat", "1", "--out",
                                             "{afile}"], 2, "not a directory"),
          Case("bench-datagen-out-file", ["bench", "datagen", "--rollouts", "1", "--out",
                                          "{afile}"], 2, "not a directory"),
          Case("demo-out-file", ["demo", "--quick", "--out", "{afile}"], 2, "not a directory"),
          Case("bench-table1-out-file", ["bench", "table1", "--methods", "do", "--seeds", "1",
                                         "--gains-source", "paper", "--duration", "0.2", "--out",
                                         "{afile}"], 2, "not a directory")]
    # ---------------------------------------------------------------- bad files
    c += [Case("estimate-empty-npz", [*EST, "{empty_npz}", "--out", _out("e")], 2,
               "not a readable"),
          Case("estimate-truncated-npz", [*EST, "{trunc_npz}", "--out", _out("e")], 2,
               "not a readable"),
          Case("estimate-npz-without-arrays", [*EST, "{noarrays_npz}", "--out", _out("e")], 2,
               "missing"),
          Case("estimate-log-mass-empty", [*EST, "{log_mass_empty}", "--out", _out("e")], 2,
               "mass"),
          Case("estimate-log-v-all-nan", [*EST, "{log_nan_v}", "--out", _out("e")], 2, "'v'"),
          Case("estimate-log-q-all-nan", [*EST, "{log_nan_q}", "--out", _out("e")], 2, "'q'"),
          Case("estimate-log-thrust-all-nan", [*EST, "{log_nan_thrust}", "--out", _out("e")], 2,
               "thrust"),
          Case("estimate-log-complex", [*EST, "{log_complex}", "--out", _out("e")], 2, "complex"),
          Case("bench-push-force-empty-npz", ["bench", "push", "--force-file", "{empty_npz}",
                                              "--out", _out("p")], 2, "force profile"),
          Case("bench-push-force-truncated-npz", ["bench", "push", "--force-file", "{trunc_npz}",
                                                  "--out", _out("p")], 2,
               "force profile")]
    # ---------------------------------------------------------------- bad vehicles, gains
    for name, frag in (("mass_empty", "mass"), ("inertia_abc", "inertia"),
                       ("inertia_ragged", "inertia"), ("drag_nan", "drag"),
                       ("drag_inf", "drag")):
        c.append(Case(f"simulate-vehicle-{name}", [*SIM, "--vehicle", "{veh_" + name + "}",
                                                   "--out", _out("s")], 2, frag))
    c += [Case("codegen-vehicle-inertia-abc", ["codegen", "--vehicle", "{veh_inertia_abc}",
                                               "--out", _out("c")], 2, "inertia"),
          Case("estimate-gains-n_c-huge", [*EST, "{log}", "--estimator", "meta-adapt-fc",
                                           "--gains", "{gains_nc}", "--out", _out("e")], 2,
               "n_c"),
          Case("estimate-gains-negative-definite-L", [*EST, "{log}", "--gains", "{gains_negdef}",
                                                      "--out", _out("e")], 2, "observer.L"),
          Case("verify-gains-negative-definite-L", ["verify", "--gains", "{gains_negdef}"], 2,
               "observer.L")]
    # ---------------------------------------------------------------- bad flags
    c += [Case("verify-kp-nan", ["verify", "--kp", "nan", "nan", "nan"], 2, "--kp"),
          Case("verify-kv-inf", ["verify", "--kv", "inf", "1", "1"], 2, "--kv"),
          Case("simulate-duration-1e9", [*SIM[:-2], "--duration", "1e9", "--out", _out("s")], 2,
               "memory"),
          Case("simulate-duration-1e-9", [*SIM[:-2], "--duration", "1e-9", "--out", _out("s")],
               2, "duration"),
          Case("datagen-rollouts-1e9", ["datagen", "--preset", "meta-learn", "--rollouts",
                                        "1000000000", "--out", "{tmp}/big.npz"], 2, "memory"),
          Case("bench-sim-batch-0", ["bench", "sim", "--batch", "0", "--out", _out("b")], 2,
               "--batch"),
          Case("bench-estimators-repeat-0", ["bench", "estimators", "--repeat", "0", "--out",
                                             _out("b")], 2, "--repeat"),
          Case("bench-datagen-rollouts-0", ["bench", "datagen", "--rollouts", "0", "--out",
                                            _out("b")], 2, "--rollouts"),
          Case("demo-missing-model", ["demo", "--quick", "--model", "{missing}", "--out",
                                      _out("d")], 2, "not found"),
          Case("bench-table1-missing-model", ["bench", "table1", "--model", "{missing}",
                                              "--methods", "do", "--seeds", "1",
                                              "--gains-source", "paper", "--duration", "0.2",
                                              "--out", _out("t1")], 2, "not found")]
    # ---------------------------------------------------------------- real-log commands
    tune = ["tune", "--estimators", "do", "--grid", "coarse", "--logs"]
    c += [Case("tune-log-missing", [*tune, "{missing}", "--out", _out("tu")], 2, "not found"),
          Case("tune-log-truncated", [*tune, "{trunc_npz}", "--out", _out("tu")], 2,
               "not a readable"),
          Case("tune-log-v-all-nan", [*tune, "{log_nan_v}", "--out", _out("tu")], 2, "'v'"),
          Case("tune-out-file", [*tune, "{log}", "--out", "{afile}"], 2, "not a directory"),
          Case("tune-estimator-unknown", ["tune", "--estimators", "kalman", "--logs", "{log}",
                                          "--out", _out("tu")], 2, "unknown estimator"),
          Case("tune-vehicle-inertia-abc", [*tune, "{log}", "--vehicle", "{veh_inertia_abc}",
                                            "--out", _out("tu")], 2, "inertia"),
          Case("tune-model-tampered", [*tune, "{log}", "--estimators", "meta-adapt-fc",
                                       "--model", "{model_meta-sha}", "--out", _out("tu")], 2,
               "does not match"),
          Case("docs-unknown-page", ["docs", "nosuchpage"], 2, "no page"),
          Case("log-missing", ["log", "info", "{missing}"], 2, "not found"),
          Case("log-empty-npz", ["log", "info", "{empty_npz}"], 2, "not a readable"),
          Case("log-q-all-nan", ["log", "info", "{log_nan_q}"], 2, "'q'"),
          Case("log-complex", ["log", "info", "{log_complex}"], 2, "complex"),
          Case("log-rate-negative", ["log", "info", "{log}", "--rate", "-5"], 2, "--rate"),
          Case("log-rate-nan", ["log", "info", "{log}", "--rate", "nan"], 2, "--rate"),
          Case("calibrate-log-missing", ["calibrate", "--logs", "{missing}", "--vehicle",
                                         "paper", "--out", "{tmp}/cal.toml"], 2, "not found"),
          Case("calibrate-log-empty", ["calibrate", "--logs", "{empty_npz}", "--vehicle",
                                       "paper", "--out", "{tmp}/cal.toml"], 2, "not a readable"),
          Case("calibrate-vehicle-mass-empty", ["calibrate", "--logs", "{log}", "--vehicle",
                                                "{veh_mass_empty}", "--out", "{tmp}/cal.toml"],
               2, "mass"),
          Case("calibrate-out-below-file", ["calibrate", "--logs", "{log}", "--vehicle", "paper",
                                            "--out", "{afile}/cal.toml"], 2, "not a directory"),
          Case("calibrate-out-preset", ["calibrate", "--logs", "{log}", "--vehicle", "paper"],
               2, "--out"),
          Case("calibrate-log-without-throttle", ["calibrate", "--logs", "{log}", "--vehicle",
                                                  "paper", "--out", "{tmp}/cal.toml"], 2,
               "no 'throttle'"),
          Case("calibrate-max-delay-nan", ["calibrate", "--logs", "{log}", "--vehicle", "paper",
                                           "--max-delay", "nan", "--out", "{tmp}/cal.toml"], 2,
               "--max-delay"),
          Case("export-out-file", ["export", "acados", "--out", "{afile}"], 2, "not a directory"),
          Case("export-vehicle-drag-nan", ["export", "acados", "--vehicle", "{veh_drag_nan}",
                                           "--out", _out("x")], 2, "drag"),
          Case("export-model-missing", ["export", "do-mpc", "--model", "{missing}", "--out",
                                        _out("x")], 2, "not found"),
          Case("export-model-tampered", ["export", "acados", "--model",
                                         "{model_weights-flip-byte}", "--out", _out("x")], 2,
               "does not match"),
          Case("import-ulog-not-a-ulog", ["import", "ulog", "{afile}", "--vehicle", "paper",
                                          "--out", "{tmp}/imp.npz"], 2, "ULog"),
          Case("import-ulog-missing", ["import", "ulog", "{missing}", "--vehicle", "paper",
                                       "--out", "{tmp}/imp.npz"], 2, "not found"),
          Case("import-ulog-no-vehicle", ["import", "ulog", "{afile}", "--out",
                                          "{tmp}/imp.npz"], 2, "--vehicle"),
          Case("import-out-directory", ["import", "csv", "{csv}", "--columns", "{cols_good}",
                                        "--vehicle", "paper", "--out", "{adir_npz}"], 2,
               "directory"),
          Case("import-out-below-file", ["import", "csv", "{csv}", "--columns", "{cols_good}",
                                         "--vehicle", "paper", "--out", "{afile}/l.npz"], 2,
               "not a directory"),
          Case("import-csv-no-columns", ["import", "csv", "{csv}", "--vehicle", "paper",
                                         "--out", "{tmp}/imp.npz"], 2, "--columns"),
          Case("import-csv-columns-missing", ["import", "csv", "{csv}", "--columns", "{missing}",
                                              "--vehicle", "paper", "--out", "{tmp}/imp.npz"],
               2, "not found"),
          Case("import-csv-columns-invalid-toml", ["import", "csv", "{csv}", "--columns",
                                                   "{cols_toml}", "--vehicle", "paper", "--out",
                                                   "{tmp}/imp.npz"], 2, "not valid TOML"),
          Case("import-csv-columns-no-thrust", ["import", "csv", "{csv}", "--columns",
                                                "{cols_short}", "--vehicle", "paper", "--out",
                                                "{tmp}/imp.npz"], 2, "lacks thrust"),
          Case("import-csv-columns-wrong-count", ["import", "csv", "{csv}", "--columns",
                                                  "{cols_count}", "--vehicle", "paper", "--out",
                                                  "{tmp}/imp.npz"], 2, "columns.accel"),
          Case("import-csv-columns-absent", ["import", "csv", "{csv}", "--columns",
                                             "{cols_absent}", "--vehicle", "paper", "--out",
                                             "{tmp}/imp.npz"], 2, "T_total"),
          Case("import-csv-columns-bad-unit", ["import", "csv", "{csv}", "--columns",
                                               "{cols_unit}", "--vehicle", "paper", "--out",
                                               "{tmp}/imp.npz"], 2, "units.t"),
          Case("import-csv-not-a-csv", ["import", "csv", "{empty_npz}", "--columns",
                                        "{cols_good}", "--vehicle", "paper", "--out",
                                        "{tmp}/imp.npz"], 2, "header row"),
          Case("import-csv-vehicle-bad", ["import", "csv", "{csv}", "--columns", "{cols_good}",
                                          "--vehicle", "{veh_inertia_ragged}", "--out",
                                          "{tmp}/imp.npz"], 2, "inertia")]
    # ---------------------------------------------------------------- issue 21, items 6-13
    ray = ["--backend", "ray", "--address", "127.0.0.1:1"]
    t1 = ["bench", "table1", "--methods", "do", "--seeds", "1", "--gains-source", "paper",
          "--duration", "0.2"]
    c += [  # sizes from flags and settings files, estimated before allocating
          Case("bench-sim-batch-1e9", ["bench", "sim", "--batch", "1000000000", "--out",
                                       _out("b")], 2, "memory"),
          Case("bench-sim-mujoco-batch-1e9", ["bench", "sim", "--plant", "mujoco", "--batch",
                                              "1000000000", "--out", _out("b")], 2, "memory"),
          Case("verify-basis-1e6", ["verify", "--basis", "1000000"], 2, "memory"),
          Case("bench-table1-config-seeds-1e9", ["bench", "table1", "--config", "{cfg_seeds}",
                                                 "--out", _out("t1")], 2, "memory"),
          Case("bench-push-seeds-1e9", ["bench", "push", "--methods", "do", "--seeds",
                                        "1000000000", "--out", _out("p")], 2, "memory"),
          Case("train-hidden-huge", [*train, "--hidden", "100000,100000", "--out", _out("tr")],
               2, "memory"),
          Case("train-config-hidden-huge", [*train[:-3], "--no-progress", "--config",
                                            "{cfg_hidden}", "--out", _out("tr")], 2, "memory"),
          # Ray: an address where nothing listens, a malformed one, a bad timeout
          Case("datagen-ray-unused-port", ["datagen", "--preset", "meta-learn", "--rollouts",
                                           "1", *ray, "--out", "{tmp}/r.npz"], 2,
               "cannot reach Ray"),
          Case("tune-ray-unused-port", [*tune, "{log}", *ray, "--out", _out("tu")], 2,
               "cannot reach Ray"),
          Case("bench-table1-ray-unused-port", [*t1, *ray, "--out", _out("t1")], 2,
               "cannot reach Ray"),
          Case("datagen-ray-address-malformed", ["datagen", "--preset", "meta-learn",
                                                 "--rollouts", "1", "--backend", "ray",
                                                 "--address", "no-port", "--out",
                                                 "{tmp}/r.npz"], 2, "expected auto"),
          Case("datagen-ray-timeout-bad", ["datagen", "--preset", "meta-learn", "--rollouts",
                                           "1", *ray, "--out", "{tmp}/r.npz"], 2,
               "METACAL_RAY_TIMEOUT", env={"METACAL_RAY_TIMEOUT": "soon"}),
          # tracebacks
          Case("import-csv-vehicle-mass-text", ["import", "csv", "{csv}", "--columns",
                                                "{cols_mass}", "--out", "{tmp}/imp.npz"], 2,
               "mass must be a positive number"),
          Case("verify-model-weights-1e300", ["verify", "--model", "{model_big}",
                                                "--envelope", "5"], 2,
               "feature-rate bound"),
          # silently accepted before
          Case("estimate-log-2-samples", [*EST, "{log_2}", "--out", _out("e")], 2,
               "fewer than"),
          Case("tune-log-2-samples", [*tune, "{log_2}", "--out", _out("tu")], 2, "fewer than"),
          Case("estimate-log-version-text", [*EST, "{log_version_text}", "--out", _out("e")],
               2, "'version' must be an integer"),
          Case("log-version-text", ["log", "info", "{log_version_text}"], 2,
               "'version' must be an integer"),
          Case("simulate-accel-vibration-1e308", [*SIM, "--accel-vibration", "1e308", "--out",
                                                  _out("s")], 2, "accel_vibration"),
          Case("simulate-vibration-freq-0", [*SIM, "--vibration-freq", "0", "--out",
                                             _out("s")], 2, "vibration_freq"),
          Case("datagen-vibration-freq-0", ["datagen", "--preset", "meta-learn", "--rollouts",
                                            "1", "--vibration-freq", "0", "--out",
                                            "{tmp}/v.npz"], 2, "vibration_freq"),
          Case("datagen-workers-1e5", ["datagen", "--preset", "meta-learn", "--rollouts", "1",
                                       "--workers", "100000", "--out", "{tmp}/w.npz"], 2,
               "workers"),
          Case("verify-dt-1e9", ["verify", "--dt", "1e9"], 2, "--dt"),
          Case("bench-sim-estimator-bogus", ["bench", "sim", "--estimator", "bogus", "--out",
                                             _out("b")], 2, "unknown estimator"),
          Case("bench-sim-threads-0", ["bench", "sim", "--threads", "0", "--out", _out("b")],
               2, "--threads"),
          Case("bench-sim-processes-0", ["bench", "sim", "--processes", "0", "--out",
                                         _out("b")], 2, "--processes"),
          # outputs: every check before the first write; results are never overwritten
          Case("simulate-export-log-directory-force", [*SIM, "--export-log", "{adir_npz}",
                                                       "--out", "{old}", "--force"], 2,
               "--export-log", check=_old_intact),
          Case("simulate-export-log-below-file-force", [*SIM, "--export-log", "{afile}/l.npz",
                                                        "--out", "{old}", "--force"], 2,
               "not a directory", check=_old_intact),
          Case("simulate-out-holds-results", [*SIM, "--out", "{old}"], 2, "--force",
               check=_old_intact),
          Case("estimate-out-holds-results", [*EST, "{log}", "--out", "{old}"], 2, "--force",
               check=_old_intact),
          Case("codegen-out-holds-results", ["codegen", "--estimator", "do", "--out", "{old}"],
               2, "--force", check=_old_intact),
          Case("bench-estimators-out-holds-results", ["bench", "estimators", "--repeat", "1",
                                                      "--out", "{old}"], 2, "--force",
               check=_old_intact),
          Case("export-out-holds-results", ["export", "acados", "--out", "{old}"], 2,
               "--force", check=_old_intact),
          Case("tune-out-holds-results", [*tune, "{log}", "--out", "{old}"], 2, "--force",
               check=_old_intact),
          Case("simulate-bad-vehicle-force-keeps-out", [*SIM, "--vehicle", "{veh_drag_nan}",
                                                        "--out", "{old}", "--force"], 2,
               "drag", check=_old_intact)]
    return c


CASES = _cases()


def _param(case: Case):
    marks = [pytest.mark.xfail(strict=True, reason=case.xfail)] if case.xfail else []
    return pytest.param(case, id=case.id, marks=marks)


class _Hang(Exception):
    pass


@pytest.fixture
def time_limit():
    """A case that hangs fails after 60 s instead of blocking the suite."""
    import signal

    def _raise(*_):
        raise _Hang("case did not finish within 60 s")

    old = signal.signal(signal.SIGALRM, _raise)
    signal.alarm(60)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


@pytest.mark.parametrize("case", [_param(c) for c in CASES])
def test_bad_input_table(case, files, capsys, monkeypatch, time_limit):
    for key, val in case.env.items():
        monkeypatch.setenv(key, val)
    argv = [a.format(**files) for a in case.argv]
    try:
        code = cli_main(argv)
    except SystemExit as exc:      # argparse: bad flag value
        code = exc.code
    err = [line for line in capsys.readouterr().err.replace("\r", "\n").splitlines()
           if line.strip()]
    assert code == case.code, err
    assert len(err) == 1, err
    assert err[0].startswith(f"metacal {argv[0]}") and case.fragment in err[0], err
    assert "Traceback" not in err[0]
    if case.check is not None:
        case.check(files)
    assert Path(files["afile"]).read_text() == "keep me\n"


def test_table_covers_every_subcommand():
    from metacal.cli import COMMANDS

    covered = {c.argv[0] for c in CASES}
    assert set(COMMANDS) - {"bench"} <= covered | {"demo"}
    assert {c.argv[1] for c in CASES if c.argv[0] == "bench"} >= {"sim", "estimators",
                                                                  "datagen", "push", "table1"}


def test_casadi_files_in_a_model_dir_are_never_read(files, tmp_path):
    """A corrupted or malicious ``phi.casadi`` (one flipped byte segfaulted the loader; an
    external reference loaded a shared library) changes nothing: it is never opened."""
    clean, bad = Path(files["model_clean"]), tmp_path / "model"
    shutil.copytree(clean, bad)
    (bad / "phi.casadi").write_bytes(b"\x00" * 64 + b"external libevil.so" + b"\xff" * 64)
    outs = []
    for model in (clean, bad):
        out = tmp_path / f"est_{model.name}"
        assert cli_main([*EST, files["log"], "--estimator", "meta-adapt-fc", "--model",
                         str(model), "--out", str(out)]) == 0
        with np.load(out / "estimates.npz") as f:
            outs.append(f["d_hat"])
    np.testing.assert_array_equal(outs[0], outs[1])
    opened = []
    real_open = open

    def spy(path, *a, **k):
        opened.append(str(path))
        return real_open(path, *a, **k)

    import builtins

    orig = builtins.open
    builtins.open = spy
    try:
        rep.load_representation(bad)
        rep.load_drag_model(rep.default_drag_dir())
    finally:
        builtins.open = orig
    assert not [p for p in opened if p.endswith(".casadi")]


def test_tampered_drag_model_is_one_line_error(tmp_path):
    from metacal import MetacalError

    edits = {name: MODEL_TAMPER[name][0] for name in (
        "meta-sha", "meta-truncated", "weights-flip-byte", "weights-nan-rehashed",
        "weights-object-rehashed", "weights-shape-rehashed")}
    edits["kind-phi"] = lambda d: _edit_meta(d, kind="phi")
    edits["output-tanh"] = lambda d: _edit_meta(d, **{"architecture.output_activation": "tanh"})
    for name, edit in edits.items():
        d = tmp_path / name
        shutil.copytree(rep.default_drag_dir(), d)
        edit(d)
        with pytest.raises(MetacalError) as info:
            rep.load_drag_model(d)
        assert len(str(info.value).splitlines()) == 1


def test_one_line_from_a_real_process(files):
    """The same contract through the installed entry point (no in-process shortcuts)."""
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-m", "metacal", "codegen", "--model",
                          files["model_weights-flip-byte"], "--out", files["tmp"] + "/o"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert "does not match" in res.stderr


def test_zip_helper_sanity(files):
    """The truncated-archive fixture really is a broken zip (the case tests what it says)."""
    with pytest.raises(zipfile.BadZipFile):
        zipfile.ZipFile(files["trunc_npz"])
