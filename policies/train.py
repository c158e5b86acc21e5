"""BG-policy training: stable-baselines3 SAC (paper) or PPO on the 2D world.

    python -m bgloco.policies.train --algo sac --steps 1000000 --out runs/sac_seed0

`train(algo, steps, seed, out_dir)` writes under out_dir:
    tb/                 TensorBoard logs (SB3 losses, rollout/ep_rew_mean, env/* reward terms, eval/*)
    checkpoints/        model_<steps>_steps.zip (+ replay buffer for SAC) every ckpt_freq steps
    last_model.zip      the model at the end (and on Ctrl-C)
    eval.csv            timesteps, success_rate, mean_return, mean_length, wall_s
    config.json         the effective training config
A run resumes from the newest checkpoint in out_dir (same algo) when one exists.

Timing plan (2 shared cores; training.md): gradient steps are taken once per
vectorised step of n_envs envs (one update per n_envs samples: 1M samples / 12
envs = 83k updates); an update costs 19-28 ms of one core on the AMD EPYC
training machine (README), so the learner holds a core for 26-39 min; the envs
(one fast TO each per sample, ~1.8 ms) run in 2 worker processes, one per core,
while the update runs (policies/overlap.py).

torch is imported here and in export.py only (the daemon never imports them).
"""

from __future__ import annotations

import csv
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class TrainConfig:
    """Training settings (SB3 defaults where the paper/precursor says so)."""

    n_envs: int = 12
    """Parallel envs (paper: 12)."""
    n_procs: int = 2
    """Worker processes holding the envs (one per core)."""
    net: tuple[int, int] = (256, 256)
    """Actor and critic hidden layers (paper: 2 × 256)."""
    learning_rate: float = 3e-4
    batch_size: int = 256
    buffer_size: int = 1_000_000
    gradient_steps: int = 1
    """SAC: gradient steps per vectorised step (per n_envs samples)."""
    learning_starts: int = 2_000
    """SAC: samples of random actions before learning (random steps mostly fail the TO:
    the policy's own Gaussian exploration is as broad and cheaper to collect)."""
    ppo_n_steps: int = 256
    """PPO: steps per env per rollout (n_envs × ppo_n_steps samples per update)."""
    eval_freq: int = 25_000
    """Samples between evaluations (eval.csv)."""
    eval_episodes: int = 50
    eval_seed: int = 900_000
    """Evaluation courses: seeds eval_seed .. eval_seed + eval_episodes − 1 (not 12345's)."""
    eval_courses: str = "validation"
    """Kind of the evaluation courses: "validation" (3 obstacles, what `bgloco eval2d`
    scores by default) or "training" (10)."""
    ckpt_freq: int = 100_000
    """Samples between checkpoints."""
    overlap: bool = True
    """SAC: the gradient step runs while the envs step (policies/overlap.py: one step of policy
    lag, the same number of updates)."""
    log_interval: int = 48
    """SAC: episodes between SB3's log dumps (rollout/*, train/*, env/* into TensorBoard). SB3's
    default of 4 dumps every cycle or two while the episodes are short, at 1.3 ms a dump
    (measured here: 1.75 ms per 12 samples over the first 12k samples)."""
    v_nominal: float = 1.0
    """The velocity reward's nominal speed, m/s (Env2dConfig.v_nominal; the seed paper: "the nominal
    velocity specified by a user"; training.md's precursor value 1.0 is the default). It is the
    speed the policy learns to hold: the exported metadata records it."""
    vel_b: float | None = None
    """The velocity reward's b (Env2dConfig.vel_b); None: Env2dConfig.vel_b / v_nominal², the same
    tolerance relative to the nominal speed, so that standing still earns exp(−4) of the velocity
    reward whatever v_nominal. With b = 4 at v_nominal = 0.5 it earned exp(−1): a 100k-sample SAC
    run then timed out on every evaluation course (80 steps, 0 % success)."""
    kin_x_half: float | None = None
    """The 2D TO's kinematic box half-width in x, m (Env2dConfig.kin_x_half; None: the robot's)."""
    kin_z_top: float | None = None
    """The box's top, CoM above the sole, m (Env2dConfig.kin_z_top; None: the robot's)."""
    kin_reach: float | None = None
    """The leg's reach in the 2D TO, hip to ankle, m (Env2dConfig.kin_reach; None: off)."""
    torch_threads: int = 1
    """Learner threads. 1: on 2 shared cores a second OpenMP thread spin-waits for the
    first (measured here under load: 573 ms vs 105 ms per gradient step)."""


def env_config(cfg: TrainConfig):
    """The 2D world's settings of a training run (its velocity reward)."""
    from bgloco.policies.env2d import Env2dConfig

    b = Env2dConfig.vel_b / cfg.v_nominal ** 2 if cfg.vel_b is None else cfg.vel_b
    return Env2dConfig(v_nominal=cfg.v_nominal, vel_b=b, kin_x_half=cfg.kin_x_half, kin_z_top=cfg.kin_z_top,
                       kin_reach=cfg.kin_reach)


def _make_env(rank: int, seed: int, env_cfg=None):
    def _init():
        from stable_baselines3.common.monitor import Monitor

        from bgloco.policies.env2d import Env2d

        env = Monitor(Env2d(env_cfg), info_keywords=("success",))
        env.reset(seed=seed + 1000 * rank)
        env.action_space.seed(seed + 1000 * rank)
        return env
    return _init


def make_vec_env(n_envs: int, n_procs: int, seed: int, kind: str = "chunked", env_cfg=None):
    """n_envs envs: 'chunked' (n_procs processes), 'subproc' (one process each) or 'dummy';
    env_cfg: their Env2dConfig (None: its defaults)."""
    fns = [_make_env(i, seed, env_cfg) for i in range(n_envs)]
    os.environ["OMP_NUM_THREADS"] = "1"  # the workers' numpy: tiny matrices, one thread each
    if kind == "dummy":
        from stable_baselines3.common.vec_env import DummyVecEnv

        return DummyVecEnv(fns)
    if kind == "subproc":
        from stable_baselines3.common.vec_env import SubprocVecEnv

        return SubprocVecEnv(fns, start_method="forkserver")
    from bgloco.policies.vec import ChunkedSubprocVecEnv

    return ChunkedSubprocVecEnv(fns, n_procs=n_procs)


def _callbacks(out: Path, cfg: TrainConfig, total: int, algo: str):
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
    from tqdm import tqdm

    class ProgressAndInfo(BaseCallback):
        """tqdm progress bar + running means of the reward terms into TensorBoard."""

        KEYS = ("r_vel", "r_opt", "r_gait", "r_fail", "violate", "to_failed", "success", "to_time")

        def _on_training_start(self):
            self.bar = tqdm(total=total, initial=self.model.num_timesteps, unit="step",
                            smoothing=0.05, dynamic_ncols=True)
            self.acc = {k: [] for k in self.KEYS}
            self.t_last = time.perf_counter()
            self.n_last = self.model.num_timesteps

        def _on_step(self):
            self.bar.update(self.training_env.num_envs)
            for info in self.locals["infos"]:
                for k in self.KEYS:
                    if k in info:
                        self.acc[k].append(float(info[k]))
            if self.n_calls % 100 == 0:
                for k, v in self.acc.items():
                    if v:
                        self.logger.record(f"env/{k}", float(np.nanmean(v)))
                now = time.perf_counter()
                sps = (self.model.num_timesteps - self.n_last) / max(now - self.t_last, 1e-9)
                self.logger.record("time/samples_per_s", sps)
                self.t_last, self.n_last = now, self.model.num_timesteps
                self.acc = {k: [] for k in self.KEYS}
            return True

        def _on_training_end(self):
            self.bar.close()

    class SuccessEval(BaseCallback):
        """Every eval_freq samples: eval2d on fixed courses → eval.csv and eval/success_rate."""

        def _on_training_start(self):
            self.path = out / "eval.csv"
            self.next, done_s = eval_resume_point(self.path, self.model.num_timesteps, cfg.eval_freq)
            self.t0 = time.time() - done_s
            if not self.path.exists():
                with open(self.path, "w", newline="") as fh:
                    csv.writer(fh).writerow(["timesteps", "success_rate", "mean_return",
                                             "mean_length", "wall_s"])
            from bgloco.policies.env2d import Env2d

            self.env = Env2d(env_config(cfg))
            self.best = -1.0

        def _on_step(self):
            if self.model.num_timesteps < self.next:
                return True
            self.next += cfg.eval_freq
            self.evaluate()
            return True

        def evaluate(self):
            from bgloco.policies.evaluate import eval2d

            if getattr(self, "last_eval", None) == self.model.num_timesteps:
                return
            self.last_eval = self.model.num_timesteps

            def pol(obs):
                return self.model.predict(obs, deterministic=True)[0]

            res = eval2d(cfg.eval_episodes, cfg.eval_seed, pol, env=self.env, purpose=cfg.eval_courses)
            with open(self.path, "a", newline="") as fh:
                csv.writer(fh).writerow([self.model.num_timesteps, res["success_rate"],
                                         res["mean_return"], res["mean_length"],
                                         round(time.time() - self.t0, 1)])
            self.logger.record("eval/success_rate", res["success_rate"])
            self.logger.record("eval/mean_return", res["mean_return"])
            if res["success_rate"] >= self.best:
                self.best = res["success_rate"]
                self.model.save(out / "best_model")

        def _on_training_end(self):
            self.evaluate()

    ckpt = CheckpointCallback(max(cfg.ckpt_freq // cfg.n_envs, 1), str(out / "checkpoints"),
                              name_prefix="model", save_replay_buffer=(algo == "sac"))
    return CallbackList([ProgressAndInfo(), SuccessEval(), ckpt])


def eval_resume_point(path: Path, num_timesteps: int, eval_freq: int) -> tuple[int, float]:
    """(the first sample count to evaluate at, the wall time already recorded, s) for a run
    starting at `num_timesteps` whose eval.csv is `path`. A run resumed from a checkpoint older
    than its last evaluation evaluates past the CSV's last row only (no sample count twice),
    and its wall_s goes on from that row's."""
    nxt = (num_timesteps // eval_freq + 1) * eval_freq
    rows = []
    if path.exists():
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
    if not rows:
        return nxt, 0.0
    last = int(rows[-1]["timesteps"])
    return max(nxt, (last // eval_freq + 1) * eval_freq), float(rows[-1]["wall_s"])


def _latest_checkpoint(out: Path):
    ck = sorted((out / "checkpoints").glob("model_*_steps.zip"),
                key=lambda p: int(p.stem.split("_")[1]))
    return ck[-1] if ck else None


def train(algo: str = "sac", steps: int = 1_000_000, seed: int = 0, out_dir: str = "runs/sac_seed0",
          config: TrainConfig | None = None, vec_kind: str = "chunked") -> Path:
    """Train `algo` ('sac' or 'ppo') for `steps` samples; returns the path of the final model."""
    import torch
    from stable_baselines3 import PPO

    from bgloco.policies.overlap import LearnWhileStepping, OverlappedSAC

    cfg = config or TrainConfig()
    torch.set_num_threads(cfg.torch_threads)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env_cfg = env_config(cfg)
    (out / "config.json").write_text(json.dumps(
        {"algo": algo, "steps": steps, "seed": seed, "vec_kind": vec_kind, **asdict(cfg),
         "env": asdict(env_cfg)}, indent=2))
    env = make_vec_env(cfg.n_envs, cfg.n_procs, seed, vec_kind, env_cfg)
    if algo == "sac" and cfg.overlap:
        env = LearnWhileStepping(env)
    cls = {"sac": OverlappedSAC, "ppo": PPO}[algo]
    last = _latest_checkpoint(out)
    if last is not None:
        model = cls.load(last, env=env, tensorboard_log=str(out / "tb"))
        buf = last.with_name(last.name.replace("model_", "model_replay_buffer_").replace(".zip", ".pkl"))
        if algo == "sac" and buf.exists():
            model.load_replay_buffer(buf)
        print(f"resuming from {last} at {model.num_timesteps} steps")
    elif algo == "sac":
        model = OverlappedSAC("MlpPolicy", env, learning_rate=cfg.learning_rate, buffer_size=cfg.buffer_size,
                              batch_size=cfg.batch_size, learning_starts=cfg.learning_starts, train_freq=1,
                              gradient_steps=cfg.gradient_steps, policy_kwargs={"net_arch": list(cfg.net)},
                              tensorboard_log=str(out / "tb"), seed=seed, verbose=0)
    else:
        model = PPO("MlpPolicy", env, learning_rate=cfg.learning_rate, n_steps=cfg.ppo_n_steps,
                    batch_size=cfg.batch_size, policy_kwargs={"net_arch": list(cfg.net)},
                    tensorboard_log=str(out / "tb"), seed=seed, verbose=0)
    remaining = max(steps - model.num_timesteps, 0)
    try:
        model.learn(remaining, callback=_callbacks(out, cfg, steps, algo),
                    reset_num_timesteps=last is None, tb_log_name=algo,
                    **({"log_interval": cfg.log_interval} if algo == "sac" else {}))
    finally:
        model.save(out / "last_model")
        env.close()
    return out / "last_model.zip"


def add_arguments(ap) -> None:
    """The options of `bgloco train` (and of `python -m bgloco.policies.train`)."""
    ap.add_argument("--algo", choices=("sac", "ppo"), default="sac")
    ap.add_argument("--steps", type=int, default=1_000_000, help="environment samples (default 1M)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="output folder (default runs/<algo>_seed<seed>)")
    ap.add_argument("--n-envs", type=int, default=TrainConfig.n_envs)
    ap.add_argument("--n-procs", type=int, default=TrainConfig.n_procs)
    ap.add_argument("--gradient-steps", type=int, default=TrainConfig.gradient_steps)
    ap.add_argument("--eval-freq", type=int, default=TrainConfig.eval_freq)
    ap.add_argument("--vec", choices=("chunked", "subproc", "dummy"), default="chunked")
    ap.add_argument("--v-nominal", type=float, default=TrainConfig.v_nominal, metavar="M_S",
                    help="nominal speed of the velocity reward, m/s (default %(default)s; the policy "
                         "learns to hold it)")
    ap.add_argument("--kin-x-half", type=float, default=None, metavar="M",
                    help="the 2D TO's kinematic box: |CoM x - foot x| <= M (default: the robot's "
                         "[kinematic_box] x_half)")
    ap.add_argument("--kin-z-top", type=float, default=None, metavar="M",
                    help="the box's top: CoM height above the foot's sole <= M (default: the robot's "
                         "-z_min); with --kin-x-half, keeps the box's corners within the leg's reach")
    ap.add_argument("--kin-reach", type=float, default=None, metavar="M",
                    help="the leg's reach in the 2D TO: the hip within M of the ankle (linear cuts of "
                         "the box's corners; Tello's straight leg: 0.487 m); default: off")
    ap.add_argument("--no-overlap", action="store_true",
                    help="SAC: SB3's serial loop (gradient step, then env step) instead of running the "
                         "gradient step while the envs step")


def run_from_args(a) -> Path:
    """Train with the options `add_arguments` declared; returns the final model's path."""
    cfg = TrainConfig(n_envs=a.n_envs, n_procs=a.n_procs, gradient_steps=a.gradient_steps,
                      eval_freq=a.eval_freq, overlap=not a.no_overlap, v_nominal=a.v_nominal,
                      kin_x_half=a.kin_x_half, kin_z_top=a.kin_z_top, kin_reach=a.kin_reach)
    out = a.out or f"runs/{a.algo}_seed{a.seed}"
    return train(a.algo, a.steps, a.seed, out, cfg, a.vec)


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="Train the BG-policy in the 2D world")
    add_arguments(ap)
    print(run_from_args(ap.parse_args(argv)))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    raise SystemExit(main())
