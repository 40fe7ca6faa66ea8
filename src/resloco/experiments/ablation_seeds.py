"""Table III over training seeds: ``resloco experiment ablation --merge DIR,DIR,...``.

Reads finished ``resloco experiment ablation`` runs (their ``ablation.json``) on the same episode set and
builds one table from them, without running anything. Each learned row is every training seed found
(``RUNS/NAME/seedK/checkpoint.pt`` in a run's ``policies``): its cells are the mean over the seeds, the
seeds' own values beside. Paired comparisons are made within a seed: a learned row's seed K against
res-all's seed K, a model-based row against each res-all seed; a learned row with several seeds is also
paired with itself across seeds. A pair is taken from one run where that run has both; otherwise a
controller that appears in several runs with the same policy is taken from the first run that has it, and
the report says by how many episodes the copies differ (the run-to-run flips). A learned row that ran a
policy outside the Table III-preset runs (e.g. the shipped π_RF) is left out and listed.
"""

from __future__ import annotations

import json
import os
import re
from itertools import combinations

import numpy as np

from resloco.controllers import LEARNED_BASELINES
from resloco.experiments.ablation import PAPER_TABLE_III, TABLE_III_ROWS
from resloco.experiments.evaluate import paired_against, parse_variant
from resloco.files import write_json, write_report

_SEED_DIR = re.compile(r"(?:^|/)([^/]+)/seed(\d+)/[^/]+$")


def training_seed(name: str, policy: str | None) -> int | None:
    """The K of a policy at ``.../NAME/seedK/FILE``; None for a model-based controller. A learned one whose
    policy is elsewhere gives -1 (not a Table III-preset run)."""
    if parse_variant(name)[0] not in ("res-all",) + LEARNED_BASELINES:
        return None
    m = _SEED_DIR.search((policy or "").replace(os.sep, "/"))
    return int(m.group(2)) if m and m.group(1) == parse_variant(name)[0] else -1


def _load(folder: str) -> dict:
    path = os.path.join(folder, "ablation.json")
    if not os.path.exists(path):
        raise ValueError(f"--merge: {path} not found (a `resloco experiment ablation --out` folder is expected)")
    with open(path) as f:
        return json.load(f)


def _flips(a: dict, b: dict) -> int:
    return sum(x["success"] != y["success"] or x["success_strict"] != y["success_strict"]
               for x, y in zip(a["episodes"], b["episodes"]))


def merge_ablation(folders, out: str = "runs/ablation_seeds", verbose: bool = True) -> dict:
    """One Table III from the ablation runs in ``folders`` (see the module's docstring). Writes
    ``OUT/ablation_seeds.json`` and ``OUT/table3.md``; returns the merged result."""
    folders = list(folders)
    if not folders:
        raise ValueError("--merge needs at least one ablation folder")
    runs = [(f, _load(f)) for f in folders]
    ref_folder, ref = runs[0]
    for f, d in runs[1:]:
        for key in ("episodes", "seed"):
            if d.get(key) != ref.get(key):
                raise ValueError(f"--merge: {f} has {key} {d.get(key)}, {ref_folder} has {ref.get(key)}; "
                                 "only runs on the same episode set can be merged")
        if list(d["cells"]) != list(ref["cells"]):
            raise ValueError(f"--merge: {f} has cells {list(d['cells'])}, {ref_folder} has {list(ref['cells'])}")
    cells = list(ref["cells"])
    every: dict[tuple[str, int | None, str], dict] = {}  # (controller, seed, folder) -> {cell: stats}, run order
    left_out: list[str] = []
    for f, d in runs:
        policies = d.get("policies") or {}
        for c in d["cells"][cells[0]]["stats"]:
            s = training_seed(c, policies.get(c))
            if s == -1:
                left_out.append(f"{c} in `{f}` (policy `{policies.get(c) or 'shipped'}`)")
                continue
            every[(c, s, f)] = {k: d["cells"][k]["stats"][c] for k in cells}
    found: dict[tuple[str, int | None], tuple[str, dict]] = {}  # (controller, seed) -> the first run's
    flips: dict[tuple[str, int | None], int] = {}
    for (c, s, f), stats in every.items():
        if (c, s) not in found:
            found[(c, s)] = (f, stats)
        else:
            first = found[(c, s)][1]
            flips[(c, s)] = max(flips.get((c, s), 0), max(_flips(first[k], stats[k]) for k in cells))
    if not any(c == "res-all" for c, _ in found):
        raise ValueError("--merge: none of the runs has res-all from a Table III-preset run (RUNS/res-all/seedK)")
    names = [c for c in TABLE_III_ROWS if any(n == c for n, _ in found)]
    names += sorted({n for n, _ in found} - set(names))
    base_seeds = sorted(s for n, s in found if n == "res-all")

    rows = {}
    for c in names:
        seeds = sorted((s for n, s in found if n == c), key=lambda s: -1 if s is None else s)
        row = {"seeds": seeds, "runs": {str(s): found[(c, s)][0] for s in seeds}, "cells": {}}
        for k in cells:
            per = {s: found[(c, s)][1][k] for s in seeds}
            rms = [v["rms_vel_error_success_mean"] for v in per.values() if v["rms_vel_error_success_mean"] is not None]
            cell = {"success_rate": float(np.mean([v["success_rate"] for v in per.values()])),
                    "success_rate_strict": float(np.mean([v["success_rate_strict"] for v in per.values()])),
                    "rms_vel_error_success_mean": float(np.mean(rms)) if rms else None,
                    "per_seed": {str(s): {key: v[key] for key in ("success_rate", "success_rate_strict",
                                                                  "rms_vel_error_success_mean")}
                                 for s, v in per.items()},
                    "paired_vs_res_all": {}, "paired_across_seeds": {}}
            if c != "res-all":
                for s in seeds:
                    for b in ([s] if s is not None else base_seeds):
                        if ("res-all", b) in found:  # res-all of the row's own run where it has one
                            base = every.get(("res-all", b, row["runs"][str(s)]), found[("res-all", b)][1])
                            pair = paired_against({"row": per[s], "base": base[k]}, "base")
                            cell["paired_vs_res_all"][f"{s if s is not None else '-'}/{b}"] = pair["row"]
            for s, t in combinations([s for s in seeds if s is not None], 2):
                pair = paired_against({"a": per[s], "b": per[t]}, "b")["a"]
                cell["paired_across_seeds"][f"{s}/{t}"] = pair
            row["cells"][k] = cell
        rows[c] = row
    result = {"runs": folders, "episodes": ref["episodes"], "seed": ref.get("seed"), "cells": cells,
              "payload_kg": {k: ref["cells"][k]["payload_kg"] for k in cells}, "rows": rows,
              "flips": {f"{c} seed {s}": n for (c, s), n in flips.items()}, "left_out": left_out,
              "ordering": _ordering(rows, cells)}
    os.makedirs(out, exist_ok=True)
    write_json(os.path.join(out, "ablation_seeds.json"), result)
    write_report(os.path.join(out, "table3.md"), _merged_md(result), verbose)
    return result


def _ordering(rows: dict, cells) -> dict:
    """Per cell, the row with the highest mean success and the row with the lowest mean RMS error."""
    out = {}
    for k in cells:
        ok = {c: r["cells"][k]["success_rate"] for c, r in rows.items()}
        err = {c: r["cells"][k]["rms_vel_error_success_mean"] for c, r in rows.items()
               if r["cells"][k]["rms_vel_error_success_mean"] is not None}
        top = max(ok.values())
        out[k] = {"highest_success": sorted(c for c, v in ok.items() if v == top),
                  "lowest_rms": min(err, key=err.get) if err else None}
    return out


def _pct(v: float) -> str:
    return f"{100 * v:.0f}"


def _p(v: float) -> str:
    return "< 0.001" if v < 0.001 else f"{v:.3f}"


def _pair_md(key: str, p: dict) -> str:
    return (f"{key}: {p['only_this']} / {p['only_first']}, p {_p(p['p_sign_test'])}; "
            f"{p['only_this_strict']} / {p['only_first_strict']}, p {_p(p['p_sign_test_strict'])}")


def _each_seed(per: list[dict], key: str) -> str:
    """" [a, b]": each seed's rate, where there are several."""
    return (" [" + ", ".join(_pct(v[key]) for v in per) + "]") if len(per) > 1 else ""


def _merged_md(r: dict) -> str:
    cells, rows = r["cells"], r["rows"]
    lines = [f"Table III over training seeds, merged from {len(r['runs'])} runs of `resloco experiment ablation` "
             f"({r['episodes']} episodes per cell, episode seed {r['seed']}). Cells: mean over the seeds of the RMS "
             "velocity error over successful episodes (success; strict success), each seed's success in brackets "
             "(seed order as in the seeds column); the paper's cells beside.", "",
             "| controller | seeds | " + " | ".join(f"M_p = {k}M ({r['payload_kg'][k]:.1f} kg)" for k in cells)
             + " | paper: " + " / ".join(f"{k}M" for k in cells) + " |", "| --- " * (3 + len(cells)) + "|"]
    for c, row in rows.items():
        seeds = ", ".join("-" if s is None else str(s) for s in row["seeds"])
        md = []
        for k in cells:
            x = row["cells"][k]
            e = x["rms_vel_error_success_mean"]
            per = list(x["per_seed"].values())
            md.append(f"{'-' if e is None else f'{e:.3f}'} ({_pct(x['success_rate'])} %"
                      f"{_each_seed(per, 'success_rate')}; strict {_pct(x['success_rate_strict'])} %"
                      f"{_each_seed(per, 'success_rate_strict')})")
        lines.append(f"| {c} | {seeds} | " + " | ".join(md) + " | "
                     + " / ".join(PAPER_TABLE_III.get(c, ("-",) * 3)) + " |")
    lines += ["", "Paired against res-all on the same episodes, within a training seed (row seed / res-all seed: "
              "episodes only the row survived / only res-all survived, two-sided sign test p; strict after the "
              "semicolon).", "", "| controller | " + " | ".join(f"{k}M" for k in cells) + " |",
              "| --- " * (1 + len(cells)) + "|"]
    for c, row in rows.items():
        if c == "res-all":
            continue
        md = ["<br>".join(_pair_md(key, p) for key, p in row["cells"][k]["paired_vs_res_all"].items()) or "-"
              for k in cells]
        lines.append(f"| {c} | " + " | ".join(md) + " |")
    across = [(c, row) for c, row in rows.items() if any(row["cells"][k]["paired_across_seeds"] for k in cells)]
    if across:
        lines += ["", "The same controller across its training seeds (seed A / seed B: episodes only A survived / "
                  "only B survived, p; strict after the semicolon).", "",
                  "| controller | " + " | ".join(f"{k}M" for k in cells) + " |", "| --- " * (1 + len(cells)) + "|"]
        for c, row in across:
            md = ["<br>".join(_pair_md(key, p) for key, p in row["cells"][k]["paired_across_seeds"].items())
                  for k in cells]
            lines.append(f"| {c} | " + " | ".join(md) + " |")
    lines += ["", "Highest mean success / lowest mean RMS error per cell: " + "; ".join(
        f"{k}M {', '.join(o['highest_success'])} / {o['lowest_rms'] or '-'}" for k, o in r["ordering"].items()) + "."]
    if r["flips"]:
        lines += ["", "Copies of the same controller and policy in several runs, the most episodes in which they "
                  "differ in one cell: " + "; ".join(f"{k}: {n}" for k, n in r["flips"].items()) + "."]
    if r["left_out"]:
        lines += ["", "Left out (not a Table III-preset run): " + "; ".join(r["left_out"]) + "."]
    lines += ["", "Runs: " + ", ".join(f"`{f}`" for f in r["runs"]) + "."]
    return "\n".join(lines) + "\n"
