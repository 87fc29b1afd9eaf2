"""PNG figures: learning curves of a training run, the Table 1 comparison, and the intent
choice's (`train.intent_choice`)."""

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


def save_figure(fig, path: Path, metadata: dict[str, str] | None = None,
                dpi: float | str = 110) -> Path:
    """Write `fig` as a PNG atomically (`train.run_folder.atomic_write`), with text chunks
    `metadata` (e.g. the run id of the run folder it belongs to), and close it; `dpi`
    "figure" keeps the figure's own (a figure sized in pixels)."""
    import io

    from train.run_folder import atomic_write

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, metadata=metadata)
    _pyplot().close(fig)
    return atomic_write(Path(path), buffer.getvalue())


def _step_axis(ax) -> None:
    """Env-step counts in engineering notation ("50k", "1.2M") and at most 6 ticks, so that
    large counts do not run together (matplotlib prints up to 1e6 in full by default)."""
    from matplotlib.ticker import EngFormatter, MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10], integer=True))
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))


def learning_curves(path: Path, curves: Sequence[dict[str, Any]], title: str = "",
                    metadata: dict[str, str] | None = None) -> Path:
    """Episode return and crash rate against env steps, one line per run.

    Args:
        curves: per run {"label", "sharing", "env_steps" (K,), "mean_return" (K,),
            "crash_rate" (K,), "loss" (K,)} (NaN where no episode ended in a bin), and
            optionally "group": then the colour is the group's (and a run without sharing
            is dashed), else the scenario's.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4), constrained_layout=True)
    groups = list(dict.fromkeys(c["group"] for c in curves if "group" in c))
    group_colours = {g: plt.get_cmap("tab10")(i % 10) for i, g in enumerate(groups)}
    for curve in curves:
        if "group" in curve:
            colour = group_colours[curve["group"]]
            style = "-" if curve["sharing"] else "--"
        else:
            colour, style = SCENARIO_COLOURS[bool(curve["sharing"])], "-"
        for ax, key in zip(axes, ("mean_return", "crash_rate", "loss"), strict=True):
            ax.plot(curve["env_steps"], curve[key], style, color=colour, alpha=0.6, lw=1)
    for group, colour in group_colours.items():
        axes[0].plot([], [], color=colour, label=str(group))
    for sharing, colour in SCENARIO_COLOURS.items():
        if not groups and any(bool(c["sharing"]) == sharing for c in curves):
            axes[0].plot([], [], color=colour, label="with sharing" if sharing else
                         "without sharing")
    axes[0].legend(loc="lower right", fontsize=8 if len(groups) > 4 else None)
    for ax, label in zip(axes, ("training episode return", "training crash rate",
                                "TD loss (Huber)"), strict=True):
        ax.set_xlabel("env steps (per run)")
        _step_axis(ax)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[2].set_yscale("log")
    fig.suptitle(title)
    return save_figure(fig, path, metadata)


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
    return save_figure(fig, path)


def _case_colours(count: int):
    plt = _pyplot()
    cmap = plt.get_cmap("tab10")
    return [cmap(i % 10) for i in range(count)]


def intent_choice_figure(path: Path, summary: dict[str, Any], cases: Sequence[str]) -> Path:
    """The sender's learned choice per omega (`train.agents.intent_choice.summary`'s
    summary; its first scenario): (left) how often each case is chosen; (middle) the
    objective of the learned choice, the paper's random intent and every fixed case, with
    95 % CIs over seeds; (right) the choices per tercile of the start value they depend on
    most."""
    plt = _pyplot()
    scenario, block = next(iter(summary.items()))
    rows = list(block["omegas"].values())
    omegas = np.array([row["omega"] for row in rows])
    colours = _case_colours(len(cases))
    fig, axes = plt.subplots(1, 3, figsize=(17, 4.8), constrained_layout=True)
    learned = [row for row in rows if "learned" in row]
    width = 0.8 / max(len(learned), 1)
    x = np.arange(len(cases))
    for j, row in enumerate(learned):
        axes[0].bar(x + (j - (len(learned) - 1) / 2) * width, 100 * np.asarray(
            row["choice_shares"]), width, label=f"omega {row['omega']:g}",
            color=plt.get_cmap("viridis")(j / max(len(learned) - 1, 1)))
    many = len(cases) > 12  # a layout's cases: smaller ticks, one legend entry for them all
    axes[0].set_xticks(x, cases, rotation=90 if many else 30, ha="right",
                       rotation_mode="anchor", fontsize=5 if many else None)
    axes[0].set_ylabel("% of (seed, start) pairs")
    axes[0].set_title("cases the trained sender chooses")
    axes[0].legend(fontsize=8)

    def line(ax, key, label, style, colour, lw=2.0):
        present = [row for row in rows if key(row) is not None]
        if not present:
            return
        w = np.array([row["omega"] for row in present])
        mean = np.array([key(row)["mean"] for row in present])
        low = np.array([key(row)["low"] for row in present])
        high = np.array([key(row)["high"] for row in present])
        yerr = np.nan_to_num(np.clip([mean - low, high - mean], 0, None))
        ax.errorbar(w, mean, yerr=yerr, fmt=style, color=colour, lw=lw, capsize=3, label=label)

    ax = axes[1]
    for k, case in enumerate(cases):
        label = ("fixed cases (one line each)" if k == 0 else None) if many else f"fixed {case}"
        line(ax, lambda row, case=case: row.get("fixed", {}).get(case, {}).get("objective"),
             label, ":", colours[k], lw=1.0)
    line(ax, lambda row: row.get("paper", {}).get("objective"), "(a) paper: random intent",
         "s--", "black")
    line(ax, lambda row: row.get("learned", {}).get("objective"), "learned choice", "o-",
         "tab:red", lw=2.5)
    ax.set_xlabel("omega (weight of the merging car's return)")
    ax.set_ylabel("objective: sender's + omega x receiver's return")
    ax.set_xticks(omegas)
    ax.set_title("objective, 95 % CI over seeds")
    ax.legend(fontsize=7, ncols=2)
    ax.grid(alpha=0.3)

    ax = axes[2]
    bars, labels = [], []
    for row in learned:
        ctx = row["context"]
        for b, shares in enumerate(ctx["shares_by_bin"]):
            bars.append(np.asarray(shares) * 100)
            labels.append(f"omega {row['omega']:g}\n{('low', 'mid', 'high')[b]}")
    if bars:
        bars = np.array(bars)
        bottom = np.zeros(len(bars))
        for k, case in enumerate(cases):
            if bars[:, k].any():
                ax.bar(np.arange(len(bars)), bars[:, k], bottom=bottom, color=colours[k],
                       label=case)
                bottom += bars[:, k]
        ax.set_xticks(np.arange(len(bars)), labels, fontsize=7)
        ax.set_title("choices per tercile (low / mid / high) of the start value\nthey depend "
                     "on most, per omega (intent_choice.md names it)", fontsize=9)
        ax.set_ylabel("% of (seed, start) pairs")
        ax.legend(fontsize=7)
    fig.suptitle(f"The sender's intent choice ({scenario.replace('_', ' ')})")
    return save_figure(fig, path)


def sender_learning(path: Path, counts: Sequence[np.ndarray], labels: Sequence[str],
                    cases: Sequence[str], bins: int = 40) -> Path:
    """The cases the learning senders chose during training (exploration included): per
    group (e.g. an omega), the share of finished episodes per case, in `bins` bins of
    iterations. counts: per group (T, NUM_CASES) finished episodes per iteration and case,
    summed over the group's runs."""
    plt = _pyplot()
    colours = _case_colours(len(cases))
    fig, axes = plt.subplots(1, len(counts), figsize=(5 * len(counts), 3.8), squeeze=False,
                             constrained_layout=True)
    for ax, group, label in zip(axes[0], counts, labels, strict=True):
        group = np.asarray(group, np.float64)
        edges = np.linspace(0, group.shape[0], min(bins, group.shape[0]) + 1).astype(int)
        binned = np.array([group[a:b].sum(0) for a, b in zip(edges[:-1], edges[1:],
                                                             strict=True)])
        shares = 100 * binned / np.maximum(binned.sum(1, keepdims=True), 1)
        ax.stackplot(edges[1:], shares.T, colors=colours, labels=cases)
        ax.set_xlim(edges[1], edges[-1])
        ax.set_ylim(0, 100)
        ax.set_xlabel("iteration")
        ax.set_ylabel("% of finished training episodes")
        ax.set_title(label)
    axes[0, -1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.suptitle("cases chosen during training (epsilon-greedy)")
    return save_figure(fig, path)


def scenario_learning_curves(path: Path, curves: dict[str, dict[str, np.ndarray]],
                             title: str = "") -> Path:
    """Training return and crash rate against env steps, one line per scenario (the mean
    over its runs) in a band (`_low`, `_high`, e.g. mean -+ 1.96 standard errors).

    Args:
        curves: {"with sharing" | "without sharing": {"env_steps" (B,), "mean_return",
            "mean_return_low", "mean_return_high", "crash_rate", "crash_rate_low",
            "crash_rate_high" (B,)}}.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), constrained_layout=True)
    for label, curve in curves.items():
        colour = SCENARIO_COLOURS[label == "with sharing"]
        for ax, key in zip(axes, ("mean_return", "crash_rate"), strict=True):
            ax.plot(curve["env_steps"], curve[key], color=colour, lw=1.5, label=label)
            ax.fill_between(curve["env_steps"], curve[f"{key}_low"], curve[f"{key}_high"],
                            color=colour, alpha=0.2, lw=0)
    for ax, label in zip(axes, ("training episode return (mean over runs)",
                                "training crash rate (mean over runs)"), strict=True):
        ax.set_xlabel("env steps (per run)")
        _step_axis(ax)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower right")
    fig.suptitle(title + "\nbands: mean ± 1.96 standard errors over runs", fontsize=10)
    return save_figure(fig, path)


def effect_bars(path: Path, labels: Sequence[str], estimate: np.ndarray, low: np.ndarray,
                high: np.ndarray, title: str = "", split: int | None = None,
                ylabel: str = "sharing effect (with - without)",
                colours: Sequence[str] | None = None) -> Path:
    """One bar per label (a case, a group, a layout) with its CI as an asymmetric error bar
    (none where it is NaN); a dotted line before bar `split` (e.g. the groups after the
    cases)."""
    plt = _pyplot()
    estimate, low, high = (np.asarray(a, np.float64) for a in (estimate, low, high))
    x = np.arange(len(labels))
    yerr = np.nan_to_num(np.clip([estimate - low, high - estimate], 0, None))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.32 * len(labels) + 2), 4.8),
                           constrained_layout=True)
    colour = list(colours) if colours is not None else [
        "tab:green" if e > 0 else "tab:red" for e in estimate]
    ax.bar(x, estimate, 0.7, yerr=yerr, color=colour, capsize=2)
    ax.axhline(0, color="black", lw=0.6)
    if split is not None and 0 < split < len(labels):
        ax.axvline(split - 0.5, color="grey", ls=":", lw=1)
    ax.set_xticks(x, labels, rotation=60 if len(labels) > 8 else 0,
                  ha="right" if len(labels) > 8 else "center", rotation_mode="anchor",
                  fontsize=7 if len(labels) > 20 else 9)
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(title, fontsize=9)
    return save_figure(fig, path)
