"""Writing a run folder: summary.json, trace.npz, config.json (with git revision), plots, video."""

from __future__ import annotations

import os

import numpy as np

from resloco.experiments.plots import plot_episode
from resloco.experiments.video import render_video
from resloco.files import atomic_write, git_revision, write_json


def write_run(res: dict, ep, out: str, video: bool = False, argv=None) -> None:
    os.makedirs(out, exist_ok=True)
    write_json(os.path.join(out, "summary.json"), res["summary"])
    write_json(os.path.join(out, "config.json"), {"episode": ep, "argv": argv, "git": git_revision()})
    tr = res["trace"]
    if tr is not None:
        atomic_write(os.path.join(out, "trace.npz"), lambda tmp: np.savez_compressed(tmp, **tr))
        plot_episode(tr, out, title=res["summary"]["controller"])
        if video:
            render_video(ep.world, tr["qpos"], tr["t"], os.path.join(out, "video.mp4"))
