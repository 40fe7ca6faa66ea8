"""`resloco fit-rd`: supervised learning of π_RD on the dataset collected while π_RF trains.

Samples are regrouped by episode and ordered by tick; input i is the window of o_RD frames
[i, i − 1, …, i − h] of its episode (the first frame repeated before the episode start), target the
filtered analytic residual f̂_i. Episodes, not samples, are split into train and held-out sets, so no
window straddles the split. Loss: MSE on standardised outputs. Adam; early stopping on the held-out loss.

Because f̂_{k−1} is an input, the network is fed its own output at deployment. Trained on the analytic
f̂_{k−1} alone it leans on that input and drifts once it sees its own. So from the second epoch on the
f̂_{k−1} slots hold the network's own closed-loop predictions over the training episodes (recomputed every
epoch, DAgger-style), plus Gaussian noise (``feedback_noise`` × the label's standard deviation). Held-out
metrics are reported twice: teacher-forced (the analytic f̂_{k−1} as input) and closed-loop (the network's
own previous prediction, as deployed).

Run folder: ``config.json``, ``curve.csv`` / ``curve.png`` (loss per epoch), ``checkpoint.pt`` (best held-out
closed-loop loss, written atomically), ``last.pt`` (for ``--resume``), ``metrics.json`` (per-component R² and RMSE).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from resloco.checkpoints import load_checkpoint, stamp
from resloco.files import atomic_write, git_revision, write_csv_rows, write_json
from resloco.learn.dataset import dataset_size, load_dataset
from resloco.residual.learned import F_DIM, F_SLOT, OBS_RD_DIM, make_net

COMPONENTS = ("p_x", "p_y", "p_z", "roll", "pitch", "yaw", "v_x", "v_y", "v_z", "w_x", "w_y", "w_z")
"""Names of the 12 residual components (time derivatives of these SRBM states)."""


@dataclass(frozen=True)
class FitConfig:
    """Fit of π_RD to a residual-dynamics dataset (``resloco fit-rd``): its data, network and optimisation."""

    # data and inputs
    dataset: str = "runs/rd_dataset"
    """Folder of the residual-dynamics dataset (``resloco train --env.dataset-dir``)."""
    max_samples: int | None = None
    """Use at most this many samples (the first episodes in id order); None: all."""
    val_fraction: float = 0.1
    """Share of the episodes held out (they also choose the epoch)."""
    history: int = 4
    """h: frames before the current one (the input is (h + 1) · 57)."""
    feedback: bool = True
    """Keep the paper's f̂_{k−1} input. False zeroes its slots in training and deployment: the network then
    sees measurements only, and its teacher-forced and closed-loop predictions are the same."""
    feedback_noise: float = 0.1
    """Noise (in label standard deviations) on the f̂_{k−1} input while training."""
    closed_loop_training: bool = True
    """From the second epoch on, fill the f̂_{k−1} input slots with the network's own closed-loop predictions
    over the training episodes (recomputed every epoch, DAgger-style), so it learns on the inputs it will
    see deployed; the first epoch uses the analytic labels."""

    # network and random draws
    hidden_dims: tuple[int, ...] = (256, 128)
    """Hidden layers of π_RD."""
    seed: int = 0
    """Seed of the split, the sampling and the network's initialisation."""

    # optimisation
    epochs: int = 40
    """Largest number of epochs (the fit stops earlier after ``patience``)."""
    samples_per_epoch: int = 1_000_000
    """Training windows drawn (without replacement) per epoch."""
    batch_size: int = 4096
    """Windows per gradient step."""
    lr: float = 1e-3
    """Adam's learning rate at the start; with ``--resume`` a rate given replaces the saved one."""
    lr_plateau: int = 2
    """Halve the learning rate after every this many epochs without a better held-out loss (down to
    ``lr_min``); 0 keeps it fixed. The held-out loss at a fixed 1e-3 is noisy from epoch to epoch; the
    smaller steps let the fit settle into the minimum it was bouncing around."""
    lr_min: float = 1e-5
    """Smallest rate the plateau halving reaches."""
    patience: int = 5
    """Stop after this many epochs without a better held-out loss."""

    # evaluation
    closed_loop_episodes: int = 1000
    """Held-out episodes for the closed-loop metrics."""
    def __post_init__(self):
        if self.lr_plateau < 0 or not self.lr_min > 0:
            raise ValueError(f"fit-rd lr_plateau={self.lr_plateau!r} must be >= 0 and lr_min={self.lr_min!r} > 0")
        for name in ("history", "epochs", "samples_per_epoch", "batch_size", "patience", "closed_loop_episodes"):
            v = getattr(self, name)
            if v < (0 if name == "history" else 1):
                raise ValueError(f"fit-rd {name}={v!r} is invalid; allowed: >= {0 if name == 'history' else 1}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"fit-rd val_fraction={self.val_fraction!r} is invalid; allowed: 0 < v < 1")
        if self.lr <= 0 or self.feedback_noise < 0:
            raise ValueError(f"fit-rd lr={self.lr!r} must be > 0 and feedback_noise={self.feedback_noise!r} >= 0")


def episode_windows(episode: np.ndarray, tick: np.ndarray, history: int):
    """Order samples by (episode, tick) and return (order, windows): ``windows[i, d]`` is the row (in the
    new order) of frame i − d of the same episode, clamped at the episode's first frame."""
    order = np.lexsort((tick, episode))
    ep = episode[order]
    n = ep.size
    new = np.r_[True, ep[1:] != ep[:-1]] if n else np.zeros(0, dtype=bool)
    start = np.maximum.accumulate(np.where(new, np.arange(n), 0)) if n else np.zeros(0, dtype=np.int64)
    ar = np.arange(n)
    win = np.stack([np.maximum(ar - d, start) for d in range(history + 1)], axis=1)
    return order, win


def r2_rmse(pred: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-component R² (1 − SSE/SST) and RMSE."""
    err = pred - true
    sse = (err**2).sum(0)
    sst = ((true - true.mean(0)) ** 2).sum(0)
    return 1.0 - sse / np.maximum(sst, 1e-12), np.sqrt((err**2).mean(0))


def closed_loop_predict(net, obs: np.ndarray, ep: np.ndarray, history: int, chunk: int = 2000,
                        feedback: bool = True) -> np.ndarray:
    """Run π_RD over whole episodes feeding back its own f̂ (as deployed). obs (n, 57) ordered by
    (episode, tick); returns the prediction for every row (n, 12)."""
    import torch

    starts_all = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    ends_all = np.r_[starts_all[1:], ep.size]
    by_len = np.argsort(ends_all - starts_all, kind="stable")  # chunks of similar length: little padding
    starts_all, ends_all = starts_all[by_len], ends_all[by_len]
    pred = np.zeros((ep.size, F_DIM), dtype=np.float32)
    for c in range(0, starts_all.size, chunk):
        starts, ends = starts_all[c:c + chunk], ends_all[c:c + chunk]
        lengths = ends - starts
        E, T = starts.size, int(lengths.max())
        rows = np.minimum(starts[:, None] + np.arange(T)[None, :], ends[:, None] - 1)
        valid = np.arange(T)[None, :] < lengths[:, None]
        hist = np.zeros((E, history + 1, OBS_RD_DIM), dtype=np.float32)
        f_prev = np.zeros((E, F_DIM), dtype=np.float32)
        with torch.inference_mode():
            for t in range(T):
                frame = obs[rows[:, t]].copy()
                frame[:, F_SLOT] = f_prev if feedback else 0.0
                hist = np.repeat(frame[:, None], history + 1, axis=1) if t == 0 else \
                    np.concatenate([frame[:, None], hist[:, :-1]], axis=1)
                f_prev = net(torch.from_numpy(hist.reshape(E, -1))).numpy()
                ok = valid[:, t]
                pred[rows[ok, t]] = f_prev[ok]
    return pred


def heldout_episodes(rng, episodes: np.ndarray, fraction: float) -> np.ndarray:
    """The held-out split by episode: ``fraction`` of ``episodes`` (at least one), drawn from ``rng``."""
    return rng.choice(episodes, size=max(1, int(round(fraction * episodes.size))), replace=False)


def previous_in_episode(values: np.ndarray, ep: np.ndarray) -> np.ndarray:
    """values shifted by one row within each episode (zeros at an episode's first row)."""
    out = np.zeros_like(values)
    out[1:] = values[:-1]
    out[np.r_[True, ep[1:] != ep[:-1]]] = 0.0
    return out


def fit_rd(cfg: FitConfig, out: str, resume: bool = False, progress: bool = True,
           resume_lr: float | None = None) -> dict:
    """``resume_lr``: on ``resume``, set the optimizer's learning rate to this instead of the saved one."""
    import torch

    os.makedirs(out, exist_ok=True)
    last_path, best_path = os.path.join(out, "last.pt"), os.path.join(out, "checkpoint.pt")
    if resume and not os.path.exists(last_path):
        raise ValueError(f"--resume: no checkpoint at {last_path}")
    t_start = time.time()
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    n_disk, bytes_disk = dataset_size(cfg.dataset)
    d = load_dataset(cfg.dataset)
    order, win = episode_windows(d["episode"], d["tick"], cfg.history)
    obs = d["obs_rd"][order].astype(np.float32)
    lab = d["label"][order].astype(np.float32)
    ep = d["episode"][order]
    del d
    if not cfg.feedback:
        obs[:, F_SLOT] = 0.0
    episodes = np.unique(ep)
    if cfg.max_samples is not None and cfg.max_samples < ep.size:
        keep = ep <= ep[cfg.max_samples - 1]
        obs, lab, ep, win = obs[keep], lab[keep], ep[keep], win[keep]
        episodes = np.unique(ep)
    if episodes.size < 2:
        raise ValueError(f"dataset {cfg.dataset!r} has {episodes.size} episode(s); fit-rd needs at least 2")
    val_eps = heldout_episodes(rng, episodes, cfg.val_fraction)
    is_val = np.isin(ep, val_eps)
    tr_rows, va_rows = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    write_json(os.path.join(out, "config.json"), {"fit": cfg, "git": git_revision(), "seed": cfg.seed})

    net = make_net(cfg.history, cfg.hidden_dims)
    frames = obs[tr_rows]
    in_mean = np.tile(frames.mean(0), cfg.history + 1)
    in_std = np.tile(frames.std(0) + 1e-3, cfg.history + 1)
    out_mean, out_std = lab[tr_rows].mean(0), lab[tr_rows].std(0) + 1e-6
    del frames
    net.in_mean[:] = torch.from_numpy(in_mean)
    net.in_std[:] = torch.from_numpy(in_std)
    net.out_mean[:] = torch.from_numpy(out_mean)
    net.out_std[:] = torch.from_numpy(out_std)
    opt = torch.optim.Adam(net.mlp.parameters(), lr=cfg.lr)
    noise_scale = (cfg.feedback_noise * out_std).astype(np.float32)

    feedback = None  # (n, 12): f̂ fed back in the o_RD frames, None = the analytic labels in obs

    def batch(rows: np.ndarray, noisy: bool):
        x = obs[win[rows]]  # (B, h+1, 57)
        if feedback is not None and noisy:
            x[..., F_SLOT] = feedback[win[rows]]
        if noisy and cfg.feedback and cfg.feedback_noise > 0:
            x[..., F_SLOT] += rng.standard_normal((len(rows), cfg.history + 1, F_DIM)).astype(np.float32) * noise_scale
        y = (lab[rows] - out_mean) / out_std
        return torch.from_numpy(x.reshape(len(rows), -1)), torch.from_numpy(y.astype(np.float32))

    def val_loss() -> float:
        """Held-out MSE (standardised) of the closed-loop predictions, as deployed: the model is selected
        on what it does when fed its own f̂, not on the teacher-forced inputs."""
        net.eval()
        pred = closed_loop_predict(net, obs[va_rows], ep[va_rows], cfg.history, feedback=cfg.feedback)
        return float((((pred - lab[va_rows]) / out_std) ** 2).mean())

    rows_log: list[dict] = []
    start_epoch, best, stale = 0, float("inf"), 0
    if resume:
        ck = load_checkpoint(last_path, "--resume checkpoint", ("state_dict", "optimizer", "epoch"), kind="pi_rd")
        net.load_state_dict(ck["state_dict"])
        opt.load_state_dict(ck["optimizer"])
        start_epoch, best, stale, rows_log = ck["epoch"] + 1, ck["best"], ck["stale"], ck["curve"]
        rng = np.random.default_rng([cfg.seed, start_epoch])
        if resume_lr is not None:
            for g in opt.param_groups:
                g["lr"] = resume_lr
            stale = 0  # a new rate gets the full patience

    def save(path: str, epoch: int) -> None:
        payload = {"state_dict": net.state_dict(), "history": cfg.history, "hidden_dims": list(cfg.hidden_dims),
                   "optimizer": opt.state_dict(), "epoch": epoch, "best": best, "stale": stale, "curve": rows_log,
                   "components": COMPONENTS, "obs_rd_dim": OBS_RD_DIM, "feedback": cfg.feedback,
                   "resloco": stamp("pi_rd")}
        atomic_write(path, lambda tmp: torch.save(payload, tmp))

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.epochs, initial=start_epoch, desc="fit-rd", unit="epoch")
    for epoch in range(start_epoch, cfg.epochs):
        if stale >= cfg.patience:
            break
        t0 = time.time()
        if cfg.closed_loop_training and cfg.feedback and epoch > 0:
            net.eval()
            own = np.zeros_like(lab)
            own[tr_rows] = closed_loop_predict(net, obs[tr_rows], ep[tr_rows], cfg.history, feedback=cfg.feedback)
            feedback = previous_in_episode(own, ep)
        net.train()
        pick = rng.permutation(tr_rows)[: cfg.samples_per_epoch]
        tot = 0.0
        for k in range(0, pick.size, cfg.batch_size):
            x, y = batch(pick[k:k + cfg.batch_size], noisy=True)
            loss = ((net.normalized(x) - y) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(y)
        vl = val_loss()
        improved = vl < best
        best, stale = (vl, 0) if improved else (best, stale + 1)
        rows_log.append({"epoch": epoch, "train_loss": tot / max(pick.size, 1), "val_loss": vl,
                         "seconds": time.time() - t0, "lr": opt.param_groups[0]["lr"]})
        if cfg.lr_plateau and stale and stale % cfg.lr_plateau == 0:
            for g in opt.param_groups:
                g["lr"] = max(g["lr"] * 0.5, min(cfg.lr_min, g["lr"]))
        if improved:
            save(best_path, epoch)
        save(last_path, epoch)
        _write_curve(out, rows_log)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(train=f"{rows_log[-1]['train_loss']:.3f}", val=f"{vl:.3f}")
    if bar is not None:
        bar.close()

    # held-out metrics of the best network
    best_ck = load_checkpoint(best_path, "best checkpoint", ("state_dict",), kind="pi_rd")
    net.load_state_dict(best_ck["state_dict"])
    net.eval()
    with torch.inference_mode():
        pred = np.concatenate([net(batch(va_rows[k:k + 16384], noisy=False)[0]).numpy()
                               for k in range(0, va_rows.size, 16384)])
    r2_tf, rmse_tf = r2_rmse(pred, lab[va_rows])
    cl_eps = val_eps[: cfg.closed_loop_episodes]
    cl_mask = np.isin(ep, cl_eps)
    cl_idx = np.flatnonzero(cl_mask)
    pred_cl = closed_loop_predict(net, obs[cl_idx], ep[cl_idx], cfg.history, feedback=cfg.feedback)
    r2_cl, rmse_cl = r2_rmse(pred_cl, lab[cl_idx])
    metrics = {
        "dataset": cfg.dataset, "dataset_samples": int(n_disk), "dataset_bytes": int(bytes_disk),
        "train_samples": int(tr_rows.size), "heldout_samples": int(va_rows.size),
        "train_episodes": int(episodes.size - val_eps.size), "heldout_episodes": int(val_eps.size),
        "closed_loop_episodes": int(cl_eps.size), "best_epoch": int(best_ck["epoch"]),
        "epochs_run": len(rows_log), "fit_seconds": time.time() - t_start,
        "components": list(COMPONENTS),
        "r2_teacher_forced": dict(zip(COMPONENTS, map(float, r2_tf))),
        "rmse_teacher_forced": dict(zip(COMPONENTS, map(float, rmse_tf))),
        "r2_closed_loop": dict(zip(COMPONENTS, map(float, r2_cl))),
        "rmse_closed_loop": dict(zip(COMPONENTS, map(float, rmse_cl))),
        "label_std": dict(zip(COMPONENTS, map(float, out_std))),
    }
    write_json(os.path.join(out, "metrics.json"), metrics)
    return metrics


def _write_curve(out: str, rows: list[dict]) -> None:
    write_csv_rows(os.path.join(out, "curve.csv"), rows)  # rows from before a resume may lack "lr"
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    e = [r["epoch"] for r in rows]
    ax.plot(e, [r["train_loss"] for r in rows], label="train")
    ax.plot(e, [r["val_loss"] for r in rows], label="held-out episodes, closed loop")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (standardised f̂)")
    ax.set_yscale("log")
    lr = [(r["epoch"], r["lr"]) for r in rows if r.get("lr") not in (None, "")]
    if lr:
        ax2 = ax.twinx()
        ax2.step(*zip(*lr), where="post", color="0.6", lw=1, ls="--", label="learning rate")
        ax2.set_yscale("log")
        ax2.set_ylabel("learning rate", color="0.4")
        ax.plot([], [], color="0.6", lw=1, ls="--", label="learning rate (right)")
    ax.legend(loc="center right")
    ax.set_title("π_RD supervised fit")
    fig.tight_layout()
    atomic_write(os.path.join(out, "curve.png"), lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    plt.close(fig)
