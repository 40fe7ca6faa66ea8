"""``resloco experiment rd-compare``: π_RD beside the analytic residual on the robustness scenario."""

from __future__ import annotations

import os

import numpy as np

from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.experiments.report import write_json
from resloco.experiments.robustness import RobustnessScenario


def rd_compare_experiment(out: str = "runs/rd_compare", rd_checkpoint: str | None = None,
                          estimator: str = "kf", scenario: RobustnessScenario = RobustnessScenario()) -> dict:
    """π_RD beside the analytic residual on the robustness scenario: res-dyn is driven by the analytic
    residual while π_RD, fed the same (estimated) state, predicts it. Writes rd_compare.png (both over
    time, per component) and rd_compare.json (RMS difference per phase and component, and where the two
    disagree most)."""
    os.makedirs(out, exist_ok=True)
    ep = EpisodeConfig(world=scenario.world(), cmd=(0.0, 0.0, 0.0), duration=scenario.duration)
    res = run_episodes([ep], controller="res-dyn", rd="analytic+learned", estimator=estimator,
                       rd_checkpoint=rd_checkpoint, progress=True)[0]
    tr = res["trace"]
    t, fa, fl = tr["t"], tr["f_res"], tr["f_res_shadow"]
    names = ("v̇_x", "v̇_y", "v̇_z", "ω̇_x", "ω̇_y", "ω̇_z")
    report: dict = {"summary": res["summary"], "estimator": estimator, "phases": {}}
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
        ax.plot(t, fl[:, 6 + i], lw=1, label="π_RD (learned)")
        ax.set_ylabel(n)
        ax.axvline(scenario.t_payload, color="tab:orange", ls="--", lw=1)
        for tp in scenario.t_pushes:
            ax.axvspan(tp, tp + scenario.push_duration, color="tab:red", alpha=0.25)
    axs[0].legend(loc="upper left", fontsize=8)
    axs[0].set_title(f"residual dynamics, analytic vs learned ({estimator} state); payload dashed, pushes red")
    axs[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "rd_compare.png"), dpi=100)
    plt.close(fig)
    return report
