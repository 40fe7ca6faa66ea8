"""Command line: ``resloco run | demo | bench``. Bad input exits with a one-line error (status 2)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import replace

import numpy as np


def _floats(text: str, n: int, flag: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != n or not all(np.isfinite(vals)):
        raise ValueError(f"{flag} {text!r} is malformed; expected {n} comma-separated numbers")
    return vals


def _positive(text: str, flag: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{flag} {text!r} is not a number") from None
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{flag} {v} must be a finite number > 0")
    return v


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="resloco", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="simulate one episode and write summary.json, traces, plots")
    r.add_argument("--controller", default="vanilla-mpc",
                   help="vanilla-mpc | res-dyn | res-all | res-const | resdyn-window")
    r.add_argument("--policy", default=None, help="res-all: π_RF checkpoint (default: the shipped one)")
    r.add_argument("--rd", default="analytic", help="residual dynamics: analytic | learned (π_RD)")
    r.add_argument("--rd-checkpoint", default=None, help="--rd learned: π_RD checkpoint (default: the shipped one)")
    r.add_argument("--rd-source", default="commanded", help="forces in the analytic residual: commanded | measured")
    r.add_argument("--terrain", default="flat", help="flat | rough | stepped | stairs")
    r.add_argument("--terrain-height", default="0.05", help="h_env: max height difference (m)")
    r.add_argument("--friction", default="0.8")
    r.add_argument("--payload", default="0", help="payload mass (kg)")
    r.add_argument("--payload-pos", default="0,0,0.05", help="x,y,z in the trunk frame (m)")
    r.add_argument("--payload-at", default="0", help="attach time (s)")
    r.add_argument("--push", action="append", default=[], help="time,fx,fy,fz,duration (repeatable)")
    r.add_argument("--cmd", default="0.5,0,0", help="v_x,v_y,omega_z")
    r.add_argument("--duration", default="10")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--estimator", default="ground-truth", help="ground-truth | kf")
    r.add_argument("--t-stance", default="0.3", help="trot stance time (s); the paper's gait is 0.3 / 0.3")
    r.add_argument("--t-swing", default="0.3", help="trot swing time (s)")
    r.add_argument("--blind-footholds", action="store_true",
                   help="footholds at each leg's previous touchdown height, not chosen on the terrain's height map")
    r.add_argument("--out", default="runs/run")
    r.add_argument("--video", action="store_true")

    d = sub.add_parser("demo", help="vanilla-mpc vs res-dyn vs res-all on the payload + push scenario")
    d.add_argument("--out", default="runs/demo")
    d.add_argument("--policy", default=None, help="π_RF checkpoint for res-all (default: the shipped one)")
    d.add_argument("--course", action="store_true", help="instead: the nominal controller on flat, rough, stepped")
    d.add_argument("--duration", type=float, default=6.0, help="--course: seconds per terrain")
    d.add_argument("--no-video", action="store_true")
    d.add_argument("--quick", action="store_true", help="the scenario only up to just after the first push")

    x = sub.add_parser("experiment",
                       help="named, seeded experiments: nominal | robustness | sweep | rd-compare | factors | "
                            "ablation | weights")
    x.add_argument("name", help="nominal | robustness | sweep | rd-compare | factors | ablation (Table III) | "
                                "weights (Fig. 5)")
    x.add_argument("--controllers", default=None,
                   help="factors (default vanilla-mpc,res-dyn) and robustness (default vanilla-mpc,res-dyn,res-all): "
                        "comma-separated controller[:rd[:estimator]], e.g. res-all:learned:kf")
    x.add_argument("--episodes", type=int, default=None,
                   help="episodes per cell: factors (default 50), ablation (100), weights (10)")
    x.add_argument("--quick", action="store_true",
                   help="ablation, weights: 4 episodes of 3 s per cell (a check that the protocol runs)")
    x.add_argument("--jobs", type=int, default=2, help="ablation, weights: processes")
    x.add_argument("--ray", default=None,
                   help="run on Ray: local (start one here) | auto (join this machine's cluster) | HOST:PORT")
    x.add_argument("--trunk-mass", type=float, default=None,
                   help="ablation: M of the payload cells M_p = k·M (kg; default the model's trunk, 5.2)")
    x.add_argument("--extra-policy", action="append", default=[],
                   help="weights: NAME=CKPT, one more panel running that π_RF checkpoint as res-all (repeatable)")
    x.add_argument("--rd-checkpoint", default=None,
                   help="rd-compare, robustness: π_RD checkpoint (default: the shipped one)")
    x.add_argument("--estimator", default="kf", help="rd-compare: state fed to π_RD: kf | ground-truth")
    x.add_argument("--against", default="learned",
                   help="rd-compare: the estimate beside the analytic residual: learned (π_RD) | window "
                        "(resdyn-window)")
    x.add_argument("--payload", type=float, default=6.0, help="robustness: payload mass (kg)")
    x.add_argument("--push-force", type=float, default=60.0, help="robustness: push force (N)")
    x.add_argument("--push-sweep", default="40,60,80,100,120",
                   help="robustness: push magnitudes (N, comma-separated) of the push-magnitude sweep, each run on "
                        "the --variants; empty: no sweep")
    x.add_argument("--variants", type=int, default=5,
                   help="robustness: seeded variants of the push sequence (shuffled order, magnitude x U[0.8, 1.2])")
    x.add_argument("--out", default=None)
    x.add_argument("--policy", default=None, help="robustness: π_RF checkpoint for res-all (default: the shipped one)")
    x.add_argument("--seeds", type=int, default=20)
    x.add_argument("--duration", type=float, default=10.0)

    k = sub.add_parser("soak", help="randomised episodes over every controller, estimator and terrain: crashes, "
                                    "NaNs, QP failures")
    k.add_argument("--episodes", type=int, default=1000)
    k.add_argument("--duration", type=float, default=3.0, help="seconds per episode")
    k.add_argument("--seed", type=int, default=5000)
    k.add_argument("--jobs", type=int, default=2)
    k.add_argument("--ray", default=None,
                   help="run on Ray: local (start one here) | auto (join this machine's cluster) | HOST:PORT")
    k.add_argument("--out", default="runs/soak")

    b = sub.add_parser("bench", help="speed figures, each beside a baseline measured in the same run")
    b.add_argument("what", nargs="?", default="control", help="control | train")
    b.add_argument("--json", default=None)
    b.add_argument("--worlds", type=int, default=100)
    b.add_argument("--seconds", type=float, default=1.0)
    b.add_argument("--workers", type=int, default=2)

    e = sub.add_parser("eval", help="held-out Table I evaluation set, per controller")
    e.add_argument("--controllers", default="vanilla-mpc,res-dyn,res-const,res-all",
                   help="comma-separated controller[:rd[:estimator]], e.g. res-all,res-all:learned:kf")
    e.add_argument("--rd-checkpoint", default=None, help="π_RD checkpoint for :learned variants")
    e.add_argument("--episodes", type=int, default=200)
    e.add_argument("--seed", type=int, default=1000)
    e.add_argument("--policy", default=None)
    e.add_argument("--out", default="runs/eval")
    e.add_argument("--jobs", type=int, default=1, help="processes (the results do not depend on it)")
    e.add_argument("--ray", default=None,
                   help="run on Ray: local (start one here) | auto (join this machine's cluster) | HOST:PORT")
    e.add_argument("--cmd-ramp", type=float, default=None,
                   help="seconds over which each command ramps in (default: the training env's, 1 s)")
    e.add_argument("--disturbances", default="none",
                   help="none (Table I only) | train (also the training env's pushes and payload positions)")

    t = sub.add_parser("train", help="train the residual footstep policy with PPO (rsl-rl-lib)")
    t.add_argument("--out", default="runs/train")
    t.add_argument("--iterations", type=int, default=500)
    t.add_argument("--num-envs", type=int, default=100)
    t.add_argument("--workers", type=int, default=2)
    t.add_argument("--ray", default=None,
                   help="run the workers as Ray actors: local | auto | HOST:PORT (default: local processes)")
    t.add_argument("--rollout", default="async",
                   help="async (each worker runs the policy on its envs for the whole rollout; default) | sync "
                        "(the main process runs the policy, every env step waits for all workers)")
    t.add_argument("--compiled-mpc", action="store_true",
                   help="solve the worlds' MPC QPs in one compiled call (MPCConfig.compiled; same forces to rounding)")
    t.add_argument("--leg-loop", default="compiled",
                   help="compiled (the nine leg ticks between two MPC ticks run world by world in one numba call; "
                        "default) | numpy (the batched numpy loop, which the shipped checkpoint was trained on)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--save-every", type=int, default=5)
    t.add_argument("--randomize-mpc-weights", action=argparse.BooleanOptionalAction, default=True,
                   help="draw the MPC's cost weights per episode (w_p, w_phi in [10, 30], w_v, w_omega in "
                        "[0.1, 0.3]) and apply them to that episode's MPC (default: on, the paper's model)")
    t.add_argument("--resume", action="store_true")
    t.add_argument("--preset", default="table1",
                   help="randomisation ranges: table1 (the paper's Table I; default) | table3 (Table I with the "
                        "ablation's payload M_p in [0.9, 1.8]M and h_env in [0, 0.2] m)")
    t.add_argument("--init-std", type=float, default=None,
                   help="initial noise of the twelve foothold actions (default: PPOConfig's, 0.15)")
    t.add_argument("--phase-std", type=float, default=None,
                   help="noise of the four phase actions (fresh run: default PPOConfig's, 0.5; --resume: reset "
                        "it to this)")
    t.add_argument("--phase-bias", type=float, default=0.0,
                   help="mean of the four phase actions (fresh run: their initial value; --resume: added to the "
                        "loaded policy's, then --critic-warmup critic-only iterations)")
    t.add_argument("--reset-head", action="store_true",
                   help="with --resume: re-initialise the actor's output layer (near-zero residual) before "
                        "--phase-bias, then --critic-warmup critic-only iterations")
    t.add_argument("--critic-warmup", type=int, default=None,
                   help="first iterations that train the critic only (default: PPOConfig's, 20)")
    t.add_argument("--gamma", type=float, default=0.996,
                   help="PPO discount (Table IV: 0.996); on --resume with another value, the first "
                        "--critic-warmup iterations train the critic alone")
    t.add_argument("--steps-per-env", type=int, default=200,
                   help="policy steps per env in each PPO update (Table IV: 200)")
    t.add_argument("--lr", type=float, default=5e-4,
                   help="PPO learning rate (Table IV: 5e-4); on --resume it replaces the checkpoint's")
    t.add_argument("--lr-schedule", default="adaptive",
                   help="adaptive (rsl_rl's KL-driven, from --lr; default) | fixed (--lr throughout)")
    t.add_argument("--no-curriculum", action="store_true", help="train on the full Table I ranges from the start")
    t.add_argument("--curriculum-start", type=float, default=0.2, help="first curriculum level, in [0, 1]")
    t.add_argument("--dataset", default=None, help="collect the residual-dynamics dataset into this folder")
    t.add_argument("--dataset-max-samples", type=int, default=None, help="per worker")
    t.add_argument("--dataset-env-stride", type=int, default=1, help="record every k-th env only")
    t.add_argument("--freeze-hidden", action="store_true",
                   help="PPO updates only the actor's output layer and noise (hidden layers kept)")
    t.add_argument("--fall-penalty", type=float, default=None,
                   help="reward of the tick that ends in a fall (r_fail; default EnvConfig's, -2; a second of "
                        "perfect walking earns 2)")
    t.add_argument("--val-every", type=int, default=50,
                   help="every N iterations, evaluate the policy as res-all on a validation set and keep the "
                        "best in best.pt (0: never; default 50)")
    t.add_argument("--val-episodes", type=int, default=100)
    t.add_argument("--val-seed", type=int, default=2000, help="the validation set's seed (the eval's is 1000)")
    t.add_argument("--val-disturbances", default="none",
                   help="none | train: the validation set with the training env's pushes and payload positions")

    f = sub.add_parser("fit-rd", help="train π_RD (learned residual dynamics) on the collected dataset")
    f.add_argument("--dataset", default="runs/rd_dataset")
    f.add_argument("--out", default="runs/fit_rd")
    f.add_argument("--history", type=int, default=4)
    f.add_argument("--epochs", type=int, default=40)
    f.add_argument("--samples-per-epoch", type=int, default=1_000_000)
    f.add_argument("--batch-size", type=int, default=4096)
    f.add_argument("--lr", type=float, default=None,
                   help="Adam learning rate (default 1e-3); with --resume it replaces the saved rate")
    f.add_argument("--lr-plateau", type=int, default=2,
                   help="halve the rate after every N epochs without a better held-out loss; 0: fixed")
    f.add_argument("--feedback-noise", type=float, default=0.1)
    f.add_argument("--max-samples", type=int, default=None)
    f.add_argument("--no-feedback", action="store_true",
                   help="zero the f̂_{k-1} input (measurements only; closed loop = teacher-forced)")
    f.add_argument("--patience", type=int, default=5)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--resume", action="store_true")

    o = sub.add_parser("export", help="export π_RF and / or π_RD to ONNX and check parity with PyTorch")
    o.add_argument("--policy", default=None, help="π_RF checkpoint (resloco train)")
    o.add_argument("--rd", default=None, help="π_RD checkpoint (resloco fit-rd)")
    o.add_argument("--out", default="runs/export")
    return p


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
    from resloco.controllers import check_controller, check_rd
    from resloco.experiments.episode import EpisodeConfig, check_estimator, run_episodes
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


EXPERIMENTS = ("nominal", "robustness", "sweep", "rd-compare", "factors", "ablation", "weights")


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
        from resloco.experiments.episode import check_estimator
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
    ctl = replace(c0, mpc=replace(c0.mpc, compiled=True)) if a.compiled_mpc else c0
    env = EnvConfig(num_envs=a.num_envs, seed=a.seed, controller=ctl,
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
    from resloco.benchmarks import bench_control, bench_train

    if a.worlds < 1:
        raise ValueError(f"--worlds {a.worlds} must be >= 1")
    if a.what == "control":
        out = bench_control(num_worlds=a.worlds, seconds=a.seconds)
    elif a.what == "train":
        out = bench_train(num_envs=a.worlds, workers=a.workers)
    else:
        raise ValueError(f"bench {a.what!r} is not known; allowed: control, train")
    text = json.dumps(out, indent=1)
    print(text)
    if a.json:
        os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
        with open(a.json, "w") as f:
            f.write(text + "\n")
    return 0


def _check_args(a) -> None:
    """Checks every command shares: no NaN or infinite number in any flag, and an output folder that can be
    written (made here, before any simulation starts)."""
    for name, v in vars(a).items():
        if isinstance(v, float) and not np.isfinite(v):
            raise ValueError(f"--{name.replace('_', '-')} {v} is not a finite number")
    out = getattr(a, "out", None)
    if isinstance(out, str) and out:
        os.makedirs(out, exist_ok=True)
        probe = os.path.join(out, ".resloco-write-test")
        with open(probe, "w"):
            pass
        os.remove(probe)


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    try:
        _check_args(a)
        return {"run": cmd_run, "demo": cmd_demo, "bench": cmd_bench, "experiment": cmd_experiment,
                "train": cmd_train, "eval": cmd_eval, "fit-rd": cmd_fit_rd, "export": cmd_export,
                "soak": cmd_soak}[a.command](a)
    except ValueError as e:
        print(f"resloco {a.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # an output that cannot be written, an input that cannot be read
        where = f": {e.filename}" if e.filename else ""
        print(f"resloco {a.command}: error: {e.strerror or e}{where}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
