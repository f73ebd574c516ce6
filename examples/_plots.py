"""Figure helpers shared by the peg-in-hole examples (imported from the scripts' own folder): colours and the
stiffness and phase drawings. Figures only: no task logic."""

from __future__ import annotations

import numpy as np

from robots.peg import task

METHOD_COLORS = {"GMR-based GP": "tab:green", "MOGP": "tab:orange", "MOGP + above-hole": "tab:purple",
                 "GMR": "tab:blue"}  # matplotlib colour names, one per method in every figure


def shade_phases(ax, phases: dict[str, tuple[float, float]], via_times, fontsize: float = 8) -> None:
    """Shade and name the task's phases on a time axis and mark the via-point times (dotted red)."""
    for (name, (a, b)), shade in zip(phases.items(), ("0.95", "0.88", "0.95", "0.88")):
        ax.axvspan(a, b, color=shade, lw=0)
        ax.text((a + b) / 2, 1.01, name, transform=ax.get_xaxis_transform(), ha="center", fontsize=fontsize)
    for tv in via_times:
        ax.axvline(tv, color="red", lw=0.6, ls=":")


def plot_stiffness(ax, logs: dict, colors: dict[str, str], **line) -> None:
    """The Cartesian stiffness along each log (mean eigenvalue of Λ K_p, log scale), labelled axes and a legend."""
    for name, log in logs.items():
        ax.semilogy(log.t, np.trace(log.stiffness_physical, axis1=1, axis2=2) / 3, color=colors[name], label=name,
                    **line)
    end = max((float(log.t[-1]) for log in logs.values()), default=task.DURATION)
    ax.set(xlabel="t [s]", ylabel="stiffness Λ K_p, mean eigenvalue [N/m]", xlim=(0, end))
    ax.legend(fontsize=8, loc="lower right")
