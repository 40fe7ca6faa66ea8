"""baseline-RL's policy: an rsl_rl actor with a state estimator trained concurrently (after Ji et al. 2022).

:class:`EstimatorMLPModel` is rsl_rl's :class:`~rsl_rl.models.MLPModel` with a second MLP, the estimator,
on the same normalised observation (proprioception only, ``control.end_to_end.EndToEndObservation``). It
predicts what a robot cannot measure: the trunk velocity in the yaw-aligned frame (3) and the four foot
contacts (logits). The policy MLP reads the observation and the estimate (velocity, contact
probabilities), detached: PPO's gradient does not reach the estimator. The estimator learns by
regression after every PPO update (:func:`fit_estimator`) on the rollout just collected, with the true
values taken from the critic's privileged observation (``ESTIMATE_TARGETS``); so the policy is always
trained on the estimates it will get, as in the paper's baseline.
"""

from __future__ import annotations

import numpy as np
import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP

NUM_ESTIMATES = 7
"""Trunk velocity, yaw-aligned frame (3, m/s), and foot contact logits (4)."""
ESTIMATE_TARGETS = slice(0, 7)
"""Where the true velocity and contacts sit in the privileged part of the critic's observation."""


class EstimatorMLPModel(MLPModel):
    """See the module docstring. ``estimator_dims``: hidden layers of the estimator."""

    def __init__(self, obs, obs_groups, obs_set, output_dim, hidden_dims=(256, 128), activation="lrelu",
                 obs_normalization=False, distribution_cfg=None, estimator_dims=(256, 128)):
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization,
                         distribution_cfg)
        self.estimator = MLP(self.obs_dim, NUM_ESTIMATES, list(estimator_dims), activation)

    def _get_latent_dim(self) -> int:
        return self.obs_dim + NUM_ESTIMATES

    def estimate_raw(self, x_norm: torch.Tensor) -> torch.Tensor:
        """The estimator's output on a normalised observation: velocity (3) and contact logits (4)."""
        return self.estimator(x_norm)

    def get_latent(self, obs, masks=None, hidden_state=None) -> torch.Tensor:
        x = self.obs_normalizer(torch.cat([obs[g] for g in self.obs_groups], dim=-1))
        e = self.estimate_raw(x).detach()
        return torch.cat([x, e[:, :3], torch.sigmoid(e[:, 3:])], dim=-1)

    def estimate(self, obs) -> tuple[torch.Tensor, torch.Tensor]:
        """(velocity (n, 3), contact probabilities (n, 4)) for an observation TensorDict."""
        x = self.obs_normalizer(torch.cat([obs[g] for g in self.obs_groups], dim=-1))
        e = self.estimate_raw(x)
        return e[:, :3], torch.sigmoid(e[:, 3:])


def fit_estimator(actor: EstimatorMLPModel, optimizer: torch.optim.Optimizer, policy_obs: torch.Tensor,
                  targets: torch.Tensor, epochs: int = 4, mini_batches: int = 4) -> dict:
    """Regress the estimator on one rollout: ``policy_obs`` (n, obs) the actor's observations, ``targets``
    (n, 7) the true velocity and contacts (0 / 1). Mean squared error on the velocity plus binary cross
    entropy on the contacts, ``epochs`` passes in ``mini_batches`` shuffled batches. Returns the mean
    losses of the last pass."""
    n = policy_obs.shape[0]
    with torch.no_grad():
        x_all = actor.obs_normalizer(policy_obs)
    v_loss = c_loss = 0.0
    for _ in range(epochs):
        perm = torch.randperm(n)
        v_sum = c_sum = 0.0
        for idx in perm.chunk(mini_batches):
            out = actor.estimate_raw(x_all[idx])
            lv = torch.nn.functional.mse_loss(out[:, :3], targets[idx, :3])
            lc = torch.nn.functional.binary_cross_entropy_with_logits(out[:, 3:], targets[idx, 3:])
            optimizer.zero_grad()
            (lv + lc).backward()
            optimizer.step()
            v_sum += float(lv.detach())
            c_sum += float(lc.detach())
        v_loss, c_loss = v_sum / mini_batches, c_sum / mini_batches
    optimizer.zero_grad(set_to_none=True)  # PPO's optimizer holds these parameters too: leave no gradient
    return {"estimator_velocity": v_loss, "estimator_contact": c_loss}


class EndToEndPolicy:
    """baseline-RL's trained actor from a ``resloco train --env.variant baseline-RL`` checkpoint, for the
    episode runner: ``obs`` (:class:`~resloco.control.end_to_end.EndToEndObservation`) and ``action`` (the
    mean action). Each call also writes the estimator's contact belief into ``ctl.gait.stance`` and its
    velocity into ``velocity_estimate`` (N, 3), so traces show what the policy believed."""

    def __init__(self, checkpoint: str, num_envs: int, ctl=None, hidden_dims=(256, 128)):
        from tensordict import TensorDict

        from resloco.checkpoints import load_checkpoint
        from resloco.control.end_to_end import NUM_E2E_ACTIONS, NUM_E2E_OBS, EndToEndConfig, EndToEndObservation

        ck = load_checkpoint(checkpoint, "policy checkpoint", ("actor_state_dict",),
                             "train one with `resloco train --env.variant baseline-RL`", kind="pi_rf")
        sd = ck["actor_state_dict"]
        iface = (ck.get("infos") or {}).get("end_to_end")
        self.e2e = EndToEndConfig(**{"action_clip": 1.0, "policy_period": 0.01, **(iface or {})})
        """The joint interface the policy was trained with. A checkpoint without one predates the action
        bound (actions bounded to ±1), and one without a policy period the 50 Hz policy (100 Hz). Its
        controller must use it (``make_controller`` does)."""
        if "estimator.0.weight" not in sd:
            raise ValueError(f"policy checkpoint {checkpoint!r} has no state estimator; baseline-RL needs one "
                             f"trained with `resloco train --env.variant baseline-RL`")
        obs = TensorDict({"policy": torch.zeros(1, NUM_E2E_OBS)}, batch_size=[1])
        self.model = EstimatorMLPModel(obs, {"actor": ["policy"]}, "actor", NUM_E2E_ACTIONS, hidden_dims,
                                       obs_normalization=True,
                                       distribution_cfg={"class_name": "GaussianDistribution", "init_std": 1.0})
        self.model.load_state_dict(sd)
        self.model.eval()
        self.obs = EndToEndObservation(num_envs)
        self.ctl = ctl
        self.velocity_estimate = np.zeros((num_envs, 3))
        self._td = TensorDict

    def action(self, obs: np.ndarray) -> np.ndarray:
        td = self._td({"policy": torch.from_numpy(np.asarray(obs, dtype=np.float32))}, batch_size=[obs.shape[0]])
        with torch.inference_mode():
            a = self.model(td).numpy()
            v, c = self.model.estimate(td)
        self.velocity_estimate = v.numpy().astype(float)
        self.ctl.gait.stance = c.numpy() > 0.5
        return a
