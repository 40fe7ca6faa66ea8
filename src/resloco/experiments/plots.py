"""PNG plots of one episode trace: velocity tracking, roll/pitch, gait diagram, footholds (body frame),
and the residual dynamics when a controller used them."""

from __future__ import annotations

import os

import numpy as np

from resloco.robots import go1


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_episode(tr: dict, out_dir: str, title: str = "") -> list[str]:
    """Write velocity.png, attitude.png, gait.png and footholds.png; returns their paths."""
    plt = _plt()
    os.makedirs(out_dir, exist_ok=True)
    t = tr["t"]
    paths = []

    fig, axs = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for ax, i, lab in zip(axs, range(3), ("v_x (m/s)", "v_y (m/s)", "ω_z (rad/s)")):
        meas = tr["v_h"][:, i] if i < 2 else tr["omega"][:, 2]
        ax.plot(t, meas, label="measured", lw=1)
        ax.plot(t, tr["cmd"][:, i], "k--", label="command", lw=1)
        ax.set_ylabel(lab)
    axs[0].legend(loc="upper right")
    axs[0].set_title(f"velocity tracking {title}")
    axs[-1].set_xlabel("t (s)")
    paths.append(_save(fig, out_dir, "velocity.png"))

    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(t, tr["rpy"][:, 0], label="roll")
    ax.plot(t, tr["rpy"][:, 1], label="pitch")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("rad")
    ax.legend()
    ax.set_title(f"attitude {title}")
    paths.append(_save(fig, out_dir, "attitude.png"))

    fig, ax = plt.subplots(figsize=(8, 2.5))
    dt = t[1] - t[0] if len(t) > 1 else 0.01
    for leg in range(4):
        st = tr["stance"][:, leg].astype(bool)
        starts = np.flatnonzero(st & ~np.r_[False, st[:-1]])
        ends = np.flatnonzero(st & ~np.r_[st[1:], False])
        ax.broken_barh([(t[a], t[b] - t[a] + dt) for a, b in zip(starts, ends)], (3 - leg - 0.4, 0.8),
                       color="tab:blue")
    ax.set_yticks(range(4), list(reversed(go1.LEG_ORDER)))
    ax.set_xlabel("t (s)")
    ax.set_title(f"gait (stance bars) {title}")
    paths.append(_save(fig, out_dir, "gait.png"))

    fig, ax = plt.subplots(figsize=(5, 5))
    yaw = tr["rpy"][:, 2]
    c, s = np.cos(yaw), np.sin(yaw)
    for leg in range(4):
        st = tr["stance"][:, leg].astype(bool)
        land = np.flatnonzero(st & ~np.r_[True, st[:-1]])
        d = tr["feet"][land, leg] - tr["p"][land]
        xb = c[land] * d[:, 0] + s[land] * d[:, 1]
        yb = -s[land] * d[:, 0] + c[land] * d[:, 1]
        ax.scatter(xb, yb, s=8, label=go1.LEG_ORDER[leg])
    ax.scatter(go1.HIP_OFFSETS_B[:, 0], go1.HIP_OFFSETS_B[:, 1], marker="x", c="k", label="hips")
    ax.set_aspect("equal")
    ax.set_xlabel("x body-yaw frame (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=7)
    ax.set_title(f"touchdown footholds {title}")
    paths.append(_save(fig, out_dir, "footholds.png"))

    if np.any(tr["f_res"] != 0):  # residual dynamics: all 12 components
        fig, axs = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
        groups = (("ṗ", "m/s"), ("φ̇", "rad/s"), ("v̇", "m/s²"), ("ω̇", "rad/s²"))
        for g, (ax, (name, unit)) in enumerate(zip(axs, groups)):
            for i, axis in enumerate("xyz"):
                ax.plot(t, tr["f_res"][:, 3 * g + i], lw=1, label=f"{name}_{axis}")
            ax.set_ylabel(unit)
            ax.legend(loc="upper right", ncol=3, fontsize=7)
        axs[0].set_title(f"filtered residual dynamics f̂_res {title}")
        axs[-1].set_xlabel("t (s)")
        paths.append(_save(fig, out_dir, "residual_dynamics.png"))
    return paths


def _save(fig, out_dir, name):
    path = os.path.join(out_dir, name)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path
