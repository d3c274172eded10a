"""The valve angle against the time step, per episode, as in the paper's Fig. 5 (PNG; needs matplotlib).

The same traces always go to a CSV, so a machine without matplotlib still has the figure's data.
"""

from __future__ import annotations

import csv
import math
import os


def write_valve_csv(traces: dict, path: str) -> str:
    """traces: {label: [valve angle at step 0..T]} -> CSV with one column per label."""
    labels = list(traces)
    n = max((len(v) for v in traces.values()), default=0)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step"] + labels)
        for k in range(n):
            w.writerow([k] + [f"{traces[lab][k]:.6f}" if k < len(traces[lab]) else "" for lab in labels])
    return path


def plot_valve(traces: dict, path: str, title: str = "", target: float = math.pi) -> str | None:
    """Writes the PNG and returns its path, or returns None when matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, values in traces.items():
        ax.plot(range(len(values)), values, label=label, linewidth=1.2)
    for sign in (1, -1):
        ax.axhline(sign * target, color="k", linestyle="--", linewidth=0.8)
    ax.set_xlabel("time step (0.1 s)")
    ax.set_ylabel("valve angle (rad)")
    if title:
        ax.set_title(title)
    if len(traces) <= 10:
        ax.legend(fontsize=7)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
