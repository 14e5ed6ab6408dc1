"""Timeline plot: per mode, the executed action coloured by chunk (stalls shaded) above a
lane showing when each inference ran and when its chunk took over."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from vlash.runtime.timeline import Timeline


def plot_timelines(
    timelines: Mapping[str, Timeline],
    path: str | Path,
    *,
    dim: int = 0,
    env: int = 0,
    title: str | None = None,
    reference: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """Write a PNG. `reference` optionally adds one line per mode (e.g. the target)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(timelines)
    fig = plt.figure(figsize=(12, 2.6 * n + 0.6))
    outer = fig.add_gridspec(n, 1, hspace=0.35)
    colors = [plt.get_cmap("tab10")(i) for i in range(10)]
    for row, (name, tl) in enumerate(timelines.items()):
        inner = outer[row].subgridspec(2, 1, height_ratios=[3, 1], hspace=0.05)
        ax = fig.add_subplot(inner[0])
        lane = fig.add_subplot(inner[1], sharex=ax)
        if row < n - 1:
            lane.tick_params(labelbottom=False)
        ticks = np.asarray(tl.ticks)
        states = tl.state_array()[:, env, dim] if tl.states else np.zeros(len(ticks))
        ax.plot(ticks, states, color="0.3", lw=1.2, label="robot state")
        acts = np.asarray([np.nan if a is None else a[env, dim] for a in tl.actions], dtype=float)
        cids = np.asarray(tl.chunk_ids)
        for cid in np.unique(cids[cids >= 0]):
            m = cids == cid
            ax.plot(ticks[m], acts[m], ".", ms=4, color=colors[cid % len(colors)])
        for t, r in zip(ticks, tl.stall_reasons, strict=True):
            if r:
                ax.axvspan(t - 0.5, t + 0.5, color="tab:red" if r == "starved" else "0.85", lw=0)
        for e in tl.events:
            ax.axvline(e, color="tab:purple", ls="--", lw=1)
        if reference is not None and name in reference:
            ax.plot(
                ticks,
                reference[name][: len(ticks)],
                color="tab:green",
                lw=1,
                ls=":",
                label="target",
            )
        m = tl.metrics()
        ax.set_ylabel(f"{name}\ndim {dim}")
        ax.set_title(
            f"{name}: stalls {m['stall_ticks']}, boundary jump {m['boundary_discontinuity']:.3f} "
            f"(within-chunk step {m['within_chunk_step']:.3f})",
            fontsize=9,
            loc="left",
        )
        ax.tick_params(labelbottom=False)
        for rec in tl.inferences:
            end = rec.end_tick if rec.end_tick is not None else ticks[-1] + 1
            color = colors[rec.request_id % len(colors)]
            lane.broken_barh(
                [(rec.start_tick, max(end - rec.start_tick, 0.3))], (0.1, 0.8), color=color
            )
        lane.set_yticks([])
        lane.set_ylabel("infer", rotation=0, ha="right", va="center", fontsize=8)
        if row == 0:
            ax.legend(loc="upper right", fontsize=7)
    fig.axes[-1].set_xlabel(
        "control tick (dots: executed action, coloured by chunk; grey: waiting, red: starved)"
    )
    if title:
        fig.suptitle(title)
    return save_figure(fig, path, bbox_inches="tight")


def save_figure(fig: Any, path: str | Path, **savefig_kwargs: Any) -> Path:
    """Write `fig` as a PNG at 110 dpi (parent folders created) and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, **savefig_kwargs)
    plt.close(fig)
    return path
