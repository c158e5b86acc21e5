"""policies/overlap.py: SAC's gradient step runs between the envs' step_async and step_wait, with
the same number of updates as SB3's serial loop (needs the training extra: torch, SB3)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch", reason="the training extra (torch, stable-baselines3) is not installed: make train-deps")
pytest.importorskip("stable_baselines3")

import gymnasium as gym  # noqa: E402
from stable_baselines3 import SAC  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper  # noqa: E402

from bgloco.policies import overlap  # noqa: E402
from bgloco.policies.overlap import LearnWhileStepping, OverlappedSAC  # noqa: E402

STEPS, STARTS = 60, 20
KW = dict(learning_starts=STARTS, batch_size=16, buffer_size=1000, train_freq=1, gradient_steps=1,
          policy_kwargs={"net_arch": [16, 16]}, seed=3, verbose=0)


class Recorder(VecEnvWrapper):
    """Logs the order of step_async / step_wait calls into `events`."""

    def __init__(self, venv, events):
        super().__init__(venv)
        self.events = events

    def step_async(self, actions):
        self.events.append("async")
        self.venv.step_async(actions)

    def step_wait(self):
        self.events.append("wait")
        return self.venv.step_wait()

    def reset(self):
        return self.venv.reset()


def _venv():
    return DummyVecEnv([lambda: gym.make("Pendulum-v1")])


def _params(model) -> np.ndarray:
    return np.concatenate([p.detach().numpy().ravel() for p in model.policy.parameters()])


def test_the_gradient_step_runs_while_the_envs_step_and_none_is_lost(monkeypatch):
    events = []
    env = LearnWhileStepping(Recorder(_venv(), events))
    model = OverlappedSAC("MlpPolicy", env, **KW)
    train = overlap.sac_gradient_steps

    def spy(self, gradient_steps, batch_size=64):
        events.append("train")
        train(self, gradient_steps, batch_size)

    monkeypatch.setattr(overlap, "sac_gradient_steps", spy)
    model.learn(STEPS)
    # every gradient step but the last runs inside a step (between async and wait); the last one
    # when learn returns; as many as SB3's serial loop takes (one per sample past learning_starts)
    trains = [i for i, e in enumerate(events) if e == "train"]
    assert len(trains) == STEPS - STARTS == model._n_updates
    for i in trains[:-1]:
        assert events[i - 1] == "async" and events[i + 1] == "wait", events[i - 2:i + 3]
    assert trains[-1] == len(events) - 1 and not env.pending


def test_without_the_wrapper_it_is_sb3_sac():
    """sac_gradient_steps (the critic frozen under the actor loss) is SB3's update bit for bit:
    40 updates from one seed give equal actor, critic, target-critic and entropy parameters, and
    the critic is trainable again afterwards."""
    a = SAC("MlpPolicy", _venv(), **KW).learn(STEPS)
    b = OverlappedSAC("MlpPolicy", _venv(), **KW).learn(STEPS)
    assert a._n_updates == b._n_updates == STEPS - STARTS
    np.testing.assert_array_equal(_params(a), _params(b))
    assert a.log_ent_coef.item() == b.log_ent_coef.item()
    assert all(p.requires_grad for p in b.critic.parameters())


def test_the_overlap_changes_the_samples_not_the_learning():
    """One step of policy lag: the run differs from the serial one (the overlap is real), yet it
    learns: the same updates count, and the parameters moved."""
    serial = SAC("MlpPolicy", _venv(), **KW).learn(STEPS)
    m = OverlappedSAC("MlpPolicy", LearnWhileStepping(_venv()), **KW)
    p0 = _params(m).copy()
    m.learn(STEPS)
    assert m._n_updates == serial._n_updates
    assert not np.array_equal(_params(m), p0)
    assert not np.array_equal(_params(m), _params(serial))


def test_an_interrupted_run_drops_the_pending_step():
    class Boom(VecEnvWrapper):
        def __init__(self, venv):
            super().__init__(venv)
            self.n = 0

        def step_async(self, actions):
            self.n += 1
            if self.n == STARTS + 5:
                raise KeyboardInterrupt
            self.venv.step_async(actions)

        def step_wait(self):
            return self.venv.step_wait()

        def reset(self):
            return self.venv.reset()

    env = LearnWhileStepping(Boom(_venv()))
    model = OverlappedSAC("MlpPolicy", env, **KW)
    with pytest.raises(KeyboardInterrupt):
        model.learn(STEPS)
    assert not env.pending
    assert model._n_updates == 3    # samples 21..23 trained inside steps 22..24; 24's was dropped
