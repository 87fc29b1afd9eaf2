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


def _step_axis(ax) -> None:
    """Env-step counts in engineering notation ("50k", "1.2M") and at most 6 ticks, so that
    large counts do not run together (matplotlib prints up to 1e6 in full by default)."""
    from matplotlib.ticker import EngFormatter, MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10], integer=True))
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))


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
        _step_axis(ax)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[2].set_yscale("log")
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def table1_comparison(path: Path, labels: Sequence[str], ours: dict[str, np.ndarray],
                      paper: dict[str, np.ndarray], title: str = "") -> Path:
    """Bars per case: our nominal reward beside the paper's, with error bars.

    Args:
        labels: (10,) case labels.
        ours, paper: {"sharing_mean", "sharing_se", "no_sharing_mean", "no_sharing_se"} (10,),
            and optionally "{sharing,no_sharing}_ci_low/_ci_high" (10,): then the error bars
            are that interval (asymmetric; none where it is NaN), else +- the standard error.
    """
    plt = _pyplot()
    x = np.arange(len(labels))
    width = 0.2
    fig, ax = plt.subplots(figsize=(13, 4.8), constrained_layout=True)
    bars = (("paper, with sharing", paper, "sharing", -1.5, "#a6dba0"),
            ("ours, with sharing", ours, "sharing", -0.5, "tab:green"),
            ("paper, without sharing", paper, "no_sharing", 0.5, "#f4a582"),
            ("ours, without sharing", ours, "no_sharing", 1.5, "tab:red"))
    kinds = set()
    for label, source, key, offset, colour in bars:
        if f"{key}_mean" not in source:
            continue
        mean = np.asarray(source[f"{key}_mean"], np.float64)
        if f"{key}_ci_low" in source:
            low = np.asarray(source[f"{key}_ci_low"], np.float64)
            high = np.asarray(source[f"{key}_ci_high"], np.float64)
            yerr = np.nan_to_num(np.clip([mean - low, high - mean], 0, None))
            label, kind = f"{label} (95% CI)", "95 % bootstrap CI over seeds"
        else:
            yerr, kind = source[f"{key}_se"], "± standard error over seeds"
        kinds.add(f"ours: {kind}" if source is ours else f"paper: {kind} (all it reports)")
        ax.bar(x + offset * width, mean, width, yerr=yerr, label=label, color=colour,
               capsize=2)
    # Right-aligned at the tick, rotated about the label's end: each label stays under its own
    # bars and clear of its neighbours.
    ax.set_xticks(x, labels, rotation=25, ha="right", rotation_mode="anchor")
    ax.set_ylabel("cumulative reward, nominal start")
    ax.axhline(0, color="black", lw=0.5)
    # Below the axes: inside them, even "best" can cover a bar or an error bar.
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncols=4,
               fontsize=8, frameon=False)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(title + ("\nerror bars: " + "; ".join(sorted(kinds)) if kinds else ""),
                 fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
