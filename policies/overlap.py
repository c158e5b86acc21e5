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

from stable_baselines3 import SAC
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


class OverlappedSAC(SAC):
    """SB3 SAC; with its env wrapped in `LearnWhileStepping`, each `train` call runs during the
    next env step instead of at once (module doc). Without the wrapper it is SB3's SAC."""

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        env = self.env
        if isinstance(env, LearnWhileStepping):
            env.defer(lambda: SAC.train(self, gradient_steps, batch_size))
        else:
            super().train(gradient_steps, batch_size)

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
