"""The ``resloco`` commands: one function per sub-command, taking the parsed arguments."""

from __future__ import annotations

import json
import os
import sys
from dataclasses import replace

from resloco.cli.parser import EXPERIMENTS, _floats, _positive


def _world_from_args(a):
    from resloco.sim.terrain import TerrainConfig
    from resloco.sim.world import Push, WorldConfig

    try:
        height = float(a.terrain_height)
    except ValueError:
        raise ValueError(f"--terrain-height {a.terrain_height!r} is not a number") from None
    terrain = TerrainConfig(kind=a.terrain, height=height if a.terrain != "flat" else 0.0, seed=a.seed)
    try:
        payload = float(a.payload)
        payload_at = float(a.payload_at)
    except ValueError:
        raise ValueError(f"--payload {a.payload!r} / --payload-at {a.payload_at!r} must be numbers") from None
    if payload < 0:
        raise ValueError(f"--payload {payload} must be >= 0 kg")
    friction = _positive(a.friction, "--friction")
    pushes = tuple(Push.parse(s) for s in a.push)
    return WorldConfig(terrain=terrain, friction=friction, payload_mass=payload,
                       payload_pos=_floats(a.payload_pos, 3, "--payload-pos"), payload_at=payload_at,
                       pushes=pushes)


def cmd_run(a) -> int:
    from resloco.closed_loop import check_estimator
    from resloco.controllers import check_controller, check_rd
    from resloco.experiments.episode import EpisodeConfig, run_episodes
    from resloco.experiments.report import write_run

    check_controller(a.controller)
    check_rd(a.rd, a.rd_source)
    check_estimator(a.estimator)
    world = _world_from_args(a)
    ep = EpisodeConfig(world=world, cmd=_floats(a.cmd, 3, "--cmd"), duration=_positive(a.duration, "--duration"),
                       seed=a.seed)

    from resloco.control.controller import ControllerConfig

    c0 = ControllerConfig()
    ctrl = replace(c0, gait=replace(c0.gait, t_stance=_positive(a.t_stance, "--t-stance"),
                                    t_swing=_positive(a.t_swing, "--t-swing")),
                   foothold_map=None if a.blind_footholds else c0.foothold_map)
    res = run_episodes([ep], controller=a.controller, estimator=a.estimator, progress=sys.stderr.isatty(),
                       ctrl_cfg=ctrl,
                       rd=a.rd, rd_source=a.rd_source, policy=a.policy, rd_checkpoint=a.rd_checkpoint)[0]
    write_run(res, ep, a.out, video=a.video, argv=sys.argv[1:])
    print(json.dumps(res["summary"], indent=1))
    return 0


def cmd_demo(a) -> int:
    from resloco.experiments.demo import course, demo

    if a.course:
        course(a.out if a.out != "runs/demo" else "runs/demo_course", duration=a.duration, video=not a.no_video)
    else:
        demo(a.out, video=not a.no_video, policy=a.policy, quick=a.quick)
    return 0


def cmd_experiment(a) -> int:
    if a.name not in EXPERIMENTS:
        raise ValueError(f"experiment {a.name!r} is not known; allowed: {', '.join(EXPERIMENTS)}")
    if a.seeds < 1:
        raise ValueError(f"--seeds {a.seeds} must be >= 1")
    out = a.out or f"runs/{a.name}"
    if a.name == "nominal":
        from resloco.experiments.nominal import nominal_experiment

        nominal_experiment(out, duration=_positive(str(a.duration), "--duration"), seeds=a.seeds)
    elif a.name == "robustness":
        from resloco.experiments.robustness import RobustnessScenario, robustness_experiment
        from resloco.sim.world import MAX_PUSH_FORCE

        if not 0 <= a.payload <= 20:
            raise ValueError(f"--payload {a.payload} out of range; allowed: 0 to 20 kg")
        from resloco.experiments.evaluate import parse_variant

        names = None if a.controllers is None else [c.strip() for c in a.controllers.split(",") if c.strip()]
        for c in names or ():
            parse_variant(c)
        if not 0 <= a.variants <= 1000:
            raise ValueError(f"--variants {a.variants} out of range; allowed: 0 to 1000")
        forces = []
        for v in (x.strip() for x in a.push_sweep.split(",") if x.strip()):
            try:
                f = float(v)
            except ValueError:
                f = float("nan")
            if not 0 < f <= MAX_PUSH_FORCE:
                raise ValueError(f"--push-sweep value {v!r} is invalid; allowed: numbers in (0, {MAX_PUSH_FORCE:g}] N")
            forces.append(f)
        robustness_experiment(out, controllers=names, policy=a.policy, rd_checkpoint=a.rd_checkpoint,
                              scenario=RobustnessScenario(payload_mass=a.payload, push_force=a.push_force),
                              variants=a.variants, push_forces=tuple(forces))
    elif a.name == "rd-compare":
        from resloco.closed_loop import check_estimator
        from resloco.experiments.rd_compare import rd_compare_experiment

        check_estimator(a.estimator)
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
    elif a.name in ("ablation", "weights"):
        from resloco.experiments import ablation as ab
        from resloco.experiments.evaluate import parse_variant

        n = (4 if a.quick else 100 if a.name == "ablation" else 10) if a.episodes is None else a.episodes
        if n < 1:
            raise ValueError(f"--episodes {n} must be >= 1")
        if a.jobs < 1:
            raise ValueError(f"--jobs {a.jobs} must be >= 1")
        names = None if a.controllers is None else [c.strip() for c in a.controllers.split(",") if c.strip()]
        for c in names or ():
            parse_variant(c)
        duration = 3.0 if a.quick else _positive(str(a.duration), "--duration")
        if a.name == "ablation":
            if a.trunk_mass is not None and not 0 < a.trunk_mass <= 50:
                raise ValueError(f"--trunk-mass {a.trunk_mass} out of range; allowed: 0 < M <= 50 kg")
            ab.ablation_experiment(out, controllers=names, episodes=n, policy=a.policy, jobs=a.jobs,
                                   rd_checkpoint=a.rd_checkpoint, trunk=a.trunk_mass, duration=duration, ray=a.ray)
        else:
            extra = {}
            for spec in a.extra_policy:
                name, sep, ck = spec.partition("=")
                if not sep or not name or not ck:
                    raise ValueError(f"--extra-policy {spec!r} is malformed; expected NAME=CHECKPOINT")
                extra[name] = ck
            ab.weights_experiment(out, controllers=tuple(names or ("vanilla-mpc", "res-all")), episodes=n,
                                  policies=extra, jobs=a.jobs, duration=duration, ray=a.ray)
    else:
        from resloco.experiments.sweep import sweep_experiment

        sweep_experiment(out)
    return 0


def cmd_train(a) -> int:
    from resloco.learn.env import EnvConfig
    from resloco.learn.train import CurriculumConfig, PPOConfig, TrainConfig, train
    from resloco.sim.randomize import RandomizationRanges

    for flag, v, lo in (("--iterations", a.iterations, 1), ("--num-envs", a.num_envs, 1), ("--workers", a.workers, 1),
                        ("--save-every", a.save_every, 1), ("--dataset-env-stride", a.dataset_env_stride, 1)):
        if v < lo:
            raise ValueError(f"{flag} {v} must be >= {lo}")
    if a.workers > a.num_envs:
        raise ValueError(f"--workers {a.workers} must not exceed --num-envs {a.num_envs}")
    if a.leg_loop not in ("compiled", "numpy"):
        raise ValueError(f"--leg-loop {a.leg_loop!r} is not known; allowed: compiled, numpy")
    if a.fall_penalty is not None and not a.fall_penalty <= 0:
        raise ValueError(f"--fall-penalty {a.fall_penalty} is invalid; allowed: <= 0 (the reward of a fall tick)")
    if a.preset not in ("table1", "table3"):
        raise ValueError(f"--preset {a.preset!r} is not known; allowed: table1, table3")
    ranges = RandomizationRanges()
    if a.preset == "table3":
        from resloco.experiments.ablation import table3_train_ranges

        ranges = table3_train_ranges()
    from resloco.control.controller import ControllerConfig

    c0 = ControllerConfig()
    ctl = replace(c0, mpc=replace(c0.mpc, compiled=bool(a.compiled_mpc)))
    from resloco.residual.variants import check_variant

    check_variant(a.variant)
    if a.dataset and check_variant(a.variant).rd != "analytic":
        raise ValueError(f"--dataset records the analytic residual; --variant {a.variant} has none")
    env = EnvConfig(num_envs=a.num_envs, seed=a.seed, controller=ctl, variant=a.variant,
                    ranges=replace(ranges, randomize_mpc_weights=a.randomize_mpc_weights),
                    dataset_dir=a.dataset, dataset_max_samples=a.dataset_max_samples,
                    dataset_env_stride=a.dataset_env_stride,
                    **({} if a.fall_penalty is None else {"r_fail": a.fall_penalty}),
                    fused_leg_loop=a.leg_loop == "compiled")
    if not 0.0 <= a.curriculum_start <= 1.0:
        raise ValueError(f"--curriculum-start {a.curriculum_start} is invalid; allowed: 0 to 1")
    cur = CurriculumConfig(enabled=not a.no_curriculum, start=a.curriculum_start)
    if a.init_std is not None and not a.init_std > 0:
        raise ValueError(f"--init-std {a.init_std} must be > 0")
    if a.critic_warmup is not None and a.critic_warmup < 0:
        raise ValueError(f"--critic-warmup {a.critic_warmup} must be >= 0")
    if a.lr_schedule not in ("fixed", "adaptive"):
        raise ValueError(f"--lr-schedule {a.lr_schedule!r} is not known; allowed: fixed, adaptive")
    if a.phase_std is not None and not a.phase_std > 0:
        raise ValueError(f"--phase-std {a.phase_std} must be > 0")
    if a.reset_head and not a.resume:
        raise ValueError("--reset-head needs --resume (a fresh run's output layer starts near zero anyway)")
    if not -1.0 <= a.phase_bias <= 1.0:
        raise ValueError(f"--phase-bias {a.phase_bias} is out of range; allowed: -1 to 1")
    if not a.lr > 0:
        raise ValueError(f"--lr {a.lr} must be > 0")
    if not 0.0 < a.gamma < 1.0:
        raise ValueError(f"--gamma {a.gamma} is out of range; allowed: 0 < gamma < 1")
    if a.steps_per_env < 1:
        raise ValueError(f"--steps-per-env {a.steps_per_env} must be >= 1")
    given = {k: v for k, v in (("init_std", a.init_std), ("critic_warmup", a.critic_warmup)) if v is not None}
    ppo = PPOConfig(**given, schedule=a.lr_schedule, learning_rate=a.lr,
                    gamma=a.gamma, num_steps_per_env=a.steps_per_env,
                    phase_init_bias=0.0 if a.resume else a.phase_bias,
                    **({} if a.phase_std is None else {"phase_init_std": a.phase_std}))
    res = train(TrainConfig(env=env, iterations=a.iterations, workers=a.workers, rollout=a.rollout,
                            save_every=a.save_every,
                            seed=a.seed, curriculum=cur, ppo=ppo, val_every=a.val_every,
                            val_episodes=a.val_episodes, val_seed=a.val_seed,
                            val_disturbances=a.val_disturbances, ray=a.ray), a.out, resume=a.resume, progress=True,
                phase_std=a.phase_std if a.resume else None, phase_shift=a.phase_bias if a.resume else 0.0,
                reset_head=a.reset_head, freeze_hidden=a.freeze_hidden)
    print(json.dumps(res, indent=1))
    return 0


def cmd_soak(a) -> int:
    from resloco.experiments.soak import soak

    if not 1 <= a.episodes <= 1_000_000:
        raise ValueError(f"--episodes {a.episodes} out of range; allowed: 1 to 1000000")
    if a.jobs < 1:
        raise ValueError(f"--jobs {a.jobs} must be >= 1")
    duration = _positive(str(a.duration), "--duration")
    summary = soak(a.out, episodes=a.episodes, seed=a.seed, duration=duration, jobs=a.jobs, ray=a.ray)
    return 0 if summary["crashes"] == 0 and summary["nonfinite_torque_episodes"] == 0 else 1


def cmd_eval(a) -> int:
    from resloco.experiments.evaluate import evaluate, parse_variant

    names = tuple(n.strip() for n in a.controllers.split(",") if n.strip())
    for n in names:
        parse_variant(n)
    if a.episodes < 1:
        raise ValueError(f"--episodes {a.episodes} must be >= 1")
    if a.jobs < 1:
        raise ValueError(f"--jobs {a.jobs} must be >= 1")
    evaluate(names, out=a.out, seed=a.seed, n=a.episodes, policy=a.policy, rd_checkpoint=a.rd_checkpoint,
             jobs=a.jobs, disturbances=a.disturbances, ray=a.ray,
             **({} if a.cmd_ramp is None else {"cmd_ramp": a.cmd_ramp}))
    return 0


def cmd_fit_rd(a) -> int:
    from resloco.learn.fit_rd import FitConfig, fit_rd

    if not os.path.isdir(a.dataset):
        raise ValueError(f"--dataset {a.dataset!r} is not a folder; collect one with `resloco train --dataset DIR`")
    cfg = FitConfig(dataset=a.dataset, history=a.history, epochs=a.epochs, samples_per_epoch=a.samples_per_epoch,
                    batch_size=a.batch_size, lr=1e-3 if a.lr is None else a.lr, feedback_noise=a.feedback_noise,
                    max_samples=a.max_samples, patience=a.patience, seed=a.seed, feedback=not a.no_feedback,
                    lr_plateau=a.lr_plateau)
    m = fit_rd(cfg, a.out, resume=a.resume, progress=sys.stderr.isatty(),
               resume_lr=a.lr if a.resume else None)
    print(json.dumps({k: m[k] for k in ("train_samples", "heldout_samples", "fit_seconds", "r2_teacher_forced",
                                        "r2_closed_loop")}, indent=1))
    return 0


def cmd_export(a) -> int:
    from resloco.deploy import export_onnx, parity

    paths = export_onnx(a.out, policy=a.policy, rd=a.rd)
    print(json.dumps({"files": paths, "max_abs_diff_vs_torch": parity(paths, policy=a.policy, rd=a.rd)}, indent=1))
    return 0


def cmd_bench(a) -> int:
    from resloco.benchmarks import bench_control, bench_eval, bench_train

    if a.worlds < 1:
        raise ValueError(f"--worlds {a.worlds} must be >= 1")
    if a.what == "control":
        out = bench_control(num_worlds=a.worlds, seconds=a.seconds)
    elif a.what == "train":
        out = bench_train(num_envs=a.worlds, workers=a.workers, repeats=a.repeats)
    elif a.what == "eval":
        out = bench_eval()
    else:
        raise ValueError(f"bench {a.what!r} is not known; allowed: control, train, eval")
    text = json.dumps(out, indent=1)
    print(text)
    if a.json:
        os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
        with open(a.json, "w") as f:
            f.write(text + "\n")
    return 0
