"""PNG figures: learning curves of a training run, and the Table 1 comparison."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

SCENARIO_COLOURS = {True: "tab:green", False: "tab:red"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def learning_curves(path: Path, curves: Sequence[dict[str, Any]], title: str = "") -> Path:
    """Episode return and crash rate against env steps, one line per run.

    Args:
        curves: per run {"label", "sharing", "env_steps" (K,), "mean_return" (K,),
            "crash_rate" (K,), "loss" (K,)} (NaN where no episode ended in a bin).
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4), constrained_layout=True)
    for curve in curves:
        colour = SCENARIO_COLOURS[bool(curve["sharing"])]
        for ax, key in zip(axes, ("mean_return", "crash_rate", "loss"), strict=True):
            ax.plot(curve["env_steps"], curve[key], color=colour, alpha=0.6, lw=1)
    for sharing, colour in SCENARIO_COLOURS.items():
        if any(bool(c["sharing"]) == sharing for c in curves):
            axes[0].plot([], [], color=colour, label="with sharing" if sharing else
                         "without sharing")
    axes[0].legend(loc="lower right")
    for ax, label in zip(axes, ("training episode return", "training crash rate",
                                "TD loss (Huber)"), strict=True):
        ax.set_xlabel("env steps (per run)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[2].set_yscale("log")
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def table1_comparison(path: Path, labels: Sequence[str], ours: dict[str, np.ndarray],
                      paper: dict[str, np.ndarray], title: str = "") -> Path:
    """Bars per case: our nominal reward (mean +- s.e. over seeds) beside the paper's.

    Args:
        labels: (10,) case labels.
        ours, paper: {"sharing_mean", "sharing_se", "no_sharing_mean", "no_sharing_se"} (10,).
    """
    plt = _pyplot()
    x = np.arange(len(labels))
    width = 0.2
    fig, ax = plt.subplots(figsize=(13, 4.5), constrained_layout=True)
    bars = (("paper, with sharing", paper, "sharing", -1.5, "#a6dba0"),
            ("ours, with sharing", ours, "sharing", -0.5, "tab:green"),
            ("paper, without sharing", paper, "no_sharing", 0.5, "#f4a582"),
            ("ours, without sharing", ours, "no_sharing", 1.5, "tab:red"))
    for label, source, key, offset, colour in bars:
        if f"{key}_mean" not in source:
            continue
        ax.bar(x + offset * width, source[f"{key}_mean"], width, yerr=source[f"{key}_se"],
               label=label, color=colour, capsize=2)
    ax.set_xticks(x, labels, rotation=20)
    ax.set_ylabel("cumulative reward, nominal start")
    ax.axhline(0, color="black", lw=0.5)
    ax.legend(ncols=2, fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
