"""Training environment for the residual footstep module π_RF: rsl_rl's ``VecEnv`` over batched worlds.

One env step is one 100 Hz control tick: the policy's residual is set, then the nominal controller
(MPC solve + 10 leg-control / physics steps at 1 kHz) runs with the analytic residual dynamics.

Action (16), in [−1, 1] after clipping, scaled to
    δp_res (4 × 3, yaw-aligned frame) = a[0:12] · ``dp_scale`` (default ±(0.10, 0.10, 0.03) m),
    δΦ_res (4)                         = a[12:16] · ``dphi_scale`` (default ±0.02 per tick; the nominal
    0.3 s segment advances 0.033 per tick, so the phase runs at 0.4x to 1.6x the nominal rate).
The controller decides when they take effect (``ControllerConfig.hold_foothold_residual``,
``phase_residual``, ``hold_phase_residual``): by default a leg's foothold residual is the one set just
before it lifts off, and the mean phase residual is taken at each contact switch for the whole segment.
The z components are unused while the controller sets footholds on the height map (the default).

Observation, actor (113), as the paper lists it: command (3), roll/pitch (yaw zeroed) (3), body rate (3), joint
positions and velocities at k, k−1, k−2 (72), heuristic footholds in the yaw-aligned frame relative to
the trunk (12), phases (4), planned contact flags (4), joint torques (12). The critic gets these and
``NUM_PRIVILEGED`` more (:meth:`ResidualFootstepEnv._privileged`): what a simulator knows and a robot
does not. Both are normalised empirically.

Reward per tick (:meth:`ResidualFootstepEnv._reward`, weights in ``EnvConfig``), scaled by the tick
period 0.01 s so that a second of perfect walking earns w_lin + w_ang + r_alive:
    dt · [ w_lin·exp(−‖v_xy − v*_xy‖²/σ_v) + w_ang·exp(−(ω_z − ω*_z)²/σ_ω) + r_alive
           + c_state·‖W(x* − x)‖ + c_torque·‖τ‖ + c_foothold·‖δp_res‖ ],   and r_fail (once) on a failure;
v in the yaw-aligned frame, W the MPC's state weights normalised to unit mean (x and y position and
yaw excluded: their error shows in the velocity), x* the MPC's reference at the first step.
Failure: the fall test of the evaluation (trunk / hip / thigh contact, |roll| or |pitch| > 1 rad, trunk
below half the nominal height), and leaving a heightfield terrain, both by
:meth:`resloco.closed_loop.ClosedLoop.status`, the rules of the evaluation. Time-outs (episode length, or
leaving the terrain) are reported in ``extras["time_outs"]`` so PPO bootstraps them.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import torch
from tensordict import TensorDict

from resloco.closed_loop import ClosedLoop
from resloco.control.end_to_end import NUM_E2E_OBS, EndToEndController, EndToEndObservation
from resloco.control.state import RobotState
from resloco.controllers import make_controller
from resloco.learn.config import EnvConfig
from resloco.planning.footstep import yaw_rotation
from resloco.residual.learned import build_frame
from resloco.sim.batch import BatchSim
from resloco.sim.randomize import (
    PAYLOAD_SEED_OFFSET,
    PUSH_SEED_OFFSET,
    STAND_SEED_OFFSET,
    draw_payload_pos,
    draw_pushes,
    episode_rng,
    sample_episode,
)
from resloco.sim.world import World, WorldConfig

try:
    from rsl_rl.env import VecEnv
except ImportError:  # pragma: no cover - the package is a declared dependency
    VecEnv = object  # type: ignore

from resloco.learn.dataset import DatasetWriter
from resloco.residual.footstep import (  # noqa: F401 - NUM_ACTIONS re-exported: res-all's action size
    NUM_ACTIONS,
    NUM_OBS,
    ObservationBuilder,
)
from resloco.residual.variants import ActionResidual, apply_action, check_variant

NUM_PRIVILEGED = 52
"""Size of the critic's privileged observation (:meth:`ResidualFootstepEnv._privileged`)."""
NUM_PRIVILEGED_E2E = 20
"""The same for baseline-RL (:meth:`ResidualFootstepEnv._privileged_e2e`)."""


def observation_sizes(variant: str) -> tuple[int, int]:
    """(actor, privileged) observation sizes of a learned variant: the critic sees both."""
    if check_variant(variant).end_to_end:
        return NUM_E2E_OBS, NUM_PRIVILEGED_E2E
    return NUM_OBS, NUM_PRIVILEGED


def obs_dict(obs, num_policy: int = NUM_OBS) -> TensorDict:
    """rsl_rl's observation groups for an (n, num_policy + privileged) array: the actor's ``policy``
    is its first ``num_policy`` columns, the ``critic`` sees all."""
    o = torch.as_tensor(obs)
    return TensorDict({"policy": o[:, :num_policy], "critic": o}, batch_size=[o.shape[0]])


class ResidualFootstepEnv(VecEnv):
    def __init__(self, cfg: EnvConfig = EnvConfig(), device: str = "cpu"):
        self.cfg = cfg
        self.num_envs = N = cfg.num_envs
        v = check_variant(cfg.variant)
        self.space = v.actions
        self.num_actions = v.actions.size
        self.max_episode_length = cfg.episode_steps()
        self.period = cfg.policy_period()
        """Seconds per step (the controller's period; baseline-RL's policy period)."""
        self.device = device
        self.episode_length_buf = torch.zeros(N, dtype=torch.long)
        self._episode_count = np.zeros(N, dtype=np.int64)
        self.set_level(cfg.level)
        self._params = [self._sample(i) for i in range(N)]
        self._payload_pos = [self._draw_payload_pos(i) for i in range(N)]
        self.sim = BatchSim([self._world_config(p, i) for i, p in enumerate(self._params)],
                            imu_every_step=cfg.dataset_dir is not None)
        self.e2e = v.end_to_end
        self.num_policy_obs, num_priv = observation_sizes(cfg.variant)
        if self.e2e:
            self.ctl = EndToEndController(N, cfg.controller, cfg.e2e)
        else:
            self.ctl = make_controller("res-dyn" if v.rd == "analytic" else "vanilla-mpc", N, cfg.controller)
        if v.rd == "action":
            self.ctl.rd = ActionResidual(N)
        self.ctl.joint_residual = v.actions.joints
        self.ctl.terrains = [w.cfg.terrain for w in self.sim.worlds]
        self.cmd = np.zeros((N, 3))
        self.cmd_now = np.zeros((N, 3))
        self.obs_builder = EndToEndObservation(N) if self.e2e else ObservationBuilder(N)
        self.tau = np.zeros((N, 12))
        self.obs = np.zeros((N, self.num_policy_obs + num_priv), dtype=np.float32)
        self._contact = np.ones((N, 4), dtype=bool)
        self._air_time = np.zeros((N, 4))
        self._action_prev = np.zeros((N, self.num_actions))
        self._action_rate = np.zeros(N)
        self.tracking = np.zeros(N)
        """The tracking kernels' reward of the last step per env (per second: w_lin·exp(…) + w_ang·exp(…),
        0 on a failure), the learning curve's ``tracking_reward``."""
        self._touchdown = np.zeros((N, 4), dtype=bool)
        self._air_at_touchdown = np.zeros((N, 4))
        w = cfg.controller.mpc.state_weights()
        self._w = w / w.mean()
        self.dataset = None
        if cfg.dataset_dir is not None:
            self.dataset = DatasetWriter(cfg.dataset_dir, cfg.writer_id, cfg.dataset_chunk, cfg.dataset_max_samples)
        self._f_prev = np.zeros((N, 12))
        self.loop = ClosedLoop(self.sim, self.ctl, "ground-truth",
                               "compiled" if cfg.fused_leg_loop else "numpy",
                               accelerometer=self.dataset is not None)
        if cfg.fused_leg_loop and self.loop.fused is None:
            import warnings

            warnings.warn(f"compiled leg loop not used ({self.loop.why_numpy}); the numpy loop runs instead",
                          stacklevel=2)
        self.timing = {"steps": 0, "step_s": 0.0, "physics_s": 0.0, "controller_s": 0.0, "reset_s": 0.0,
                       "policy_s": 0.0}
        """Accumulated wall time of :meth:`step` and its parts (the MPC's own share is in
        ``ctl.mpc.stats``; ``policy_s`` is the policy's time in async rollouts, outside :meth:`step`); read by
        ``resloco bench train``."""
        self.reset_envs(np.ones(N, dtype=bool))

    # -------------------------------------------------------------- randomisation
    def _sample(self, i: int):
        """Episode parameters of env i's current episode: deterministic in (seed, env, episode count)."""
        rng = episode_rng(self.cfg.seed, int(i * 1_000_003 + self._episode_count[i]))
        return sample_episode(rng, self._ranges)

    def _pushes(self, i: int) -> tuple:
        """Random pushes of env i's current episode (their own generator, so Table I draws are unchanged)."""
        c = self.cfg
        if c.max_pushes <= 0 or c.push_force <= 0 or self.level <= 0:
            return ()
        rng = episode_rng(c.seed + PUSH_SEED_OFFSET, int(i * 1_000_003 + self._episode_count[i]))
        t1 = c.episode_length * c.controller.mpc_period
        return draw_pushes(rng, c.first_push_time(), t1, c.max_pushes, c.push_force * self.level, c.push_duration)

    def _draw_payload_pos(self, i: int) -> tuple[float, float, float]:
        """Payload position of env i's current episode (its own generator: the Table I draws are unchanged)."""
        hx, hy = self.cfg.payload_pos_range
        if hx <= 0 and hy <= 0:
            return (0.0, 0.0, 0.05)
        rng = episode_rng(self.cfg.seed + PAYLOAD_SEED_OFFSET, int(i * 1_000_003 + self._episode_count[i]))
        return draw_payload_pos(rng, hx * self.level, hy * self.level)

    def _stands(self, i: int) -> bool:
        """Whether env i's current episode commands zero (``EnvConfig.stand_prob``; its own generator)."""
        if self.cfg.stand_prob <= 0:
            return False
        rng = episode_rng(self.cfg.seed + STAND_SEED_OFFSET, int(i * 1_000_003 + self._episode_count[i]))
        return bool(rng.uniform() < self.cfg.stand_prob)

    def set_level(self, level: float) -> None:
        """Curriculum level for the episodes that start from now on."""
        self._ranges = self.cfg.ranges.scaled(float(level), self.cfg.command_level)
        self.level = float(level)

    def _world_config(self, p, i: int) -> WorldConfig:
        terrain = replace(p.terrain, size=self.cfg.terrain_size)
        return WorldConfig(terrain=terrain, friction=p.friction, payload_mass=p.payload_mass,
                           payload_pos=self._payload_pos[i], com_offset=tuple(p.com_offset))

    def reset_envs(self, mask: np.ndarray) -> None:
        idx = np.flatnonzero(mask)
        for i in idx:
            self._episode_count[i] += 1
            p = self._sample(i)
            self._params[i] = p
            self._payload_pos[i] = self._draw_payload_pos(i)
            if self._episode_count[i] % self.cfg.rebuild_every == 0:
                self.sim.worlds[i] = World(self._world_config(p, i))
                self.ctl.terrains[i] = self.sim.worlds[i].cfg.terrain
            else:
                self.sim.worlds[i].randomize(friction=p.friction, payload_mass=p.payload_mass,
                                             com_offset=tuple(p.com_offset), payload_pos=self._payload_pos[i])
            self.cmd[i] = 0.0 if self._stands(i) else p.cmd
            self.sim.worlds[i].set_pushes(self._pushes(i))
            one = np.arange(self.num_envs) == i
            m = self.cfg.controller.mpc
            self.ctl.mpc.set_weights(p.mpc_weights if p.mpc_weights is not None else
                                     (m.w_p, m.w_phi, m.w_v, m.w_omega), one)
        rpy = [tuple(self._params[i].init_rpy) for i in range(self.num_envs)]
        dz = [float(self._params[i].init_dz) for i in range(self.num_envs)]
        self.sim.reset(idx, rpy=rpy, dz=dz)
        self.loop.reset(mask)
        self.obs_builder.reset(self.sim.qpos[:, 7:], self.sim.qvel[:, 6:], mask)
        self.tau[mask] = 0.0
        self._f_prev[mask] = 0.0
        self._contact[mask] = True
        self._air_time[mask] = 0.0
        self._action_prev[mask] = 0.0
        self.episode_length_buf[torch.as_tensor(mask)] = 0
        self._compute_obs()

    # -------------------------------------------------------------- VecEnv API
    def get_observations(self) -> TensorDict:
        return obs_dict(self.obs.copy(), self.num_policy_obs)

    def step(self, actions: torch.Tensor):
        N = self.num_envs
        bound = self.cfg.e2e.action_clip if self.e2e else 1.0
        a = np.clip(actions.detach().cpu().numpy().astype(float), -bound, bound)
        self._action_rate = ((a - self._action_prev) ** 2).sum(axis=1)
        self._action_prev = a
        apply_action(self.ctl, a, self.space, self.cfg.dp_scale, self.cfg.dphi_scale)
        cmd = self.cmd_now = self._command()
        clock = time.perf_counter
        t_start = clock()
        before = dict(self.loop.timing)
        self.tau = tau = self.loop.advance(cmd)
        st = self.loop.observe()
        f_hat = self.ctl.rd.value() if self.ctl.rd is not None else np.zeros((N, 12))
        if self.dataset is not None:
            k = slice(None, None, self.cfg.dataset_env_stride)
            o_rd = build_frame(st, tau, self._f_prev)
            # episode id unique across workers and resumed runs: (env seed, env index, episode count)
            ep = ((self.cfg.seed % 1_000_000) * 10**6 + np.arange(N)) * 10**6 + self._episode_count
            self.dataset.add(o_rd[k], f_hat[k], ep[k], self.episode_length_buf.numpy()[k])
        self._f_prev = f_hat
        failed, shin, out = self.loop.status(st, self.cfg.failure)
        self.episode_length_buf += 1
        timeout = (self.episode_length_buf.numpy() >= self.max_episode_length) | (out & ~failed)
        if self.e2e:
            self._contact_step()
        reward = self._reward(st, failed, shin)
        done = failed | timeout
        self.obs_builder.push(self.sim.qpos[:, 7:], self.sim.qvel[:, 6:])
        extras = {"time_outs": torch.from_numpy(timeout & ~failed),
                  "log": {"/failure_rate": float(failed.mean()), "/vel_error": float(self._vel_err.mean()),
                          "/tracking_reward": float(self.tracking.mean())}}
        t_reset = clock()
        if done.any():
            self.reset_envs(done)
        else:
            self._compute_obs()
        tm = self.timing
        tm["steps"] += 1
        tm["physics_s"] += self.loop.timing["physics_s"] - before["physics_s"]
        tm["controller_s"] += self.loop.timing["controller_s"] - before["controller_s"]
        tm["reset_s"] += clock() - t_reset if done.any() else 0.0
        tm["step_s"] += clock() - t_start
        return (self.get_observations(), torch.from_numpy(reward.astype(np.float32)),
                torch.from_numpy(done), extras)

    # -------------------------------------------------------------- pieces
    def _command(self) -> np.ndarray:
        """The episode's command, ramped in over ``cmd_ramp`` seconds once the robot has settled.
        Shape: (N, 3)."""
        if self.cfg.cmd_ramp <= 0:
            return self.cmd
        return self.loop.command(self.cmd, self.cfg.cmd_ramp)

    def _reward(self, st: RobotState, failed: np.ndarray, shin: np.ndarray) -> np.ndarray:
        c = self.cfg
        Rz = yaw_rotation(st.rpy[:, 2])
        v_h = np.einsum("nji,nj->ni", Rz, st.v_w)
        cmd = self.cmd_now
        e_v = ((v_h[:, :2] - cmd[:, :2]) ** 2).sum(axis=1)
        e_w = (st.omega_b[:, 2] - cmd[:, 2]) ** 2
        self._vel_err = np.sqrt(e_v + e_w)
        track = c.w_lin * np.exp(-e_v / c.sigma_v) + c.w_ang * np.exp(-e_w / c.sigma_w)
        self.tracking = np.where(failed, 0.0, track)
        r = track + c.r_alive
        torque = c.c_torque * np.linalg.norm(self.tau, axis=1)
        if self.e2e:
            r = r + torque + self._shaping_e2e(st, v_h, shin)
            if c.e2e_rewards.only_positive:
                r = np.maximum(r, 0.0)
        else:
            e = self.ctl.x_ref - self.ctl.x
            e[:, 0:2] = 0.0  # position xy is integrated from the command; its error shows in velocity
            e[:, 5] = 0.0
            r = (r + c.c_state * np.linalg.norm(self._w * e, axis=1) + torque
                 + c.c_foothold * np.linalg.norm(self.ctl.dp_res_h.reshape(-1, 12), axis=1))
        return np.where(failed, c.r_fail, r * self.period)

    def _shaping_e2e(self, st: RobotState, v_h: np.ndarray, shin: np.ndarray) -> np.ndarray:
        """baseline-RL's shaping terms (per second, ``EndToEndRewards``), the usual ones of end-to-end
        locomotion (legged_gym): vertical velocity, roll and pitch rates, tilt (gravity off the trunk's z
        axis), action rate, shin contacts, and the feet's air time rewarded at touchdown (t_air − 0.5 s,
        while the command asks to move), so that the policy steps rather than shuffles."""
        w = self.cfg.e2e_rewards
        g_b = -st.R_wb[:, 2, :]
        moving = np.linalg.norm(self.cmd_now[:, :2], axis=1) + np.abs(self.cmd_now[:, 2]) > 0.1
        air = (self._touchdown * (self._air_at_touchdown - 0.5)).sum(axis=1) * moving
        return (w.c_vz * v_h[:, 2] ** 2 + w.c_rp_rate * (st.omega_b[:, :2] ** 2).sum(axis=1)
                + w.c_tilt * (g_b[:, :2] ** 2).sum(axis=1) + w.c_action_rate * self._action_rate
                + w.c_shin * shin + w.r_air_time * air)

    def _contact_step(self) -> None:
        """baseline-RL: the true foot contacts after this env step (normal force above 1 N), the feet
        touching down now and the air time each had."""
        contact = self.sim.foot_contact_forces()[..., 2] > 1.0
        self._touchdown = contact & ~self._contact
        self._air_at_touchdown = np.where(self._touchdown, self._air_time, 0.0)
        self._air_time = np.where(contact, 0.0, self._air_time + self.period)
        self._contact = contact

    def timing_summary(self) -> dict:
        """The accumulated step times with the MPC's share split out (s)."""
        st = self.ctl.mpc.stats
        return {**self.timing, "mpc_s": st.call_s, "qp_solver_s": st.solver_s}

    def _compute_obs(self) -> None:
        st = self.loop.state
        k = self.num_policy_obs
        self.obs[:, :k] = self.obs_builder.build(self._command(), st, self.ctl, self.tau)
        self.obs[:, k:] = self._privileged_e2e(st) if self.e2e else self._privileged(st)

    def _privileged_e2e(self, st: RobotState) -> np.ndarray:
        """baseline-RL's critic inputs beyond its actor's (N, NUM_PRIVILEGED_E2E): the estimator's targets
        first (``learn.estimator.ESTIMATE_TARGETS``), true trunk velocity in the yaw-aligned frame (3) and
        foot contacts (4); then trunk height above the ground under it (1), friction, payload mass,
        payload position, CoM offset (8), the push force now acting, yaw-aligned, /100 N (3), settling (1)."""
        Rz = yaw_rotation(st.rpy[:, 2])
        v_h = np.einsum("nji,nj->ni", Rz, st.v_w)
        return np.concatenate([v_h, self._contact.astype(float), *self._world_facts(st, Rz),
                               (self.ctl.gait.hold > 1e-9)[:, None].astype(float)], axis=1).astype(np.float32)

    def _world_facts(self, st: RobotState, Rz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the simulator knows of the world: trunk height above the ground under it (N, 1); friction,
        payload mass, payload position, CoM offset (N, 8); the push force now acting, yaw-aligned, /100 N
        (N, 3)."""
        worlds = self.sim.worlds
        ground = np.array([w.cfg.terrain.height_at_point(float(p[0]), float(p[1])) for w, p in zip(worlds, st.p_w)])
        push = np.array([w.data.xfrc_applied[w.trunk_id, :3] for w in worlds])
        par = np.array([(p.friction, p.payload_mass, *pos, *p.com_offset)
                        for p, pos in zip(self._params, self._payload_pos)])
        return (st.p_w[:, 2] - ground)[:, None], par, np.einsum("nji,nj->ni", Rz, push) / 100.0

    def _privileged(self, st: RobotState) -> np.ndarray:
        """The critic's extra inputs (N, NUM_PRIVILEGED): true trunk velocity in the yaw-aligned frame (3),
        trunk height above the ground under it (1), friction (1), payload mass (1), payload position (3),
        CoM offset (3), the push force now acting, yaw-aligned, /100 N (3), the residual dynamics the MPC
        gets (12), the foothold residuals and phase residuals in force (16), the planned footholds' height
        relative to the trunk (4), the MPC weights (w_p, w_φ, w_v, w_ω) (4), settling (1)."""
        N = self.num_envs
        ctl = self.ctl
        Rz = yaw_rotation(st.rpy[:, 2])
        v_h = np.einsum("nji,nj->ni", Rz, st.v_w)
        height, par, push_h = self._world_facts(st, Rz)
        q = ctl.mpc.Q
        w = np.c_[q[:, 0], q[:, 3], q[:, 6], q[:, 9]]
        out = np.concatenate([
            v_h, height, par, push_h, ctl.f_res,
            ctl.dp_res_h.reshape(N, 12), ctl.dphi_res, ctl.foothold_w[..., 2] - st.p_w[:, 2:3], w,
            (ctl.gait.hold > 1e-9)[:, None].astype(float),
        ], axis=1)
        return out.astype(np.float32)
