"""``resloco experiment rd-compare``: π_RD beside the analytic residual on the robustness scenario."""

from __future__ import annotations

import os

import numpy as np

from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.experiments.robustness import RobustnessScenario
from resloco.files import write_json

AGAINST = ("learned", "window")


def lagged_correlation(a: np.ndarray, b: np.ndarray, dt: float, max_lag: float = 0.5) -> tuple[float, float]:
    """(correlation at zero lag, lag in s at which b best matches a: positive when b trails a)."""
    a, b = a - a.mean(), b - b.mean()
    if a.std() == 0 or b.std() == 0:
        return 0.0, 0.0
    n = int(round(max_lag / dt))
    lags = range(-n, n + 1)
    c = [np.corrcoef(a[max(0, -k):len(a) - max(0, k)], b[max(0, k):len(b) - max(0, -k)])[0, 1] for k in lags]
    return float(np.corrcoef(a, b)[0, 1]), float(list(lags)[int(np.argmax(c))] * dt)


def rd_compare_experiment(out: str = "runs/rd_compare", rd_checkpoint: str | None = None,
                          estimator: str = "kf", scenario: RobustnessScenario = RobustnessScenario(),
                          against: str = "learned") -> dict:
    """A residual-dynamics estimate beside the filtered analytic residual on the robustness scenario, on
    the same run. ``against="learned"``: res-dyn is driven by the analytic residual while π_RD, fed the
    same (estimated) state, predicts it. ``against="window"``: resdyn-window is driven by its sliding-window
    estimate while the analytic residual runs beside it. Writes rd_compare.png (both over time, per
    component) and rd_compare.json (RMS difference per phase and component, correlation and lag per
    component, and where the two disagree most)."""
    if against not in AGAINST:
        raise ValueError(f"rd-compare --against {against!r} is not known; allowed: {', '.join(AGAINST)}")
    os.makedirs(out, exist_ok=True)
    ep = EpisodeConfig(world=scenario.world(), cmd=(0.0, 0.0, 0.0), duration=scenario.duration)
    if against == "learned":
        res = run_episodes([ep], controller="res-dyn", rd="analytic+learned", estimator=estimator,
                           rd_checkpoint=rd_checkpoint, progress=True)[0]
        tr = res["trace"]
        t, fa, fl = tr["t"], tr["f_res"], tr["f_res_shadow"]
        label = "π_RD (learned)"
    else:
        res = run_episodes([ep], controller="resdyn-window", rd="window+analytic", estimator=estimator,
                           progress=True)[0]
        tr = res["trace"]
        t, fa, fl = tr["t"], tr["f_res_shadow"], tr["f_res"]
        label = "sliding window"
    names = ("v̇_x", "v̇_y", "v̇_z", "ω̇_x", "ω̇_y", "ω̇_z")
    report: dict = {"summary": res["summary"], "estimator": estimator, "against": against, "phases": {}}
    live = t >= scenario.phases()["A"][0]
    report["correlation_and_lag_s"] = {n: lagged_correlation(fa[live, 6 + i], fl[live, 6 + i], float(t[1] - t[0]))
                                       for i, n in enumerate(("v̇_x", "v̇_y", "v̇_z", "ω̇_x", "ω̇_y", "ω̇_z"))}
    for ph, (a, b) in scenario.phases().items():
        sel = (t >= a) & (t < b)
        if sel.any():
            d = fl[sel, 6:12] - fa[sel, 6:12]
            report["phases"][ph] = {n: float(np.sqrt(np.mean(d[:, i] ** 2))) for i, n in enumerate(names)}
    err = np.linalg.norm(fl[:, 6:9] - fa[:, 6:9], axis=1)
    err[t < scenario.phases()["A"][0]] = 0.0  # the landing and settling: the MPC gets no residual then
    worst = np.argsort(err)[::-1][:5]
    report["largest_linear_disagreement"] = [{"t": float(t[i]), "norm": float(err[i])} for i in worst]
    write_json(os.path.join(out, "rd_compare.json"), report)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(6, 1, figsize=(9, 11), sharex=True)
    for i, (ax, n) in enumerate(zip(axs, names)):
        ax.plot(t, fa[:, 6 + i], lw=1, label="analytic (filtered)")
        ax.plot(t, fl[:, 6 + i], lw=1, label=label)
        ax.set_ylabel(n)
        ax.axvline(scenario.t_payload, color="tab:orange", ls="--", lw=1)
        for tp in scenario.t_pushes:
            ax.axvspan(tp, tp + scenario.push_duration, color="tab:red", alpha=0.25)
    axs[0].legend(loc="upper left", fontsize=8)
    axs[0].set_title(f"residual dynamics, analytic vs {label} ({estimator} state); payload dashed, pushes red")
    axs[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "rd_compare.png"), dpi=100)
    plt.close(fig)
    return report
