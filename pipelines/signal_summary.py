"""A per-signal summary of a canonical log: what an engineer checks first when a log arrives."""

from __future__ import annotations

import numpy as np
import pandas as pd

from logtools.glossary import GLOSSARY


def signal_summary(frame: pd.DataFrame) -> pd.DataFrame:
    """One row per canonical column of ``frame`` (a ``logtools.read_log`` result).

    Columns: signal, unit (SI, from the glossary), valid_pct (non-NaN share of the time base [%]),
    min, mean, max (over valid samples, in the unit), gaps (number of gaps reported by the resampler
    in ``frame.attrs["gaps"]``).
    """
    gaps = frame.attrs.get("gaps", []) or []
    gap_count: dict[str, int] = {}
    for gap in gaps:
        gap_count[gap["signal"]] = gap_count.get(gap["signal"], 0) + 1
    rows = []
    for name in frame.columns:
        values = frame[name].to_numpy(dtype=float)
        valid = values[np.isfinite(values)]
        entry = GLOSSARY.get(name)
        rows.append({
            "signal": name,
            "unit": entry.unit if entry is not None else "",
            "valid_pct": 100.0 * valid.size / max(values.size, 1),
            "min": float(valid.min()) if valid.size else float("nan"),
            "mean": float(valid.mean()) if valid.size else float("nan"),
            "max": float(valid.max()) if valid.size else float("nan"),
            "gaps": gap_count.get(name, 0),
        })
    return pd.DataFrame(rows, columns=["signal", "unit", "valid_pct", "min", "mean", "max", "gaps"])
