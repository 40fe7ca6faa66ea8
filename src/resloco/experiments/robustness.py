"""Robustness to payload and pushes (paper IV.B, Table II and Fig. 3), and the payload / push sweeps.

``resloco experiment robustness``: trotting in place (zero command); a payload far forward on the head
is attached at ``t_payload``; then a sequence of lateral and sagittal pushes. Roll-angle RMS per phase:
A normal (1 s … t_payload), B with payload (t_payload + 0.5 s … first push), C disturbance (first push …
end); "failed" where the robot fell. The payload / push sweep is in :mod:`resloco.experiments.sweep`,
π_RD beside the analytic residual in :mod:`resloco.experiments.rd_compare`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace

import numpy as np

from resloco.controllers import DEFAULT_POLICY
from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.experiments.evaluate import parse_variant
from resloco.files import write_json
from resloco.robots import go1
from resloco.sim.world import Push, WorldConfig

PAPER_TABLE_II = {"vanilla-mpc": ("0.0216", "failed", "failed"), "res-dyn": ("0.0118", "0.0538", "failed"),
                  "res-all": ("0.0212", "0.0197", "0.0695")}
"""Roll RMS (rad) per phase A / B / C from the paper's Table II ("Experimental Result of Robustness Test")."""


VARIANT_SEED = 7000
"""Seed base of the push-sequence variants (:meth:`RobustnessScenario.variant`)."""

HELDOUT_FIRST = 101
"""First of the held-out variants (101, 102, ...): training's validation runs variants 1..5 of Table II
(``TrainConfig.val_table2``) and keeps checkpoints by them, so those five cannot also be the test."""


@dataclass(frozen=True)
class RobustnessScenario:
    payload_mass: float = 6.0
    payload_pos: tuple[float, float, float] = (0.25, 0.0, 0.05)
    """On the head: 0.25 m ahead of the trunk origin (the trunk's front face is at 0.25 m)."""
    t_payload: float = 3.0
    push_force: float = 60.0
    """Push magnitude (N); each push lasts ``push_duration``."""
    push_duration: float = 0.2
    t_pushes: tuple[float, ...] = (6.0, 7.5, 9.0, 10.5)
    directions: tuple[tuple[float, float], ...] = ((0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0))
    """Unit directions (x, y) of the pushes: lateral left, lateral right, forward, backward."""
    duration: float = 12.0

    def pushes(self) -> tuple[Push, ...]:
        return tuple(Push(t, (self.push_force * dx, self.push_force * dy, 0.0), self.push_duration)
                     for t, (dx, dy) in zip(self.t_pushes, self.directions))

    def world(self) -> WorldConfig:
        return WorldConfig(payload_mass=self.payload_mass, payload_pos=self.payload_pos,
                           payload_at=self.t_payload, pushes=self.pushes())

    def variant(self, k: int) -> RobustnessScenario:
        """Seeded variant k ≥ 1 of the push sequence: the four directions in a random order and the
        magnitude scaled by U[0.8, 1.2] (variant 0 is the scenario itself)."""
        if k == 0:
            return self
        rng = np.random.default_rng(VARIANT_SEED + k)
        order = rng.permutation(len(self.directions))
        return replace(self, directions=tuple(self.directions[j] for j in order),
                       push_force=float(self.push_force * rng.uniform(0.8, 1.2)))

    def phases(self) -> dict[str, tuple[float, float]]:
        return {"A": (1.0, self.t_payload), "B": (self.t_payload + 0.5, self.t_pushes[0]),
                "C": (self.t_pushes[0], self.duration)}


def phase_table(tr: dict, summary: dict, sc: RobustnessScenario) -> dict[str, str]:
    """Roll RMS per phase, 'failed' for the phase in which it fell, '-' after."""
    out, fell = {}, summary["fall_time"]
    for name, (a, b) in sc.phases().items():
        if fell is not None and fell < a:
            out[name] = "-"
        elif fell is not None and fell < b:
            out[name] = "failed"
        else:
            sel = (tr["t"] >= a) & (tr["t"] < b)
            out[name] = f"{np.sqrt(np.mean(tr['rpy'][sel, 0] ** 2)):.4f}"
    return out


def survival_of(sc: RobustnessScenario, variants: int, controller: str, policy: str | None = None,
                rd: str | None = None, estimator: str | None = None, rd_checkpoint: str | None = None,
                first: int = 1) -> dict:
    """One controller in the seeded variants first..first + ``variants`` − 1 of scenario ``sc``'s push sequence
    (:meth:`RobustnessScenario.variant`): per variant, survived by the fall rule (``success``) and by the
    strict one (``success_strict``), and its push magnitude (N). ``rd`` and ``estimator`` None: those of
    the name ``controller[:rd[:estimator]]``."""
    name, rd0, est0 = parse_variant(controller)
    controller, rd, estimator = name, rd0 if rd is None else rd, est0 if estimator is None else estimator
    eps = [EpisodeConfig(world=sc.variant(k).world(), cmd=(0.0, 0.0, 0.0), duration=sc.duration, seed=k)
           for k in range(first, first + variants)]
    rs = run_episodes(eps, controller=controller, record=False, policy=policy, rd=rd, estimator=estimator,
                      rd_checkpoint=rd_checkpoint)
    return {"success": [r["summary"]["success"] for r in rs],
            "success_strict": [r["summary"]["success_strict"] for r in rs],
            "push_force": [float(np.linalg.norm(e.world.pushes[0].force)) for e in eps]}


def default_controllers() -> tuple[str, ...]:
    """vanilla-mpc and res-dyn, plus res-all when the shipped π_RF checkpoint is present."""

    return ("vanilla-mpc", "res-dyn") + (("res-all",) if os.path.exists(DEFAULT_POLICY) else ())


def robustness_experiment(out: str = "runs/robustness", controllers=None,
                          scenario: RobustnessScenario = RobustnessScenario(), policy: str | None = None,
                          progress: bool = True, rd_checkpoint: str | None = None, variants: int = 0,
                          push_forces: tuple[float, ...] = (), heldout: int = 0) -> dict:
    """Each controller is a variant "controller[:rd[:estimator]]" as in ``resloco eval``. With
    ``variants`` > 0 each controller also runs that many seeded variants of the push sequence
    (:meth:`RobustnessScenario.variant` 1..variants): how many it survives, by the fall rule and the strict
    one (no shin contact either), goes into ``variants`` of the result and below the table.
    ``push_forces``: the same variants again with the sequence's magnitude set to each of these forces
    (N) before the variant's ±20 % (the push-magnitude sweep, ``push_sweep`` of the result).
    ``heldout`` > 0: that many more variants from :data:`HELDOUT_FIRST` on, which no training or
    checkpoint choice has seen (``heldout`` of the result, with a 95 % Wilson interval in the table).
    Below the table, how each controller's footstep residual reacts to each push (:func:`reactions`)."""
    controllers = default_controllers() if controllers is None else tuple(controllers)
    parsed = variants_of(controllers)
    os.makedirs(out, exist_ok=True)
    ep = EpisodeConfig(world=scenario.world(), cmd=(0.0, 0.0, 0.0), duration=scenario.duration)
    rows, traces = {}, {}
    for name, (ctl, rd, est) in zip(controllers, parsed):
        res = run_episodes([ep], controller=ctl, progress=progress, policy=policy, rd=rd, estimator=est,
                           rd_checkpoint=rd_checkpoint)[0]
        tr, s = res["trace"], res["summary"]
        rows[name] = {"phases": phase_table(tr, s, scenario), "summary": s,
                      "pitch_rms_B": _rms(tr, "rpy", 1, *scenario.phases()["B"]),
                      "height_err_B": _height_err(tr, *scenario.phases()["B"]),
                      "drift_B": planar_drift(tr, *scenario.phases()["B"])}
        traces[name] = tr
        np.savez_compressed(os.path.join(out, f"trace_{name.replace(':', '_')}.npz"), **tr)

    def survival(sc: RobustnessScenario, n: int = variants, first: int = 1) -> dict:
        return {name: survival_of(sc, n, ctl, policy=policy, rd=rd, estimator=est,
                                  rd_checkpoint=rd_checkpoint, first=first)
                for name, (ctl, rd, est) in zip(controllers, parsed)}

    survived = survival(scenario) if variants > 0 else {}
    held = survival(scenario, heldout, HELDOUT_FIRST) if heldout > 0 else {}
    sweep = {f"{f:g}": survival(replace(scenario, push_force=float(f))) for f in push_forces} if variants > 0 else {}
    react = {name: reactions(tr, scenario) for name, tr in traces.items()}
    write_json(os.path.join(out, "robustness.json"), {"scenario": scenario, "rows": rows, "variants": survived,
                                                      "heldout": held, "push_sweep": sweep, "reactions": react})
    md = (_table_md(rows, scenario) + _variants_md(survived) + _heldout_md(held) + _sweep_push_md(sweep)
          + _reactions_md(react))
    with open(os.path.join(out, "table2.md"), "w") as f:
        f.write(md)
    plot_fig3(traces, scenario, os.path.join(out, "fig3.png"))
    plot_fig4(traces, scenario, os.path.join(out, "fig4.png"))
    print(md)
    return rows


def plot_fig4(traces: dict, sc: RobustnessScenario, path: str, window: tuple[float, float] = (-0.6, 1.6)) -> str:
    """Paper Fig. 4: around the first push, the gait diagram (stance bars per leg), the phase residual and
    the foothold residual of each controller, and the footholds top-down in the yaw-aligned frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in traces if n != "vanilla-mpc"] or list(traces)
    t0 = sc.t_pushes[0]
    a, b = t0 + window[0], t0 + window[1]
    fig = plt.figure(figsize=(4.4 * (len(names) + 1), 8.0))
    gs = fig.add_gridspec(3, len(names) + 1)
    axs = [[fig.add_subplot(gs[r, c]) for c in range(len(names))] for r in range(3)]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for col, name in enumerate(names):
        tr = traces[name]
        sel = (tr["t"] >= a) & (tr["t"] < b)
        t = tr["t"][sel]
        ax = axs[0][col]
        for leg in range(4):  # stance bars
            st = tr["stance"][sel, leg].astype(bool)
            edges = np.flatnonzero(np.diff(np.r_[0, st.astype(int), 0]))
            for s0, s1 in zip(edges[::2], edges[1::2]):
                ax.broken_barh([(t[s0], t[s1 - 1] - t[s0])], (3 - leg - 0.4, 0.8), color=colors[leg])
        ax.axvspan(t0, t0 + sc.push_duration, color="tab:red", alpha=0.25)
        ax.axvspan(t0 + sc.push_duration, t0 + sc.push_duration + 1.0, color="0.5", alpha=0.15)
        ax.set_xlim(a, b)
        ax.set_yticks(range(4), list(reversed(go1.LEG_ORDER)))
        ax.set_title(f"{name}: gait around the first push")
        axs[1][col].plot(t, tr["dphi"][sel] if "dphi" in tr else np.zeros((t.size, 4)), lw=1)
        axs[1][col].set_ylabel("phase residual δΦ per tick")
        dp = tr["dp_res"][sel] if "dp_res" in tr else np.zeros((t.size, 4, 3))
        axs[2][col].plot(t, np.linalg.norm(dp[..., :2], axis=-1), lw=1)
        axs[2][col].set_ylabel("|δp_xy| (m)")
        axs[2][col].set_xlabel("t (s)")
        for r in (1, 2):
            axs[r][col].axvspan(t0, t0 + sc.push_duration, color="tab:red", alpha=0.25)
            axs[r][col].set_xlim(a, b)
    ax = fig.add_subplot(gs[:, -1])
    for k, name in enumerate(names):
        tr = traces[name]
        sel = np.flatnonzero((tr["t"] >= a) & (tr["t"] < b))
        if sel.size == 0:
            continue
        land = sel[1:][np.diff(tr["stance"][sel].astype(int), axis=0).max(axis=1) > 0] if sel.size > 1 else sel
        base = tr["p"][sel[0], :2]
        for leg in range(4):
            rows = land[tr["stance"][land, leg].astype(bool)] if land.size else land
            pts = tr["foothold"][rows, leg, :2] - base
            ax.plot(pts[:, 0], pts[:, 1], "o" if k == 0 else "x", color=colors[leg], ms=5,
                    label=f"{name} {go1.LEG_ORDER[leg]}")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("touchdowns, top-down,\nrelative to the trunk at the window start")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


REACTION_WINDOW = 0.4
"""Seconds after a push's start in which :func:`reactions` looks for the footstep residual's response."""


def stance_segments(tr: dict) -> list[tuple[float, float]]:
    """(start time, duration) of every stance segment of every leg in a 100 Hz trace, in time order;
    segments cut by the trace's ends are left out."""
    t, out = tr["t"], []
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.01
    for leg in range(tr["stance"].shape[1]):
        edges = np.diff(np.r_[0, tr["stance"][:, leg].astype(int), 0])
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        out += [(float(t[a]), (b - a) * dt) for a, b in zip(starts, ends) if a > 0 and b < len(t)]
    return sorted(out)


def reactions(tr: dict, sc: RobustnessScenario) -> dict:
    """How the footstep residual reacts to each push (the paper's Fig. 4): per push, the shortest stance
    that starts within ``REACTION_WINDOW`` s after its start, against the median stance of phase A
    (``stance_change``, relative), and the largest |δp_xy| of any leg in that window (m); for phase A,
    the RMS |δp_xy| over legs and ticks (m) and the mean phase residual per tick."""
    segs = stance_segments(tr)
    a0, a1 = sc.phases()["A"]
    nominal = np.median([d for s, d in segs if a0 <= s < a1]) if any(a0 <= s < a1 for s, _ in segs) else np.nan
    dp = np.linalg.norm(tr["dp_res"][..., :2], axis=-1)  # (T, 4)
    t = tr["t"]
    pushes = []
    for tp in sc.t_pushes:
        if t[-1] < tp:
            break
        win = (t >= tp) & (t < tp + REACTION_WINDOW)
        d = [dur for s, dur in segs if tp <= s < tp + REACTION_WINDOW]
        pushes.append({"time": float(tp), "stance_change": float(min(d) / nominal - 1.0) if d else None,
                       "max_dp_xy": float(dp[win].max()) if win.any() else None})
    sel = (t >= a0) & (t < a1)
    return {"stance_A": float(nominal), "rms_dp_xy_A": float(np.sqrt(np.mean(dp[sel] ** 2))),
            "mean_dphi_A": float(np.mean(tr["dphi"][sel])), "pushes": pushes}


def _reactions_md(react: dict) -> str:
    react = {k: v for k, v in react.items() if k != "vanilla-mpc"}
    if not react:
        return ""
    n = max(len(v["pushes"]) for v in react.values())
    lines = ["", f"Footstep residual's reaction to each push (paper Fig. 4), within {REACTION_WINDOW:g} s of its "
             "start: shortest stance against phase A's median, and largest |δp_xy| of any leg; phase A: RMS "
             "|δp_xy| and mean phase residual per tick.", "",
             r"| controller | stance A (s) | RMS \|δp_xy\| A (cm) | δΦ A | "
             + " | ".join(rf"push {i + 1}: stance, max \|δp_xy\| (cm)" for i in range(n)) + " |",
             "| --- " * (4 + n) + "|"]
    for name, r in react.items():
        cells = [f"{100 * p['stance_change']:+.0f} %, {100 * p['max_dp_xy']:.1f}"
                 if p["stance_change"] is not None and p["max_dp_xy"] is not None else "-" for p in r["pushes"]]
        cells += ["fell"] * (n - len(cells))
        lines.append(f"| {name} | {r['stance_A']:.3f} | {100 * r['rms_dp_xy_A']:.2f} | {r['mean_dphi_A']:.4f} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _sweep_push_md(sweep: dict) -> str:
    if not sweep:
        return ""
    forces = list(sweep)
    names = list(sweep[forces[0]])
    n = len(sweep[forces[0]][names[0]]["success"])
    lines = ["", f"Push-magnitude sweep: the four-push sequence at each magnitude, {n} seeded variants each "
             "(order shuffled, magnitude x U[0.8, 1.2]); survived, strict (lenient).", "",
             "| controller | " + " | ".join(f"{f} N" for f in forces) + " |", "| --- " * (1 + len(forces)) + "|"]
    for name in names:
        cells = [f"{sum(sweep[f][name]['success_strict'])} ({sum(sweep[f][name]['success'])}) / {n}" for f in forces]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _rms(tr, key, i, a, b):
    sel = (tr["t"] >= a) & (tr["t"] < b)
    return float(np.sqrt(np.mean(tr[key][sel, i] ** 2))) if sel.any() else None


def _height_err(tr, a, b):
    sel = (tr["t"] >= a) & (tr["t"] < b)
    return float(np.mean(tr["p"][sel, 2]) - go1.NOMINAL_HEIGHT) if sel.any() else None


def planar_drift(tr, a, b=float("inf")):
    """Mean planar speed of the trunk (m/s) over [a, b) of a trace: displacement over time."""
    sel = np.flatnonzero((tr["t"] >= a) & (tr["t"] < b))
    if sel.size < 2:
        return None
    return float(np.linalg.norm(tr["p"][sel[-1], :2] - tr["p"][sel[0], :2]) / (tr["t"][sel[-1]] - tr["t"][sel[0]]))


def _f(v, nd=3):
    return "-" if v is None else f"{v:.{nd}f}"


def variants_of(controllers) -> list:
    """(controller, rd, estimator) of each "controller[:rd[:estimator]]" name."""

    return [parse_variant(c) for c in controllers]


def _variants_md(survived: dict) -> str:
    if not survived:
        return ""
    n = len(next(iter(survived.values()))["success"])
    lines = ["", f"{n} seeded variants of the push sequence (order shuffled, magnitude x U[0.8, 1.2]): "
             "survived (strict: no shin contact either).", "", "| controller | survived | strict |",
             "| --- | --- | --- |"]
    for name, v in survived.items():
        lines.append(f"| {name} | {sum(v['success'])} / {n} | {sum(v['success_strict'])} / {n} |")
    return "\n".join(lines) + "\n"


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion k / n (95 % for z = 1.96)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(max(0.0, c - h)), float(min(1.0, c + h))


def _heldout_md(held: dict) -> str:
    if not held:
        return ""
    n = len(next(iter(held.values()))["success"])
    lines = ["", f"{n} held-out variants ({HELDOUT_FIRST} to {HELDOUT_FIRST + n - 1}; no training run or checkpoint "
             "choice saw them): survived, strict, with its 95 % Wilson interval; lenient.", "",
             "| controller | strict | 95 % interval | lenient |", "| --- | --- | --- | --- |"]
    for name, v in held.items():
        k = int(sum(v["success_strict"]))
        lo, hi = wilson(k, n)
        lines.append(f"| {name} | {k} / {n} | {100 * lo:.0f}-{100 * hi:.0f} % | {sum(v['success'])} / {n} |")
    return "\n".join(lines) + "\n"


def _table_md(rows: dict, sc: RobustnessScenario) -> str:
    lines = [f"Payload {sc.payload_mass:g} kg at {sc.payload_pos} (trunk frame) from t = {sc.t_payload:g} s; "
             f"pushes of {sc.push_force:g} N x {sc.push_duration:g} s at t = "
             f"{', '.join(f'{t:g}' for t in sc.t_pushes)} s.",
             "", "| controller | A normal | B payload | C disturbance | paper A / B / C | pitch RMS B "
             "| height err B (m) "
             "| drift B (m/s) |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    d = RobustnessScenario()
    papers = sc.payload_mass == d.payload_mass and sc.push_force == d.push_force  # the paper's scenario only
    for name, r in rows.items():
        p = r["phases"]
        paper = " / ".join(PAPER_TABLE_II.get(name, ("-", "-", "-"))) if papers else "-"
        lines.append(f"| {name} | {p['A']} | {p['B']} | {p['C']} | {paper} | {_f(r['pitch_rms_B'], 4)} | "
                     f"{_f(r['height_err_B'])} | {_f(r['drift_B'])} |")
    return "\n".join(lines) + "\n"


def plot_fig3(traces: dict, sc: RobustnessScenario, path: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    for name, tr in traces.items():
        axs[0].plot(tr["t"], tr["rpy"][:, 0], label=name, lw=1)
    axs[0].set_ylabel("roll (rad)")
    axs[0].legend(loc="upper left")
    rd = next((tr for name, tr in traces.items() if name != "vanilla-mpc"), None)
    if rd is not None:
        for i, lab in zip(range(6, 9), ("v̇_x", "v̇_y", "v̇_z")):
            axs[1].plot(rd["t"], rd["f_res"][:, i], label=lab, lw=1)
        for i, lab in zip(range(9, 12), ("ω̇_x", "ω̇_y", "ω̇_z")):
            axs[2].plot(rd["t"], rd["f_res"][:, i], label=lab, lw=1)
        axs[1].set_ylabel("RD linear (m/s²)")
        axs[2].set_ylabel("RD angular (rad/s²)")
        axs[1].legend(loc="upper left", ncol=3, fontsize=8)
        axs[2].legend(loc="upper left", ncol=3, fontsize=8)
    for ax in axs:
        ax.axvline(sc.t_payload, color="tab:orange", ls="--", lw=1)
        for t in sc.t_pushes:
            ax.axvspan(t, t + sc.push_duration, color="tab:red", alpha=0.25)
    axs[0].set_title(f"{sc.payload_mass:g} kg head payload (dashed) and pushes (red)")
    axs[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
