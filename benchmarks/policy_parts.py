"""Which part of π_RF carries its success: the shipped policy on the validation episodes (seed 2000)
with its foothold outputs zeroed or halved, or its phase outputs replaced by a constant, beside the
best constant policy (res-const). Each variant is the checkpoint with rows of its output layer edited
(mean actions only; the deterministic policy is evaluated). With ``--robustness``, the same variants in
Table II's scenario instead (6 kg on the head, the four pushes): the nominal sequence's drift under the
payload, the seeded variants of the push sequence survived at 60 N and at the ``--forces`` given, and
the ``--heldout`` variants at 60 N that no training run or checkpoint choice saw.

    python benchmarks/policy_parts.py [--episodes 100] [--jobs 2] > results/policy_parts.md
    python benchmarks/policy_parts.py --robustness > results/policy_parts_robustness.md
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import tempfile

import torch

from resloco.controllers import DEFAULT_POLICY
from resloco.experiments.evaluate import evaluate
from resloco.residual.variants import ActionSpace

PARTS = ActionSpace().slices()


def _edited(src: str, dst: str, foothold_scale: float = 1.0, phase: float | None = None) -> str:
    ck = torch.load(src, weights_only=True)
    sd = ck["actor_state_dict"]
    w, b = sd["mlp.4.weight"], sd["mlp.4.bias"]
    f, p = PARTS["footholds"], PARTS["phase"]
    w[f] *= foothold_scale
    b[f] *= foothold_scale
    if phase is not None:
        w[p] = 0.0
        b[p] = phase
    torch.save(ck, dst)
    return dst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=2000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--policy", default=None, help="π_RF checkpoint (default: the shipped one)")
    ap.add_argument("--robustness", action="store_true", help="Table II's scenario instead of validation")
    ap.add_argument("--forces", default="80,100", help="--robustness: push magnitudes (N) beside 60 N")
    ap.add_argument("--heldout", type=int, default=20, help="--robustness: held-out variants at 60 N")
    a = ap.parse_args()
    src = a.policy or DEFAULT_POLICY
    variants = (("all (the policy)", {}), ("footholds zeroed, its phase", {"foothold_scale": 0.0}),
                ("footholds halved, its phase", {"foothold_scale": 0.5}),
                ("its footholds, constant phase 0.75", {"phase": 0.75}),
                ("its footholds, constant phase 1.0", {"phase": 1.0}),
                ("zero footholds, constant phase 1.0 (res-const)", {"foothold_scale": 0.0, "phase": 1.0}))
    if a.robustness:
        _robustness(src, variants, tuple(float(f) for f in a.forces.split(",") if f), heldout=a.heldout)
        return
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, kw) in enumerate(variants):
            pol = _edited(src, os.path.join(tmp, f"v{i}.pt"), **kw)
            r = evaluate(("res-all",), out=os.path.join(tmp, f"e{i}"), seed=a.seed, n=a.episodes, policy=pol,
                         jobs=a.jobs, verbose=False)["res-all"]
            rows.append((name, r))
    print(f"π_RF with parts of its output replaced, {a.episodes} validation episodes (seed {a.seed}), Table I, "
          "10 s.\n")
    print("| π_RF outputs used | success, strict | success | rms_vel_error, successful | \\|v_x\\| 1.2+ |")
    print("| --- | --- | --- | --- | --- |")
    for name, r in rows:
        fast = r["success_by_abs_vx"].get("1.2-inf")
        print(f"| {name} | {100 * r['success_rate_strict']:.0f} % | {100 * r['success_rate']:.0f} % | "
              f"{r['rms_vel_error_success_mean']:.3f} | {'-' if fast is None else f'{100 * fast:.0f} %'} |")


def _robustness(src: str, variants, forces: tuple[float, ...], n: int = 5, heldout: int = 20) -> None:
    from resloco.experiments.robustness import HELDOUT_FIRST, robustness_experiment

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, kw) in enumerate(variants):
            pol = _edited(src, os.path.join(tmp, f"v{i}.pt"), **kw)
            out = os.path.join(tmp, f"r{i}")
            with contextlib.redirect_stdout(io.StringIO()):  # its own report; the table below sums them up
                r = robustness_experiment(out=out, controllers=("res-all",), policy=pol, progress=False,
                                          variants=n, push_forces=forces, heldout=heldout)["res-all"]
            with open(os.path.join(out, "robustness.json")) as f:
                got = json.load(f)
            counts = [sum(got["variants"]["res-all"]["success_strict"])]
            counts += [sum(got["push_sweep"][f"{f:g}"]["res-all"]["success_strict"]) for f in forces]
            held = sum(got["heldout"]["res-all"]["success_strict"]) if heldout else None
            rows.append((name, r["drift_B"], r["pitch_rms_B"], counts, held))
    heads = " | ".join(f"{f:g} N" for f in (60.0, *forces))
    if heldout:
        heads += f" | held-out {HELDOUT_FIRST}-{HELDOUT_FIRST + heldout - 1}, 60 N"
    print(f"π_RF with parts of its output replaced, in Table II's scenario (6 kg on the head, four pushes): "
          f"drift and pitch RMS under the payload (phase B) in the nominal sequence, and of {n} seeded "
          "variants of the push sequence, those survived by the strict rule.\n")
    print(f"| π_RF outputs used | drift B (m/s) | pitch RMS B (rad) | {heads} |")
    print("| --- | --- | --- | " + " | ".join("---" for _ in (60.0, *forces)) + (" | ---" if heldout else "")
          + " |")
    for name, drift, pitch, counts, held in rows:
        cells = [f"{c} / {n}" for c in counts] + ([f"{held} / {heldout}"] if heldout else [])
        print(f"| {name} | {drift:.3f} | {pitch:.3f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
