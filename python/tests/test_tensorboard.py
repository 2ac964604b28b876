"""TensorBoard's own event reader finds every scalar of a short training's `metrics.csv`, row
for row, also after the run was resumed (the event file is rewritten from the log then)."""

import csv
import math
import struct

from conftest import SMOKE, need, uav_marl_cli

def _f32(x: float) -> float:
    return struct.unpack("f", struct.pack("f", x))[0]


def test_the_event_file_holds_every_scalar_of_the_log(tmp_path):
    event_accumulator = need("tensorboard.backend.event_processing.event_accumulator")
    out = tmp_path / "run"
    uav_marl_cli("train", *SMOKE, "--eval-episodes", "10", "--episodes", "300", "--out", str(out))
    uav_marl_cli("train", "--eval-episodes", "10", "--resume", str(out), "--episodes", "500")
    with open(out / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= 5, rows
    files = sorted(p.name for p in out.iterdir() if "tfevents" in p.name)
    assert len(files) == 1, files
    acc = event_accumulator.EventAccumulator(str(out), size_guidance={event_accumulator.SCALARS: 0})
    acc.Reload()
    columns = [c for c in rows[0] if c != "episodes"]
    assert sorted(acc.Tags()["scalars"]) == sorted(columns)
    for column in columns:
        events = acc.Scalars(column)
        assert [e.step for e in events] == [int(r["episodes"]) for r in rows], column
        for event, row in zip(events, rows):
            want = _f32(float(row[column]))
            if math.isnan(want):
                assert math.isnan(event.value), (column, row["episodes"])
            else:
                assert event.value == want, (column, row["episodes"], event.value, want)
