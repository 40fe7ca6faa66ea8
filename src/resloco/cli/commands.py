"""The ``resloco`` commands: one function per command, taking its parsed arguments
(:mod:`resloco.cli.args`). The checks here are the ones no config dataclass can make itself."""

from __future__ import annotations

import json
import os
import sys
from dataclasses import replace


def _positive(v: float, flag: str) -> float:
    if not v > 0:
        raise ValueError(f"{flag} {v} is invalid; allowed: > 0")
    return v


def _names(text: str | None) -> list[str] | None:
    """A comma-separated list of controller[:rd[:estimator]] names, each checked (None: the default)."""
    from resloco.experiments.evaluate import parse_variant

    if text is None:
        return None
    names = [c.strip() for c in text.split(",") if c.strip()]
    for c in names:
        parse_variant(c)
    return names


def _world_from_args(a):
    from resloco.sim.terrain import TerrainConfig
    from resloco.sim.world import Push, WorldConfig

    terrain = TerrainConfig(kind=a.terrain, height=a.terrain_height if a.terrain != "flat" else 0.0, seed=a.seed)
    if a.payload < 0:
        raise ValueError(f"--payload {a.payload} is invalid; allowed: >= 0 kg")
    pushes = tuple(Push(p[0], tuple(p[1:4]), p[4]) for p in a.push)
    return WorldConfig(terrain=terrain, friction=a.friction, payload_mass=a.payload, payload_pos=a.payload_pos,
                       payload_at=a.payload_at, pushes=pushes)


def cmd_run(a) -> int:
    from resloco.closed_loop import check_estimator
    from resloco.controllers import check_controller, check_rd
    from resloco.experiments.episode import EpisodeConfig, run_episodes
    from resloco.experiments.report import write_run

    check_controller(a.controller)
    check_rd(a.rd, a.rd_source)
    check_estimator(a.estimator)
    world = _world_from_args(a)
    ep = EpisodeConfig(world=world, cmd=a.cmd, duration=_positive(a.duration, "--duration"), seed=a.seed)
    ctrl = replace(a.ctl, foothold_map=None) if a.blind_footholds else a.ctl
    res = run_episodes([ep], controller=a.controller, estimator=a.estimator, progress=sys.stderr.isatty(),
                       ctrl_cfg=ctrl,
                       rd=a.rd, rd_source=a.rd_source, policy=a.policy, rd_checkpoint=a.rd_checkpoint)[0]
    write_run(res, ep, a.out, video=a.video, argv=getattr(a, "argv", sys.argv[1:]))
    print(json.dumps(res["summary"], indent=1))
    return 0


def cmd_demo(a) -> int:
    from resloco.experiments.demo import course, demo

    if a.course:
        course(a.out if a.out != "runs/demo" else "runs/demo_course", duration=a.duration, video=a.video)
    else:
        demo(a.out, video=a.video, policy=a.policy, quick=a.quick)
    return 0


def cmd_experiment(a) -> int:
    if a.seeds < 1:
        raise ValueError(f"--seeds {a.seeds} must be >= 1")
    out = a.out or f"runs/{a.name}"
    if a.name == "nominal":
        from resloco.experiments.nominal import nominal_experiment

        nominal_experiment(out, duration=_positive(a.duration, "--duration"), seeds=a.seeds)
    elif a.name == "robustness":
        from resloco.experiments.robustness import RobustnessScenario, robustness_experiment
        from resloco.sim.world import MAX_PUSH_FORCE

        if not 0 <= a.payload <= 20:
            raise ValueError(f"--payload {a.payload} out of range; allowed: 0 to 20 kg")
        names = _names(a.controllers)
        if not 0 <= a.variants <= 1000:
            raise ValueError(f"--variants {a.variants} out of range; allowed: 0 to 1000")
        if not 0 <= a.heldout_variants <= 1000:
            raise ValueError(f"--heldout-variants {a.heldout_variants} out of range; allowed: 0 to 1000")
        for f in a.push_sweep:
            if not 0 < f <= MAX_PUSH_FORCE:
                raise ValueError(f"--push-sweep value {f:g} is invalid; allowed: numbers in (0, {MAX_PUSH_FORCE:g}] N")
        forces = list(a.push_sweep)
        robustness_experiment(out, controllers=names, policy=a.policy, rd_checkpoint=a.rd_checkpoint,
                              scenario=RobustnessScenario(payload_mass=a.payload, push_force=a.push_force),
                              variants=a.variants, push_forces=tuple(forces), heldout=a.heldout_variants)
    elif a.name == "rd-compare":
        from resloco.experiments.rd_compare import rd_compare_experiment

        rd_compare_experiment(out, rd_checkpoint=a.rd_checkpoint, estimator=a.estimator, against=a.against)
    elif a.name == "factors":
        from resloco.controllers import check_controller
        from resloco.experiments.factors import factors_experiment

        names = [c for c in (a.controllers or "vanilla-mpc,res-dyn").split(",") if c]
        for c in names:
            check_controller(c)
        n = 50 if a.episodes is None else a.episodes
        if n < 1:
            raise ValueError(f"--episodes {n} must be >= 1")
        factors_experiment(out, controllers=tuple(names), n=n, policy=a.policy)
    elif a.name == "ablation" and a.merge is not None:
        from resloco.experiments.ablation_seeds import merge_ablation

        merge_ablation([f for f in a.merge.split(",") if f], a.out or "runs/ablation_seeds")
    elif a.name in ("ablation", "weights"):
        from resloco.experiments import ablation as ab

        n = (4 if a.quick else 100 if a.name == "ablation" else 10) if a.episodes is None else a.episodes
        if n < 1:
            raise ValueError(f"--episodes {n} must be >= 1")
        if a.jobs < 1:
            raise ValueError(f"--jobs {a.jobs} must be >= 1")
        names = _names(a.controllers)
        duration = 3.0 if a.quick else _positive(a.duration, "--duration")
        if a.name == "ablation":
            if a.trunk_mass is not None and not 0 < a.trunk_mass <= 50:
                raise ValueError(f"--trunk-mass {a.trunk_mass} out of range; allowed: 0 < M <= 50 kg")
            if a.run_seed < 0:
                raise ValueError(f"--run-seed {a.run_seed} must be >= 0")
            ab.ablation_experiment(out, controllers=names, episodes=n, policy=a.policy, jobs=a.jobs,
                                   rd_checkpoint=a.rd_checkpoint, trunk=a.trunk_mass, duration=duration, ray=a.ray,
                                   runs=a.runs or None, run_seed=a.run_seed)
        else:
            extra = {}
            for spec in a.extra_policy:
                name, sep, ck = spec.partition("=")
                if not sep or not name or not ck:
                    raise ValueError(f"--extra-policy {spec!r} is malformed; expected NAME=CHECKPOINT")
                extra[name] = ck
            ab.weights_experiment(out, controllers=tuple(names or ("vanilla-mpc", "res-all")), episodes=n,
                                  policies=extra, jobs=a.jobs, duration=duration, ray=a.ray)
    elif a.name == "ood":
        from resloco.experiments.ood import ood_experiment

        n = (4 if a.quick else 20) if a.episodes is None else a.episodes
        if n < 1 or a.jobs < 1:
            raise ValueError(f"--episodes {n} and --jobs {a.jobs} must be >= 1")
        ood_experiment(out, controllers=_names(a.controllers), episodes=n,
                       policy=a.policy, jobs=a.jobs, duration=3.0 if a.quick else _positive(a.duration, "--duration"),
                       ray=a.ray)
    elif a.name == "learning":
        from resloco.experiments.learning import learning_experiment
        from resloco.residual.variants import check_variant

        names = _names(a.controllers)
        for n in names or ():
            check_variant(n)
        learning_experiment(out, root=a.runs, variants=names, quick=a.quick)
    else:
        from resloco.experiments.sweep import sweep_experiment

        sweep_experiment(out)
    return 0


def cmd_train(a) -> int:
    from resloco.learn.train import train

    if a.reset_head and not a.resume:
        raise ValueError("--reset-head needs --resume (a fresh run's output layer starts near zero anyway)")
    if a.phase_std is not None and not a.phase_std > 0:
        raise ValueError(f"--phase-std {a.phase_std} is invalid; allowed: > 0")
    if not -1.0 <= a.phase_bias <= 1.0:
        raise ValueError(f"--phase-bias {a.phase_bias} is out of range; allowed: -1 to 1")
    cfg = a.config
    if not a.resume and a.phase_bias:
        cfg = replace(cfg, ppo=replace(cfg.ppo, phase_init_bias=a.phase_bias))
    res = train(cfg, a.out, resume=a.resume, progress=True, phase_std=a.phase_std if a.resume else None,
                phase_shift=a.phase_bias if a.resume else 0.0, reset_head=a.reset_head, freeze_hidden=a.freeze_hidden,
                init_from=a.init_from)
    print(json.dumps(res, indent=1))
    return 0


def cmd_soak(a) -> int:
    from resloco.experiments.soak import soak

    if not 1 <= a.episodes <= 1_000_000:
        raise ValueError(f"--episodes {a.episodes} out of range; allowed: 1 to 1000000")
    if a.jobs < 1:
        raise ValueError(f"--jobs {a.jobs} must be >= 1")
    duration = _positive(a.duration, "--duration")
    summary = soak(a.out, episodes=a.episodes, seed=a.seed, duration=duration, jobs=a.jobs, ray=a.ray)
    return 0 if summary["crashes"] == 0 and summary["nonfinite_torque_episodes"] == 0 else 1


def cmd_eval(a) -> int:
    from resloco.experiments.evaluate import evaluate

    names = tuple(_names(a.controllers))
    if a.episodes < 1:
        raise ValueError(f"--episodes {a.episodes} must be >= 1")
    if a.jobs < 1:
        raise ValueError(f"--jobs {a.jobs} must be >= 1")
    evaluate(names, out=a.out, seed=a.seed, n=a.episodes, policy=a.policy, rd_checkpoint=a.rd_checkpoint,
             jobs=a.jobs, disturbances=a.disturbances, ray=a.ray,
             **({} if a.cmd_ramp is None else {"cmd_ramp": a.cmd_ramp}))
    return 0


def cmd_fit_rd(a) -> int:
    from resloco.learn.fit_rd import fit_rd

    cfg = a.config
    if not os.path.isdir(cfg.dataset):
        raise ValueError(f"--dataset {cfg.dataset!r} is not a folder; collect one with "
                         "`resloco train --env.dataset-dir DIR`")
    resume_lr = None
    if a.resume:  # a --lr given on the command line replaces the saved (possibly halved) rate
        import json as _json

        with open(os.path.join(a.out, "config.json")) as f:
            saved_lr = _json.load(f)["fit"]["lr"]
        resume_lr = cfg.lr if cfg.lr != saved_lr else None
    m = fit_rd(cfg, a.out, resume=a.resume, progress=sys.stderr.isatty(), resume_lr=resume_lr)
    print(json.dumps({k: m[k] for k in ("train_samples", "heldout_samples", "fit_seconds", "r2_teacher_forced",
                                        "r2_closed_loop")}, indent=1))
    return 0


def cmd_export(a) -> int:
    from resloco.deploy import export_onnx, parity

    paths = export_onnx(a.out, policy=a.policy, rd=a.rd)
    print(json.dumps({"files": paths, "max_abs_diff_vs_torch": parity(paths, policy=a.policy, rd=a.rd)}, indent=1))
    return 0


def cmd_bench(a) -> int:
    from resloco.benchmarks import bench_control
    from resloco.throughput import bench_eval, bench_train

    if a.worlds < 1:
        raise ValueError(f"--worlds {a.worlds} must be >= 1")
    if a.what == "control":
        out = bench_control(num_worlds=a.worlds, seconds=a.seconds)
    elif a.what == "train":
        out = bench_train(num_envs=a.worlds, workers=a.workers, repeats=a.repeats, variant=a.variant)
    else:
        out = bench_eval()
    text = json.dumps(out, indent=1)
    print(text)
    if a.json:
        os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
        with open(a.json, "w") as f:
            f.write(text + "\n")
    return 0


COMMANDS = {"run": cmd_run, "demo": cmd_demo, "bench": cmd_bench, "experiment": cmd_experiment, "train": cmd_train,
            "eval": cmd_eval, "fit-rd": cmd_fit_rd, "export": cmd_export, "soak": cmd_soak}
"""Command name -> the function that runs it."""
