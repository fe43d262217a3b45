"""Flight logs -> training datasets (``metacal train --logs``; ``docs/formats.md``).

A *task* is a fixed-length chunk of one flight: every run of usable samples of a log (valid,
finite support and query labels) is cut into chunks of ``chunk`` samples (the last, shorter
piece is kept when it has at least ``min_chunk`` samples); each chunk is one rollout of the
dataset (:mod:`metacal.formats.dataset`), padded with its last sample up to the longest chunk.

Labels: the support labels ``d_meas`` are what an estimator has online on the chosen sensing
track (:func:`metacal.formats.flightlog.disturbance_measurement`); the query labels (the
dataset's ``d_true`` key) are ``d_true`` when every log has it, else ``d_ref``
(:func:`metacal.formats.flightlog.scoring_reference`: non-causal, zero-phase low-passed,
cleaner than anything available online). ``x_true`` holds the *measured* state
``[p, v, q, omega]`` (a real log has no true state). ``thrust_prev_k`` is the thrust applied
over ``[t_{k-1}, t_k)``, taken from the whole log before chunking. Validation is split by
flight, never by time inside one flight (:func:`split_by_flight`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.formats import flightlog as fl
from metacal.formats.dataset import DATASET_FORMAT, DATASET_VERSION, save_dataset

LOG_RECIPE = {"signals": ("v", "thrust_acc", "d_meas_prev"), "history": 10, "k": 13,
              "constant_feature": True, "per_axis": True, "linear": 1, "offset": 1.0,
              "prior": True, "lam": 1.0, "epochs": 200}
"""The training configuration ``metacal train --logs`` defaults to (docs/science.md: what
held up on realistic logs held out by flight condition); each entry can be overridden by its
flag (:class:`metacal.training.train.TrainConfig` fields)."""

_PER_SAMPLE = ("p", "v", "q", "omega", "accel", "thrust", "thrust_prev", "x_true", "d_true",
               "d_meas")


def _runs(ok: np.ndarray) -> list[tuple[int, int]]:
    out, k, T = [], 0, ok.shape[0]
    while k < T:
        if ok[k]:
            j = k
            while j < T and ok[j]:
                j += 1
            out.append((k, j))
            k = j
        else:
            k += 1
    return out


def chunk_log(log: fl.FlightLog, track: str, labels: str = "auto", chunk: int = 250,
              min_chunk: int = 50) -> tuple[list[dict], str]:
    """The chunks of one log as per-sample dicts (module docstring) and the label name."""
    if chunk < 2 or min_chunk < 2 or min_chunk > chunk:
        raise MetacalError("need 2 <= min_chunk <= chunk")
    if track == "imu" and not log.has_accel:
        raise MetacalError(f"{log.path}: the imu track needs an accelerometer")
    thrust = log.collective_thrust()
    d_meas = fl.disturbance_measurement(log, track)
    name, ref = fl.scoring_reference(log, labels)
    thrust_prev = np.concatenate([thrust[:1], thrust[:-1]])
    accel = log["accel"] if "accel" in log else np.full((log.samples, 3), np.nan)
    x_meas = np.concatenate([log["p"], log["v"], log["q"], log["omega"]], axis=1)
    ok = (log.valid & np.isfinite(d_meas).all(1) & np.isfinite(ref).all(1)
          & np.isfinite(x_meas).all(1) & np.isfinite(thrust) & np.isfinite(thrust_prev))
    if track == "imu":
        ok &= np.isfinite(accel).all(1)
    full = {"p": log["p"], "v": log["v"], "q": log["q"], "omega": log["omega"],
            "accel": accel, "thrust": thrust, "thrust_prev": thrust_prev, "x_true": x_meas,
            "d_true": ref, "d_meas": d_meas}
    chunks = []
    for a, b in _runs(ok):
        for s in range(a, b, chunk):
            e = min(s + chunk, b)
            if e - s >= min_chunk:
                chunks.append({k: v[s:e] for k, v in full.items()})
    return chunks, name


def logs_to_dataset(logs: list[fl.FlightLog], track: str, labels: str = "auto",
                    chunk: int = 250, min_chunk: int = 50) -> dict:
    """Dataset arrays (:mod:`metacal.formats.dataset`) from flight logs of one vehicle and one
    rate; ``labels`` ``auto`` uses ``d_true`` only when every log has it."""
    if not logs:
        raise MetacalError("no flight logs given")
    if labels == "auto":
        labels = "d_true" if all("d_true" in log for log in logs) else "d_ref"
    dts = {round(log.dt, 9) for log in logs}
    masses = {log.mass for log in logs}
    if len(dts) > 1:
        raise MetacalError(f"logs have different sample times {sorted(dts)} s: resample them "
                           "to one rate (--rate)")
    if len(masses) > 1:
        raise MetacalError(f"logs have different masses {sorted(masses)} kg: one vehicle only")
    chunks, per_log = [], {}
    for log in logs:
        c, _ = chunk_log(log, track, labels, chunk, min_chunk)
        per_log[log.path] = len(c)
        chunks += c
    if not chunks:
        raise MetacalError(f"no usable chunk of at least {min_chunk} valid samples in the logs")
    T = max(c["v"].shape[0] for c in chunks)
    B = len(chunks)
    arrays = {}
    for key in _PER_SAMPLE:
        tail = chunks[0][key].shape[1:]
        arr = np.empty((B, T) + tail)
        for b, c in enumerate(chunks):
            n = c[key].shape[0]
            arr[b, :n] = c[key]
            arr[b, n:] = c[key][n - 1]
        arrays[key] = arr
    dt = float(logs[0].dt)
    config = {"preset": "logs", "seed": None, "source": "flight logs", "track": track,
              "labels": labels, "chunk": chunk, "min_chunk": min_chunk,
              "chunks_per_log": per_log}
    arrays.update({"t": np.arange(T) * dt, "length": np.array([c["v"].shape[0] for c in chunks]),
                   "dt": np.array(dt), "mass": np.array(float(logs[0].mass)),
                   "track": np.array(track), "config": np.array(json.dumps(config)),
                   "format": np.array(DATASET_FORMAT), "version": np.array(DATASET_VERSION)})
    return arrays


def split_by_flight(paths: list, val_paths: list | None) -> tuple[list, list]:
    """Training and validation logs: ``val_paths`` when given, else every fifth log counted
    from the last (at least one; at least two logs needed). Never a split inside a flight."""
    paths = list(paths)
    if val_paths:
        overlap = {str(p) for p in paths} & {str(p) for p in val_paths}
        if overlap:
            raise MetacalError(f"log(s) both in training and validation: {sorted(overlap)}")
        return paths, list(val_paths)
    if len(paths) < 2:
        raise MetacalError("validation is split by flight: give at least 2 logs or --val-logs")
    val_idx = set(range(len(paths) - 1, -1, -5))
    return ([p for i, p in enumerate(paths) if i not in val_idx],
            [p for i, p in enumerate(paths) if i in val_idx])


def write_log_datasets(train_logs: list[fl.FlightLog], val_logs: list[fl.FlightLog],
                       directory: str | Path, track: str, labels: str = "auto",
                       chunk: int = 250, min_chunk: int = 50) -> tuple[Path, Path]:
    """Write ``directory/train.npz`` and ``directory/val.npz`` (atomic) from the logs; the
    label choice is made over all logs together. Returns the two paths."""
    if labels == "auto":
        labels = ("d_true" if all("d_true" in log for log in (*train_logs, *val_logs))
                  else "d_ref")
    directory = Path(directory)
    paths = directory / "train.npz", directory / "val.npz"
    save_dataset(paths[0], logs_to_dataset(train_logs, track, labels, chunk, min_chunk))
    save_dataset(paths[1], logs_to_dataset(val_logs, track, labels, chunk, min_chunk))
    return paths
