"""The paper's figures for a run, as PNGs (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from companion.modes.record import RunResult  # noqa: E402


def _shade_faults(ax, r: RunResult) -> None:
    for i, w in enumerate(r.mission.faults.windows):
        ax.axvspan(
            w.start_s,
            min(w.end_s, r.mission.duration_s),
            color="tab:red",
            alpha=0.08,
            label="fault window" if i == 0 else None,
        )


def _errors_figure(r: RunResult, tag: str):
    """z1, z3, z4 over time (paper Figs. 3–5)."""
    L = r.log
    t, p = L["t"], L["p"]
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    z1 = p - L["p_target"]
    z3 = p - L["p_d"]
    for i, lab in enumerate("xyz"):
        axes[0].plot(t, z1[:, i], label=f"z1 {lab}")
        axes[1].plot(t, z3[:, i], label=f"z3 {lab}")
    for i, lab in enumerate(("z", "φ", "θ", "ψ")):
        axes[2].plot(t, L["z4"][:, i], label=f"z4 {lab}")
    axes[0].set_ylabel("z1 = p − p_target (m)")
    axes[1].set_ylabel("z3 = p − p_d (m)")
    axes[2].set_ylabel("z4")
    axes[1].set_yscale("symlog", linthresh=1e-3)
    axes[2].set_yscale("symlog", linthresh=1e-4)
    axes[2].set_xlabel("t (s)")
    for ax in axes:
        _shade_faults(ax, r)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=5)
    axes[0].set_title(f"Tracking errors — {tag}")
    return fig


def _path3d_figure(r: RunResult, tag: str):
    """3D path with obstacles (paper Fig. 9), in true proportions."""
    L = r.log
    p = L["p"]
    fig = plt.figure(figsize=(11, 7))
    ax = fig.add_subplot(projection="3d")
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:blue", label="UAV")
    ax.plot(
        L["p_target"][:, 0], L["p_target"][:, 1], L["p_target"][:, 2], "--", color="tab:green", label="target (at h_d)"
    )
    _draw_obstacles(ax, r)
    for c in r.collisions:
        ax.scatter(*c.position, color="red", s=40, marker="x")
    _equal_axes(ax, [p, L["p_target"]], r)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"3D path — {tag}")
    ax.legend(loc="upper left")
    return fig


def _draw_obstacles(ax, r: RunResult) -> None:
    """Each obstacle: its r_c cylinder, and its r_p circle at its top."""
    th = np.linspace(0, 2 * np.pi, 40)
    zz = np.linspace(0, 1, 2)
    for k, ob in enumerate(r.mission.obstacles):
        T, Z = np.meshgrid(th, zz)
        ax.plot_surface(ob.x + ob.r_c * np.cos(T), ob.y + ob.r_c * np.sin(T), Z * ob.z_o, color="tab:gray", alpha=0.35)
        ax.plot(
            ob.x + ob.r_p * np.cos(th),
            ob.y + ob.r_p * np.sin(th),
            np.full_like(th, ob.z_o),
            ":",
            color="tab:orange",
            label="r_p at top" if k == 0 else None,
        )


def _equal_axes(ax, paths: list, r: RunResult) -> None:
    """True proportions: equal metres on every axis, from the ground up, obstacles included."""
    pts = paths + [
        np.array([[ob.x - ob.r_p, ob.y - ob.r_p, 0.0], [ob.x + ob.r_p, ob.y + ob.r_p, ob.z_o]])
        for ob in r.mission.obstacles
    ]
    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    lo[2] = 0.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(np.maximum(hi - lo, 1.0)))


def _rho_figure(r: RunResult, tag: str):
    """ρ̂ against the true ρ, per motor."""
    L = r.log
    t = L["t"]
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for i in range(4):
        (line,) = ax.plot(t, L["rho_hat"][:, i], label=f"ρ̂{i + 1}")
        ax.plot(t, L["rho"][:, i], "--", color=line.get_color(), alpha=0.7, label=f"ρ{i + 1}")
    _shade_faults(ax, r)
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("motor effectiveness")
    ax.set_title(f"ρ̂ (solid) against true ρ (dashed) — {tag}")
    ax.grid(alpha=0.3)
    ax.legend(ncol=4, fontsize=8)
    return fig


def _thrusts_figure(r: RunResult, tag: str):
    """The commanded motor thrusts, shaded where the allocation saturated."""
    L = r.log
    t = L["t"]
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for i in range(4):
        ax.plot(t, L["f_cmd"][:, i], label=f"f{i + 1} command", lw=0.8)
    sat = L["ctrl_saturated"] > 0.5
    if sat.any():
        ax.fill_between(
            t,
            0,
            1,
            where=sat,
            transform=ax.get_xaxis_transform(),
            color="tab:red",
            alpha=0.15,
            label="allocation saturated",
        )
    ax.set_xlabel("t (s)")
    ax.set_ylabel("thrust (N)")
    ax.set_title(f"Motor thrusts — {tag}")
    ax.grid(alpha=0.3)
    ax.legend(ncol=5, fontsize=8)
    return fig


# file name → the figure, in the order they are written
FIGURES = (
    ("errors.png", _errors_figure),
    ("path3d.png", _path3d_figure),
    ("rho.png", _rho_figure),
    ("thrusts.png", _thrusts_figure),
)


def write_plots(r: RunResult, out_dir: str | Path) -> list[Path]:
    """Write the figures into out_dir; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tag = f"{r.mission.name} · {r.variant}"
    paths = []
    for name, figure in FIGURES:
        fig = figure(r, tag)
        path = out / name
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        paths.append(path)
    return paths
