"""Figure 8/9-style panels of a run (matplotlib is an optional dependency, imported lazily)."""

from __future__ import annotations

from typing import Any

import numpy as np

from control_core.errors import ConfigError


def plot_run(trace: dict[str, np.ndarray], path: str, title: str = "") -> None:
    """Tension (measured, estimated, true, reference) and both roll speeds with their errors."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise ConfigError("--plot needs matplotlib: pip install 'r2r-supervisor[plot]'") from exc
    t = trace["t_s"]
    fig, ax = plt.subplots(3, 2, figsize=(13, 9), sharex=True)
    a: Any = ax
    a[0, 0].plot(t, trace["tension_meas_n"], lw=0.3, color="tab:blue", label="load cell")
    a[0, 0].plot(t, trace["tension_est_n"], lw=0.8, color="tab:orange", label="estimate")
    a[0, 0].plot(t, trace["tension_true_n"], lw=0.8, color="k", label="true")
    a[0, 0].plot(t, trace["tension_ref_n"], "--", lw=0.8, color="tab:red", label="set point")
    a[0, 0].set_ylabel("tension [N]")
    a[0, 0].legend(loc="upper right", fontsize=8)
    a[0, 1].plot(t, trace["tension_true_n"] - trace["tension_ref_n"], lw=0.6, color="k")
    a[0, 1].axhline(0.02, ls=":", color="r")
    a[0, 1].axhline(-0.02, ls=":", color="r")
    a[0, 1].set_ylabel("true tension error [N]")
    for row, axis in ((1, "u"), (2, "r")):
        name = "unwinder" if axis == "u" else "rewinder"
        a[row, 0].plot(t, trace[f"omega_{axis}_rad_s"], lw=0.8, label="true")
        a[row, 0].plot(t, trace[f"omega_{axis}_ref_rad_s"], "--", lw=0.8, label="reference")
        a[row, 0].set_ylabel(f"ω {name} [rad/s]")
        a[row, 0].legend(loc="upper right", fontsize=8)
        a[row, 1].plot(t, trace[f"omega_{axis}_rad_s"] - trace[f"omega_{axis}_ref_rad_s"], lw=0.6)
        a[row, 1].set_ylabel(f"ω {name} error [rad/s]")
    for col in (0, 1):
        a[2, col].set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
