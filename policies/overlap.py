"""SAC whose gradient steps run while the envs step.

stable-baselines3's off-policy loop is serial: the envs step (in their worker
processes) while the learner waits, then the learner takes its gradient step
while the envs wait. Measured on the 2-core training machine (py-spy and top on
a 1M-sample SAC run): the learner process at 65 % of a core, each of the two env
workers at 30 %, 37 % of the machine idle. Here the gradient step of sample t
runs between `step_async` and `step_wait` of step t + 1, so the learner and the
envs use the two cores at once.

The cost is a one-step lag: the action of step t + 1 comes from the policy
before the gradient step that step t's sample triggered (SB3: after it). Each
gradient step still samples the replay buffer with every transition up to the
step that triggered it, and the number of gradient steps is unchanged (the last
one runs when `learn` returns). This is the actor/learner split of asynchronous
off-policy RL reduced to one step of staleness; SB3 has no option for it (its
`train_freq` / `gradient_steps` change the ratio of updates to samples, not
their overlap), hence this small wrapper.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch as th
import torch.nn.functional as F
from stable_baselines3 import SAC
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper


class LearnWhileStepping(VecEnvWrapper):
    """A VecEnv wrapper that runs one deferred callable between `step_async` and `step_wait`."""

    def __init__(self, venv: VecEnv):
        super().__init__(venv)
        self._pending: Callable[[], None] | None = None

    @property
    def pending(self) -> bool:
        return self._pending is not None

    def defer(self, fn: Callable[[], None]) -> None:
        """Run `fn` during the next step (a callable already waiting runs first, now)."""
        self.run_pending()
        self._pending = fn

    def run_pending(self) -> None:
        fn, self._pending = self._pending, None
        if fn is not None:
            fn()

    def drop_pending(self) -> None:
        self._pending = None

    def step_async(self, actions) -> None:
        self.venv.step_async(actions)

    def step_wait(self):
        self.run_pending()              # the learner works while the workers step
        return self.venv.step_wait()

    def reset(self):
        self.run_pending()
        return self.venv.reset()


def sac_gradient_steps(model: SAC, gradient_steps: int, batch_size: int) -> None:
    """SB3's `SAC.train` (stable-baselines3 2.9), the same arithmetic bit for bit, with the
    critic's parameters frozen while the actor loss goes through the critic.

    SB3 lets the actor loss's backward pass compute the critic's weight gradients too, and
    throws them away at the critic's next `zero_grad`: two of the eight weight-gradient
    GEMMs of a step. Freezing them is what SAC implementations usually do; SB3 has no option
    for it. Measured on the training machine (2 × 256 nets, batch 256, one thread): 18.5 ms
    against 19.8 ms per gradient step. tests/test_policies_overlap.py checks the parameters
    equal SB3's after several steps, so a change in SB3's update shows as a failing test.
    """
    if not getattr(model, "mode_free", False):
        model.policy.set_training_mode(True)
    actor, critic, critic_target = model.actor, model.critic, model.critic_target
    optimizers = [actor.optimizer, critic.optimizer]
    if model.ent_coef_optimizer is not None:
        optimizers += [model.ent_coef_optimizer]
    model._update_learning_rate(optimizers)
    critic_params = list(critic.parameters())
    ent_coef_losses, ent_coefs, actor_losses, critic_losses = [], [], [], []
    for step in range(gradient_steps):
        data = model.replay_buffer.sample(batch_size, env=model._vec_normalize_env)
        discounts = data.discounts if data.discounts is not None else model.gamma
        if model.use_sde:
            actor.reset_noise()
        actions_pi, log_prob = actor.action_log_prob(data.observations)
        log_prob = log_prob.reshape(-1, 1)
        ent_coef_loss = None
        if model.ent_coef_optimizer is not None and model.log_ent_coef is not None:
            ent_coef = th.exp(model.log_ent_coef.detach())
            entropy_gap = (log_prob + model.target_entropy).detach()
            ent_coef_loss = -(model.log_ent_coef * entropy_gap).mean()
            ent_coef_losses.append(ent_coef_loss.item())
        else:
            ent_coef = model.ent_coef_tensor
        ent_coefs.append(ent_coef.item())
        if ent_coef_loss is not None and model.ent_coef_optimizer is not None:
            model.ent_coef_optimizer.zero_grad()
            ent_coef_loss.backward()
            model.ent_coef_optimizer.step()
        with th.no_grad():
            next_actions, next_log_prob = actor.action_log_prob(data.next_observations)
            next_q = th.cat(critic_target(data.next_observations, next_actions), dim=1)
            next_q, _ = th.min(next_q, dim=1, keepdim=True)
            next_q = next_q - ent_coef * next_log_prob.reshape(-1, 1)
            target_q = data.rewards + (1 - data.dones) * discounts * next_q
        current_q = critic(data.observations, data.actions)
        critic_loss = 0.5 * sum(F.mse_loss(q, target_q) for q in current_q)
        critic_losses.append(critic_loss.item())
        critic.optimizer.zero_grad()
        critic_loss.backward()
        critic.optimizer.step()
        for p in critic_params:             # the actor loss needs d/d(action) only
            p.requires_grad_(False)
        try:
            q_pi = th.cat(critic(data.observations, actions_pi), dim=1)
        finally:
            for p in critic_params:
                p.requires_grad_(True)
        min_q_pi, _ = th.min(q_pi, dim=1, keepdim=True)
        actor_loss = (ent_coef * log_prob - min_q_pi).mean()
        actor_losses.append(actor_loss.item())
        actor.optimizer.zero_grad()
        actor_loss.backward()
        actor.optimizer.step()
        if step % model.target_update_interval == 0:
            polyak_update(critic.parameters(), critic_target.parameters(), model.tau)
            polyak_update(model.batch_norm_stats, model.batch_norm_stats_target, 1.0)
    model._n_updates += gradient_steps
    model.logger.record("train/n_updates", model._n_updates, exclude="tensorboard")
    model.logger.record("train/ent_coef", np.mean(ent_coefs))
    model.logger.record("train/actor_loss", np.mean(actor_losses))
    model.logger.record("train/critic_loss", np.mean(critic_losses))
    if ent_coef_losses:
        model.logger.record("train/ent_coef_loss", np.mean(ent_coef_losses))


class OverlappedSAC(SAC):
    """SB3 SAC with `sac_gradient_steps` for its update; with its env wrapped in
    `LearnWhileStepping`, each `train` call runs during the next env step instead of at once
    (module doc). Without the wrapper it is SB3's SAC (the same arithmetic)."""

    MODE_DEPENDENT = (th.nn.modules.batchnorm._BatchNorm, th.nn.Dropout)

    def _setup_model(self) -> None:
        super()._setup_model()
        # A policy with no batch norm or dropout computes the same in train and eval mode:
        # SB3 switches it to train mode for every gradient step and back for every action,
        # each switch a walk over all its modules (0.7 ms per 12 samples here); then it
        # stays in eval mode and the switches are skipped.
        self.mode_free = not any(isinstance(m, self.MODE_DEPENDENT) for m in self.policy.modules())
        if self.mode_free:
            policy, switch = self.policy, self.policy.set_training_mode
            policy.set_training_mode(False)

            def set_training_mode(mode: bool) -> None:
                if mode != policy.training:
                    switch(mode)
            policy.set_training_mode = set_training_mode

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        env = self.env
        if isinstance(env, LearnWhileStepping):
            env.defer(lambda: sac_gradient_steps(self, gradient_steps, batch_size))
        else:
            sac_gradient_steps(self, gradient_steps, batch_size)

    def learn(self, *args, **kwargs):
        env = self.env if isinstance(self.env, LearnWhileStepping) else None
        try:
            out = super().learn(*args, **kwargs)
        except BaseException:
            if env is not None:
                env.drop_pending()          # interrupted: no gradient step after the fact
            raise
        if env is not None:
            env.run_pending()               # the last sample's gradient step
        return out
