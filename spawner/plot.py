"""``response.png``: the closed-loop response in the style of the paper's Figs. 3b-5b."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from common.atomic import atomic_file
from sim.beam import node_positions

__all__ = ["plot_response"]


_EVENT_STYLE = {"kill": ("tab:red", "kill"), "death": ("darkred", "death"), "kick": ("tab:green", "kick"),
                "respawn": ("tab:blue", "respawn"), "reset": ("0.4", "reset")}


def _affected(events, n: int) -> set:
    """0-based indices of the segments an event touches: a killed, dead or respawned one and its
    neighbours, a kicked one."""
    out = set()
    for e in events:
        j = e.get("segment")
        if j is None:
            continue
        out.add(j - 1)
        if e["kind"] in ("kill", "death", "respawn"):
            out.update(i for i in (j - 2, j) if 0 <= i < n)
    return out


def _mark_events(ax, events) -> None:
    """A vertical line per event, labelled with its kind and segment."""
    for e in events:
        if e.get("t_s") is None:
            continue
        color, word = _EVENT_STYLE.get(e["kind"], ("k", e["kind"]))
        ax.axvline(e["t_s"], color=color, lw=0.8, ls=":")
        ax.annotate(f"{word}" + (f" {e['segment']}" if e.get("segment") else ""), (e["t_s"], 1.0),
                    xycoords=("data", "axes fraction"), fontsize=7, color=color, rotation=90, va="top", ha="right")


def plot_response(path, t, x, u, x_off, spec, s):
    """Closed-loop response in the style of the paper's Figs. 3b-5b: w(x_j, t), tip, commands."""
    import matplotlib  # matplotlib: loaded only to draw the run's figure
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: after the backend is chosen
    n = spec.n
    xs = node_positions(spec)
    fig = plt.figure(figsize=(11, 7.5))
    ax = fig.add_subplot(2, 2, 1, projection="3d")
    stride = max(1, len(t) // 200)
    T, Xp = np.meshgrid(t[::stride], xs, indexing="ij")
    ax.plot_surface(T, Xp, x[::stride, :n], cmap="viridis", linewidth=0, antialiased=False)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("x (m)")
    ax.set_zlabel("w (m)")
    ax.set_title(f"closed-loop response over the node graph, N={n}")
    ax2 = fig.add_subplot(2, 2, 2)
    im = ax2.pcolormesh(t[::stride], xs, x[::stride, :n].T, shading="auto", cmap="RdBu_r")
    fig.colorbar(im, ax=ax2, label="w (m)")
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("x (m)")
    ax2.set_title("displacement w(x_j, t)")
    ax3 = fig.add_subplot(2, 2, 3)
    ax3.plot(t, x[:, n - 1], label="node graph")
    # in real time the reference is the zero-latency loop (summary.json tip_settling_offline_s)
    ax3.plot(t, x_off[:, n - 1], "--", label="offline closed loop" + (", zero latency" if s.get("mode") == "realtime"
                                                                       else ""))
    band = 0.05 * abs(x[0, n - 1])
    ax3.axhspan(-band, band, color="0.85", label="settling band: 5 % of |w_N(0)|")
    ax3.set_xlabel("t (s)")
    ax3.set_ylabel("tip w_N (m)")
    from sim.simulate import settling_text  # scipy: loaded only where used
    kicks = [e for e in s.get("events") or [] if e["kind"] == "kick"]
    rec = "".join(f"; kick at {e['t_s']:.2f} s: "
                  + (f"back in {e['recovery_s']:.2f} s" if e.get("recovery_s") is not None
                     else e.get("recovery_status", "?")) for e in kicks[:2])
    ax3.set_title(f"tip settling from x0: {settling_text(s)}{rec}", fontsize=9)
    ax3.legend(fontsize=8)
    ax4 = fig.add_subplot(2, 2, 4)
    events = s.get("events") or []
    affected = _affected(events, n)
    shown = sorted(affected | ({0, n // 4, n // 2, 3 * n // 4, n - 1} if len(affected) < 4 else set()))
    for i in shown:
        ax4.plot(t[:-1], u[:, i], lw=1.2 if i in affected else 0.7,
                 label=f"u_{i + 1}" + (" (event)" if i in affected else ""))
    ax4.set_xlabel("t (s)")
    ax4.set_ylabel("u (m/s^2)")
    ax4.set_title("commands applied" + (" (bold: segments of the events)" if affected else ""))
    ax4.legend(fontsize=7, ncol=2)
    for ax in (ax3, ax4):
        _mark_events(ax, events)
    fig.tight_layout()
    try:
        atomic_file(path, lambda f: fig.savefig(f, format=Path(path).suffix.lstrip(".") or "png", dpi=90))
    finally:
        plt.close(fig)
    return path
