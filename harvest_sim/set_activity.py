"""The Set-Based CLIK's set-based tasks over a sweep, as the seed's Fig. 11 (issue 16).

The seed's Fig. 11 shows when each set-based task (joint limits, virtual walls) is active over
time in one run; a CLIK harvest episode draws that per task (``plots/set_based_active.png``).
Over many episodes one row per task and episode is unreadable, so the sweep groups the set-based
rows of each episode's ``timeseries.npz`` (``set_active``, ``set_active_names``: ``limit:<joint>:
lo|hi``, ``wall:<point>``, ``self:<pair>``) into the three kinds of task and draws
``plots/set_based_active.png`` in the sweep's directory:

(a) the share of control ticks on which at least one task of each kind is active, per phase,
    pooled over the episodes (bars; the phase's share of all ticks under its name);
(b) one timeline per episode, three thin lanes (joint limits, walls, self-collision), coloured
    where a task of that kind is active.

:func:`sweep_activity` returns the numbers of (a) (also written to the sweep's summary as
``set_based_activity``); episodes without set-based tasks (HQP harvests) give ``None``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from harvest_sim.report import write_figure_png

log = logging.getLogger(__name__)

#: The kinds of set-based task, by the prefix of their row labels (clik_controller.py).
KINDS = (("joint_limits", "limit:"), ("walls", "wall:"), ("self_collision", "self:"))
COLORS = {"joint_limits": "tab:blue", "walls": "tab:red", "self_collision": "tab:green"}
LABELS = {"joint_limits": "joint limits", "walls": "virtual walls",
          "self_collision": "self-collision"}


def episode_kinds(arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray] | None:
    """Per kind of set-based task, a bool per tick: at least one of its rows is active (None
    when the episode recorded no set-based activity)."""
    if "set_active" not in arrays or "set_active_names" not in arrays:
        return None
    active = np.asarray(arrays["set_active"]) > 0.5
    names = [str(n) for n in arrays["set_active_names"]]
    out = {}
    for kind, prefix in KINDS:
        cols = [i for i, n in enumerate(names) if n.startswith(prefix)]
        out[kind] = active[:, cols].any(axis=1) if cols else np.zeros(active.shape[0], bool)
    return out


def load_episode(run_dir: Path) -> dict[str, np.ndarray] | None:
    """``t``, ``phase`` and the kinds' activity of one episode's timeseries.npz (None: no file,
    or no set-based activity recorded)."""
    path = Path(run_dir) / "timeseries.npz"
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in ("t", "phase", "set_active", "set_active_names")
                  if k in data.files}
    kinds = episode_kinds(arrays)
    if kinds is None or "t" not in arrays or "phase" not in arrays:
        return None
    return {"t": np.asarray(arrays["t"], float), "phase": np.asarray(arrays["phase"]).astype(str),
            **kinds}


def sweep_activity(episodes: Mapping[int, Mapping[str, np.ndarray]]) -> dict[str, Any] | None:
    """Pooled over ``episodes`` (seed → :func:`load_episode`): per phase, its ticks and the share
    of them on which each kind of set-based task is active; ``all`` over every tick."""
    if not episodes:
        return None
    phases: dict[str, dict[str, float]] = {}
    counts: dict[str, int] = {}
    active: dict[str, dict[str, int]] = {}
    for ep in episodes.values():
        for ph in np.unique(ep["phase"]):
            mask = ep["phase"] == ph
            counts[ph] = counts.get(ph, 0) + int(mask.sum())
            row = active.setdefault(ph, dict.fromkeys((k for k, _ in KINDS), 0))
            for kind, _ in KINDS:
                row[kind] += int(np.sum(ep[kind][mask]))
    total = sum(counts.values())
    for ph in sorted(counts, key=lambda p: -counts[p]):
        phases[ph] = {"ticks": counts[ph], **{k: active[ph][k] / counts[ph] for k, _ in KINDS}}
    overall = {"ticks": total, **{k: sum(active[p][k] for p in counts) / total if total else 0.0
                                  for k, _ in KINDS}}
    return {"episodes": len(episodes), "all": overall, "phases": phases}


def write_sweep_figure(path: Path, episodes: Mapping[int, Mapping[str, np.ndarray]],
                       stats: Mapping[str, Any], title: str) -> Path:
    """Draw (a) and (b) of the module docstring to ``path`` (PNG, written atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    phases = list(stats["phases"])
    n_ep = len(episodes)
    fig, (ax_a, ax_b) = plt.subplots(
        2, 1, figsize=(max(9.0, 0.7 * len(phases) + 3.0), 3.8 + 0.28 * n_ep),
        gridspec_kw={"height_ratios": [3.0, max(2.0, 0.28 * n_ep)]})
    x = np.arange(len(phases))
    width = 0.27
    total = stats["all"]["ticks"]
    for j, (kind, _) in enumerate(KINDS):
        shares = [100.0 * stats["phases"][ph][kind] for ph in phases]
        ax_a.bar(x + (j - 1) * width, shares, width, color=COLORS[kind],
                 label=f"{LABELS[kind]} ({100.0 * stats['all'][kind]:.0f} % of all ticks)")
    ax_a.set_xticks(x)
    ax_a.set_xticklabels([f"{ph}\n{100.0 * stats['phases'][ph]['ticks'] / total:.0f} %"
                          for ph in phases], fontsize=7, rotation=35, ha="right")
    ax_a.set_ylabel("ticks with a task active [%]")
    ax_a.set_ylim(0, 105)
    ax_a.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax_a.grid(True, axis="y", alpha=0.3)
    ax_a.set_title("(a) per phase, pooled over the episodes (under each phase: its share of "
                   "the ticks)", fontsize=9)
    lane = 0.8 / len(KINDS)
    t_max = 0.0
    for row, (_seed, ep) in enumerate(sorted(episodes.items())):
        t = ep["t"]
        t_max = max(t_max, float(t[-1]) if t.size else 0.0)
        for j, (kind, _) in enumerate(KINDS):
            y0 = row - 0.4 + j * lane
            ax_b.fill_between(t, y0, y0 + lane, where=ep[kind], step="post", color=COLORS[kind],
                              linewidth=0)
    ax_b.set_yticks(range(n_ep))
    ax_b.set_yticklabels([f"seed {s}" for s in sorted(episodes)], fontsize=7)
    ax_b.set_ylim(n_ep - 0.5, -0.5)
    ax_b.set_xlim(0.0, t_max if t_max > 0 else 1.0)
    ax_b.set_xlabel("t [s]")
    ax_b.grid(True, axis="x", alpha=0.3)
    ax_b.set_title("(b) each episode: lanes joint limits (blue), walls (red), self-collision "
                   "(green), where a task of that kind is active", fontsize=9)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return write_figure_png(fig, path, dpi=110)


def sweep_set_based(out_dir: Path, seeds, scenario: str, figure: bool = True
                    ) -> tuple[dict[str, Any] | None, Path | None]:
    """Read each seed's episode under ``out_dir`` (``episodes/seed-N``), pool its set-based
    activity and (with ``figure``) draw ``out_dir/plots/set_based_active.png``; (None, None)
    when no episode recorded set-based tasks."""
    from harvest_sim.sweep import episode_dir

    episodes = {}
    for seed in seeds:
        ep = load_episode(episode_dir(out_dir, seed))
        if ep is not None:
            episodes[int(seed)] = ep
    stats = sweep_activity(episodes)
    if stats is None:
        return None, None
    if not figure:
        return stats, None
    path = write_sweep_figure(
        Path(out_dir) / "plots" / "set_based_active.png", episodes, stats,
        f"{scenario}: Set-Based CLIK, set-based tasks active (seed Fig. 11), "
        f"{len(episodes)} episodes")
    return stats, path
