"""Read a run's logs: the CSV logger's scalars, a wandb offline run's history, and the diagnostics' files.

The recipes log through TorchRL's ``CSVLogger``: one file per metric,
``<run>/<exp_name>/scalars/<group>/<name>.csv``, each line ``frame,value``; with
``logger.backend=wandb`` a run's rows are in ``<run>/wandb/[offline-]run-*/run-*.wandb``.
"""

from __future__ import annotations

import csv
import json
import os
import struct
from pathlib import Path

import numpy as np

__all__ = [
    "read_eval_positions",
    "read_run_scalars",
    "read_scalars",
    "read_snapshot",
    "read_wandb_scalars",
]

def read_scalars(run_dir: str | os.PathLike) -> dict[str, np.ndarray]:
    """Every metric logged under ``run_dir``, as ``name -> (n, 2)`` arrays of ``(frame, value)``.

    A metric's name is its path below the ``scalars`` folder without ``.csv``
    (``"eval/episode_return"``). Rows are sorted by frame; a frame logged twice (a resumed run)
    keeps its last value.

    Raises:
        FileNotFoundError: if ``run_dir`` holds no ``scalars`` folder.
    """
    run_dir = Path(run_dir)
    folders = sorted(p for p in run_dir.rglob("scalars") if p.is_dir())
    if not folders:
        raise FileNotFoundError(f"no 'scalars' folder of a CSV log under {run_dir}")
    metrics: dict[str, np.ndarray] = {}
    for folder in folders:
        for path in sorted(folder.rglob("*.csv")):
            rows = np.loadtxt(path, delimiter=",", ndmin=2)
            if rows.size == 0:
                continue
            name = path.relative_to(folder).with_suffix("").as_posix()
            frames, index = np.unique(rows[::-1, 0], return_index=True)  # last value per frame
            metrics[name] = np.stack([frames, rows[::-1, 1][index]], axis=1)
    return metrics


_LOG_BLOCK, _LOG_HEADER = 32768, 7
_WANDB_MAGIC = b":W&B"


def _wandb_records(path: Path) -> list[bytes]:
    """The raw records of a ``.wandb`` file: LevelDB-log framing (32 KiB blocks, 7-byte headers).

    A record header is ``crc32 (4) | length (2) | type (1)``; type 1 is a whole record, 2 / 3 / 4
    its first, middle and last fragments. A file still being written ends mid-record: the tail
    is dropped.
    """
    data = path.read_bytes()
    if data[:4] != _WANDB_MAGIC:
        raise ValueError(f"{path} is not a wandb transaction log (no {_WANDB_MAGIC!r} header)")
    records, pending, offset = [], b"", _LOG_HEADER  # the file header sits in the first block
    while offset + _LOG_HEADER <= len(data):
        left = _LOG_BLOCK - offset % _LOG_BLOCK
        if left < _LOG_HEADER:  # a block's trailer too short for a header is padding
            offset += left
            continue
        _, length, kind = struct.unpack("<IHB", data[offset : offset + _LOG_HEADER])
        start = offset + _LOG_HEADER
        if kind == 0 or start + length > len(data):
            break
        chunk, offset = data[start : start + length], start + length
        if kind == 1:
            records.append(chunk)
        elif kind == 2:
            pending = chunk
        elif kind == 3:
            pending += chunk
        elif kind == 4:
            records.append(pending + chunk)
            pending = b""
    return records


def _wandb_history_rows(path: Path) -> list[dict]:
    """The rows ``wandb.log`` wrote into one ``.wandb`` file, as ``{key: value}`` dicts.

    Raises:
        ValueError: if wandb is missing or the file is not a log this reader understands.
    """
    try:
        from wandb.proto import wandb_internal_pb2
    except ImportError as err:
        raise ValueError(f"reading {path} needs the wandb package ({err})") from None
    rows = []
    for raw in _wandb_records(path):
        record = wandb_internal_pb2.Record()
        try:
            record.ParseFromString(raw)
        except Exception as err:  # protobuf's DecodeError, or a format wandb changed
            raise ValueError(f"{path} is not a wandb transaction log this reader understands: {err}") from None
        if record.WhichOneof("record_type") == "history":
            rows.append(
                {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in record.history.item}
            )
    return rows


def _wandb_run_files(run_dir: Path) -> list[Path]:
    """The ``run-<id>.wandb`` logs of the wandb runs under ``run_dir`` (offline or online), oldest first."""
    files = {
        path.resolve() for path in run_dir.rglob("run-*.wandb")
        if path.parent.name.startswith(("offline-run-", "run-"))
    }
    # Folder names are [offline-]run-<YYYYMMDD_HHMMSS>-<id>: order by the time stamp.
    return sorted(files, key=lambda path: path.parent.name.split("run-", 1)[1])


def read_wandb_scalars(run_dir: str | os.PathLike) -> dict[str, np.ndarray]:
    """Every scalar of the wandb runs under ``run_dir``, as :func:`read_scalars` returns them.

    Why: ``logger.backend=wandb`` (the sweeps) writes no CSV, and an offline run keeps its rows
    only in its binary ``run-<id>.wandb`` transaction log (no ``wandb-summary.json`` before a
    sync; an online run keeps the same log locally). This reads that log with wandb's own
    protobuf classes, without the network or the wandb service. TorchRL's ``WandbLogger`` logs
    each metric ``group/name`` beside its step in ``group/step``; without one, wandb's ``_step``
    is used. The log format is wandb's internal one: if a future wandb changes it, this raises a
    ``ValueError`` and the report lists the run as skipped (CSV logs stay the reliable path).

    Raises:
        FileNotFoundError: if ``run_dir`` holds no ``[offline-]run-*/run-*.wandb`` file.
        ValueError: if a log cannot be read.
    """
    files = _wandb_run_files(Path(run_dir))
    if not files:
        raise FileNotFoundError(f"no wandb run ([offline-]run-*/run-*.wandb) under {run_dir}")
    series: dict[str, list[tuple[float, float]]] = {}
    for path in files:  # a resumed run appends a new run folder: later rows win
        for row in _wandb_history_rows(path):
            for key, value in row.items():
                if key.startswith("_") or key == "step" or key.endswith("/step"):
                    continue
                if not isinstance(value, (int, float)) or isinstance(value, bool):
                    continue
                prefix, sep, _ = key.rpartition("/")
                step = row.get(f"{prefix}{sep}step", row.get("_step"))
                if step is not None:
                    series.setdefault(key, []).append((float(step), float(value)))
    metrics = {}
    for name, rows in series.items():
        rows = np.asarray(rows, dtype=np.float64)
        frames, index = np.unique(rows[::-1, 0], return_index=True)
        metrics[name] = np.stack([frames, rows[::-1, 1][index]], axis=1)
    return metrics


def read_run_scalars(run_dir: str | os.PathLike) -> tuple[dict[str, np.ndarray], str]:
    """A run's scalars and where they came from: ``"csv"`` (preferred) or ``"wandb"``.

    Raises:
        FileNotFoundError: if the run has neither a CSV log nor a wandb offline run.
    """
    try:
        return read_scalars(run_dir), "csv"
    except FileNotFoundError:
        pass
    try:
        return read_wandb_scalars(run_dir), "wandb"
    except FileNotFoundError:
        raise FileNotFoundError(f"no CSV log (*/scalars/) and no wandb run under {run_dir}") from None


def read_eval_positions(path: str | os.PathLike) -> np.ndarray:
    """The mazes' final evaluation positions a run wrote (``eval_positions.csv``): ``(n, 4)`` rows ``frames, episode, x, y``."""
    with open(path, newline="") as file:
        rows = [row for row in csv.reader(file) if row and row[0] != "frames"]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)


def read_snapshot(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A ``least_snapshot_<frame>.npz`` of :class:`~torchrl_least.training.ReplaySnapshot`: ``q``, ``td_error``, ``frames``."""
    with np.load(path) as data:
        return {key: data[key] for key in data.files}
