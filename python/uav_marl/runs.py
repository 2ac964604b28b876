"""What a ``uav-marl train`` run folder holds, read from Python (``uav_marl.train`` makes one)."""

from __future__ import annotations

import csv
import math
import os

import numpy as np


def load_metrics(run_dir: str | os.PathLike, *, as_frame: bool | None = None):
    """The training log of a run folder (``metrics.csv``, one row per
    ``train.log_every_episodes``): a pandas ``DataFrame`` when pandas is installed (or
    ``as_frame=True``), else a dict of numpy arrays, one per column (``episodes``,
    ``mean_return``, ``completion_rate``, ...; NaN where a quantity was not logged)."""
    path = os.path.join(os.fspath(run_dir), "metrics.csv")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{run_dir} is not a run folder with a training log (no {path})")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
        columns = list(rows[0]) if rows else []
    if not columns:
        with open(path) as f:
            columns = f.readline().strip().split(",")

    def number(text: str) -> float:
        try:
            return float(text)
        except ValueError:
            return math.nan

    arrays = {
        c: np.array([number(r[c]) for r in rows], dtype=np.int64 if c == "episodes" else np.float64) for c in columns
    }
    if as_frame is None:
        try:
            import pandas  # noqa: F401
        except ImportError:
            as_frame = False
        else:
            as_frame = True
    if as_frame:
        import pandas

        return pandas.DataFrame(arrays)
    return arrays
