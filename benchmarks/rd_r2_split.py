"""Held-out R² of π_RD checkpoints on a dataset's held-out episodes (fit-rd's split, seed 0), on all
samples and without the last 0.5 s of the episodes that ended early (a fall: the trunk hitting the
ground is in the label, and no controller needs it predicted).

    python benchmarks/rd_r2_split.py runs/rd_dataset_v6 checkpoints/res_dynamics/checkpoint.pt [...]
"""

import sys

import numpy as np

from resloco.learn.dataset import load_dataset
from resloco.learn.fit_rd import closed_loop_predict, episode_windows, heldout_episodes, r2_rmse
from resloco.residual.learned import F_SLOT, load_net

NAMES = ["v_x", "v_y", "v_z", "w_x", "w_y", "w_z"]


def main(dataset: str, ckpts: list[str], seed: int = 0, val_fraction: float = 0.1, tail: int = 50) -> None:
    d = load_dataset(dataset)
    order, _ = episode_windows(d["episode"], d["tick"], 4)
    obs = d["obs_rd"][order].astype(np.float32)
    lab = d["label"][order].astype(np.float32)
    ep, tick = d["episode"][order], d["tick"][order]
    obs[:, F_SLOT] = 0.0
    episodes = np.unique(ep)
    val = np.isin(ep, heldout_episodes(np.random.default_rng(seed), episodes, val_fraction))
    o, y, e, t = obs[val], lab[val], ep[val], tick[val]
    last = np.r_[e[1:] != e[:-1], True]
    length, to_end = np.zeros_like(t), np.zeros_like(t)
    ends = np.flatnonzero(last)
    starts = np.r_[0, ends[:-1] + 1]
    for s0, s1 in zip(starts, ends):
        length[s0:s1 + 1] = s1 - s0 + 1
        to_end[s0:s1 + 1] = np.arange(s1 - s0, -1, -1)
    early = length < 1000  # ticks recorded; a 10 s episode that timed out has 1000
    keep = ~(early & (to_end < tail))
    print(f"{dataset}: {val.sum()} held-out samples in {np.unique(e).size} episodes, {early[last].mean():.0%} of them "
          f"ended early; {keep.mean():.1%} of the samples outside their last {tail} ticks")
    for ck in ckpts:
        net, meta = load_net(ck)
        pred = closed_loop_predict(net, o, e, meta["history"], feedback=meta.get("feedback", True))
        r_all, _ = r2_rmse(pred[:, 6:], y[:, 6:])
        r_keep, _ = r2_rmse(pred[keep, 6:], y[keep, 6:])
        print(ck)
        print("  all samples:          " + "  ".join(f"{n} {v:.3f}" for n, v in zip(NAMES, r_all)))
        print("  without the falls:    " + "  ".join(f"{n} {v:.3f}" for n, v in zip(NAMES, r_keep)))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
