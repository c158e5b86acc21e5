"""A vectorised env with few processes each holding several envs (SB3 VecEnv API).

SB3's SubprocVecEnv runs one env per process; on a 2-core machine 12 processes
mostly context-switch. Here `n_procs` workers each step a DummyVecEnv of
n_envs / n_procs envs in turn (auto-reset and `terminal_observation` as SB3's
DummyVecEnv does), so the envs are spread over the cores with one pipe round
trip per worker per step.
"""

from __future__ import annotations

import multiprocessing as mp
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper


def _worker(remote, parent_remote, fns_wrapper) -> None:
    parent_remote.close()
    venv = DummyVecEnv(fns_wrapper.var)
    while True:
        try:
            cmd, data = remote.recv()
        except EOFError:
            break
        if cmd == "step":
            venv.step_async(data)
            obs, rews, dones, infos = venv.step_wait()
            remote.send((obs, rews, dones, infos, venv.reset_infos))
        elif cmd == "reset":
            seeds, options = data
            for i, s in enumerate(seeds):
                if s is not None:
                    venv._seeds[i] = s
            for i, o in enumerate(options):
                if o:
                    venv._options[i] = o
            obs = venv.reset()
            remote.send((obs, venv.reset_infos))
        elif cmd == "get_spaces":
            remote.send((venv.observation_space, venv.action_space))
        elif cmd == "get_attr":
            remote.send(venv.get_attr(data[0], data[1]))
        elif cmd == "set_attr":
            remote.send(venv.set_attr(data[0], data[1], data[2]))
        elif cmd == "env_method":
            remote.send(venv.env_method(data[0], *data[1], indices=data[3], **data[2]))
        elif cmd == "is_wrapped":
            remote.send(venv.env_is_wrapped(data[0], data[1]))
        elif cmd == "close":
            venv.close()
            remote.close()
            break
        else:
            raise NotImplementedError(cmd)


class ChunkedSubprocVecEnv(VecEnv):
    """`len(env_fns)` envs in `n_procs` worker processes (contiguous chunks)."""

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], n_procs: int = 2,
                 start_method: str = "forkserver"):
        n = len(env_fns)
        n_procs = max(1, min(n_procs, n))
        bounds = np.linspace(0, n, n_procs + 1).round().astype(int)
        self._chunks = [list(range(bounds[i], bounds[i + 1])) for i in range(n_procs)]
        ctx = mp.get_context(start_method)
        self.remotes, self.work_remotes = zip(*[ctx.Pipe() for _ in range(n_procs)])
        self.processes = []
        for work_remote, remote, chunk in zip(self.work_remotes, self.remotes, self._chunks):
            fns = [env_fns[i] for i in chunk]
            p = ctx.Process(target=_worker, args=(work_remote, remote, CloudpickleWrapper(fns)),
                            daemon=True)
            p.start()
            self.processes.append(p)
            work_remote.close()
        self.remotes[0].send(("get_spaces", None))
        obs_space, act_space = self.remotes[0].recv()
        self.waiting = False
        self.closed = False
        super().__init__(n, obs_space, act_space)

    def _local(self, indices) -> list[list[int]]:
        idx = self._get_indices(indices)
        return [[i - c[0] for i in idx if i in c] for c in self._chunks]

    def step_async(self, actions: np.ndarray) -> None:
        for remote, chunk in zip(self.remotes, self._chunks):
            remote.send(("step", actions[chunk[0]:chunk[-1] + 1]))
        self.waiting = True

    def step_wait(self):
        results = [remote.recv() for remote in self.remotes]
        self.waiting = False
        obs = np.concatenate([r[0] for r in results])
        rews = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        infos = [i for r in results for i in r[3]]
        self.reset_infos = [i for r in results for i in r[4]]
        return obs, rews, dones, infos

    def reset(self):
        for remote, chunk in zip(self.remotes, self._chunks):
            remote.send(("reset", ([self._seeds[i] for i in chunk],
                                   [self._options[i] for i in chunk])))
        results = [remote.recv() for remote in self.remotes]
        self.reset_infos = [i for r in results for i in r[1]]
        self._reset_seeds()
        self._reset_options()
        return np.concatenate([r[0] for r in results])

    def close(self) -> None:
        if self.closed:
            return
        if self.waiting:
            for remote in self.remotes:
                remote.recv()
        for remote in self.remotes:
            remote.send(("close", None))
        for p in self.processes:
            p.join()
        for remote in self.remotes:
            remote.close()
        self.closed = True

    def _gather(self, cmd: str, make, indices) -> list:
        out = []
        for remote, local in zip(self.remotes, self._local(indices)):
            if local:
                remote.send((cmd, make(local)))
        for remote, local in zip(self.remotes, self._local(indices)):
            if local:
                out.extend(remote.recv())
        return out

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return self._gather("get_attr", lambda loc: (attr_name, loc), indices)

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for remote, local in zip(self.remotes, self._local(indices)):
            if local:
                remote.send(("set_attr", (attr_name, value, local)))
                remote.recv()

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return self._gather("env_method",
                            lambda loc: (method_name, method_args, method_kwargs, loc), indices)

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return self._gather("is_wrapped", lambda loc: (wrapper_class, loc), indices)
