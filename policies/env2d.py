"""The 2D training world (gymnasium): a planar single rigid body with two line feet.

One `step` is Algorithm 1 of the seed paper ("RL Environment Step Function"):

    1  p_c, d_violate = getContactLoc(p^l_c,x, p^r_c,x)   footholds on the terrain; a foot
                                                          not wholly on one flat, solid
                                                          piece (a gap, an edge) → violate
    2  c = getContactSeqFromGait(g)                       bgloco.daemon.gait.GAITS
    3  x^des_1..n = getRef(v_x,des)                       to2d.reference
    4  x_1..n, l_cost, d_terminate = optimize(...)        to2d.SqpTO (the fast TO)
    5  done = d_violate || d_terminate                    penalty FAIL_PENALTY, episode ends
    6  r = calculateReward(l_cost, g, x_n)                w_vel r_vel + w_opt r_opt + w_gait r_gait
    7  x_obs = x_n + N(0, σ)                              noise on the observation only;
                                                          the true state is x_n
    8  h_t = getHeightMap(x_obs)                          observation.build_observation

Courses are `bgloco.sim_harness.courses.generate(seed, purpose="training")`
(10 obstacles: gaps, platforms, stairs, 1-1.5 m apart). An episode is a
success when both feet stand past the last obstacle; it is cut after
`episode_steps` policy steps.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import gymnasium as gym
import numpy as np

from bgloco.daemon.gait import GAIT_DURATION, BgAction, Gait
from bgloco.policies import to2d
from bgloco.policies.action import ACT_DIM, decode_action
from bgloco.policies.observation import OBS_DIM, build_observation
from bgloco.policies.srbd import NX, SrbdParams, training_srbd
from bgloco.sim_harness import courses


@dataclass(frozen=True)
class Env2dConfig:
    """Reward, noise and episode settings (training.md's precursor values where it has them)."""

    episode_steps: int = 80
    """Policy steps before truncation."""
    w_vel: float = 2.0
    """Weight of the velocity reward (see vel_b)."""
    w_opt: float = 0.5
    """Weight of the TO reward."""
    w_gait: float = 0.5
    """Weight of the gait-selection reward."""
    vel_a: float = 1.0
    """r_vel = a exp(−b (v_x − v_nominal)²): a."""
    vel_b: float = 4.0
    """b, s²/m². training.md's precursor: 10 (exp(−(v_x − 1)² / 0.1)) with w_vel = w_opt = 1;
    a first 100k-sample SAC run with those converged to slow, safe walking (r_vel ≈ 0.01,
    v_x ≈ 0.3 m/s, every episode timed out): r_opt (≤ 1 for a cheap, slow step) outweighed
    a velocity reward with no gradient that far from v_nominal. b = 4 and w_vel = 2,
    w_opt = 0.5 make speed the dominant term."""
    v_nominal: float = 1.0
    """m/s."""
    opt_c: float = 0.1
    """r_opt = c / (l_cost / N) (training.md: 0.1 / (J / N)), clipped to opt_clip."""
    opt_clip: float = 1.0
    """Upper clip of r_opt (a near-zero cost would otherwise dominate)."""
    fail_penalty: float = -10.0
    """Reward of a step into a gap or a failed TO; the episode ends."""
    obs_noise: tuple[float, float, float, float, float, float] = (0.005, 0.005, 0.01, 0.02, 0.02, 0.05)
    """σ of the Gaussian noise on the observed state [p_x, p_z, θ, v_x, v_z, ω]."""
    flat_tol: float = 1e-6
    """m: a foot is on one flat piece when its sole heights agree within this."""
    sqp_qps: int = 3
    """QPs per TO (to2d.SqpTO)."""
    gate_by_velocity: bool = True
    """r = w_vel r_vel + r_vel (w_opt r_opt + w_gait r_gait): the TO and gait terms are
    earned in proportion to the velocity term. With the paper's plain sum (False) a
    1M-sample SAC run (runs/sac_a2_seed0, 2026-12-13) settled from 125k samples on
    stepping in place before the first obstacle: r_opt + r_gait ≈ 1 per step forever
    (the 80-step cut is a bootstrapped truncation) beat the risk of the obstacle;
    every evaluation episode timed out, 0 % success. Gated, standing still earns
    nothing and the only reward is in moving on."""
    kin_x_half: float | None = None
    """m: the TO's kinematic box in x, |p_x − foot_x| ≤ this (None: the robot's, SrbdParams)."""
    kin_z_top: float | None = None
    """m: the box's top, p_z − foot_z ≤ this (None: the robot's). The robot's box is a rectangle
    whose corners lie beyond the leg's reach: Tello's (±0.219 m, up to 0.678 m) lets the CoM be
    0.71 m from a foot, and the shipped policy's walk steps put it more than 0.64 m from a stance
    foot in a quarter of their knots, where Tello's straight leg reaches about 0.66 m (README,
    session 20). A lower top and narrower sides keep the corners within reach."""
    kin_reach: float | None = None
    """m: the leg's reach in the TO, the hip within this of the ankle (SrbdParams.reach_radius, cuts
    off the box's corners; the hip and ankle from the robot's stand pose; Tello's straight leg is
    0.487 m); None: off, the box alone (the seed paper's TO)."""


PROPER_GAIT = {"gap": Gait.LEAP, "platform_up": Gait.JUMP, "platform_down": Gait.JUMP,
               "stairs_up": Gait.WALK, "stairs_down": Gait.WALK}
"""The gait the gait reward favours for an obstacle the two steps cross (WALK on flat)."""


class Env2d(gym.Env):
    """Planar SRB world; observation (26,) float32, action Box(−1, 1, (4,)) (bgloco.policies.action)."""

    metadata = {"render_modes": []}

    def __init__(self, config: Env2dConfig | None = None, params: SrbdParams | None = None,
                 course: courses.Course | None = None, solver=None):
        self.config = config or Env2dConfig()
        params = params or training_srbd()
        c = self.config
        if c.kin_x_half is not None or c.kin_z_top is not None:
            x = params.kin_x_hi if c.kin_x_half is None else c.kin_x_half
            z = params.kin_z_hi if c.kin_z_top is None else c.kin_z_top
            if not (0.0 < x and params.kin_z_lo < z):
                raise ValueError(f"Env2dConfig: kin_x_half {x} must be > 0 and kin_z_top {z} above the "
                                 f"box's bottom {params.kin_z_lo:.3f} m")
            params = replace(params, kin_x_lo=-x, kin_x_hi=x, kin_z_hi=z)
        if c.kin_reach is not None:
            if not c.kin_reach > 0.0:
                raise ValueError(f"Env2dConfig: kin_reach {c.kin_reach} must be > 0 m (None: off)")
            params = replace(params, reach_radius=float(c.kin_reach))
        self.params = params
        self.fixed_course = course
        self.solver = solver or to2d.SqpTO(self.params, qps=self.config.sqp_qps)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32)
        self._sigma = np.asarray(self.config.obs_noise, dtype=float)
        self.course = None
        self.x = np.zeros(NX)
        self.feet_W = np.zeros((2, 2))  # [left, right][x, z]
        self.t = 0

    # ------------------------------------------------------------------ gym API

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = options or {}
        rng = self.np_random
        if "course" in options:
            self.course = options["course"]
        elif self.fixed_course is not None:
            self.course = self.fixed_course
        else:
            self.course = courses.generate(int(rng.integers(2 ** 31)), purpose="training")
        prm = self.params
        x_r = 0.3
        lo, hi = -0.15, 0.1
        if self.config.kin_x_half is not None:   # a start within a narrower box (the CoM is within 6 cm)
            lo, hi = max(lo, 0.07 - self.params.kin_x_hi), min(hi, self.params.kin_x_hi - 0.07)
        self.feet_W = np.array([[x_r + rng.uniform(lo, hi), 0.0], [x_r, 0.0]])
        self.x = np.array([x_r + rng.uniform(-0.03, 0.06), prm.com_height + rng.uniform(-0.02, 0.0),
                           rng.uniform(-0.03, 0.03), rng.uniform(0.0, 0.5), 0.0,
                           rng.uniform(-0.1, 0.1)])
        self.t = 0
        self._goal_x = max((o.x_end for o in self.course.obstacles), default=0.0)
        return self._observe(), {}

    def step(self, action):
        self.t += 1
        act = decode_action(action)
        info = {"gait": int(act.gait), "v_des": act.v_des, "r_vel": 0.0, "r_opt": 0.0,
                "r_gait": 0.0, "r_fail": 0.0, "to_cost": np.nan, "violate": False,
                "to_failed": False, "success": False}
        # 1 getContactLoc
        new_feet, violate = self.get_contact_loc(act)
        truncated = self.t >= self.config.episode_steps
        if violate:
            info["violate"] = True
            info["r_fail"] = self.reward_fail()
            return self._observe(), info["r_fail"], True, False, info
        # 2-4 contact sequence, reference, TO
        problem = self.make_problem(act, new_feet)
        sol = self.solver.solve(problem)
        info["to_time"] = sol.solve_time
        if not sol.success:
            info["to_failed"] = True
            info["r_fail"] = self.reward_fail()
            return self._observe(), info["r_fail"], True, False, info
        # 6 reward
        x_n = sol.X[-1]
        info["to_cost"] = sol.cost
        info["r_vel"] = self.reward_vel(x_n)
        info["r_opt"] = self.reward_opt(sol.cost)
        info["r_gait"] = self.reward_gait(act.gait, self.feet_W[1, 0], new_feet[1, 0])
        reward = self.combine(info["r_vel"], info["r_opt"], info["r_gait"])
        # the true state moves on without noise; the feet stand on their new footholds
        self.x = x_n.copy()
        self.feet_W = new_feet
        success = bool(new_feet[:, 0].min() > self._goal_x)
        info["success"] = success
        # 7-8 noisy observation. Reaching the course's end ends the episode as a
        # truncation, not a terminal state: walking on would go on earning reward,
        # so the value is bootstrapped (a terminal success would teach the policy
        # to dawdle before the finish, forfeiting its future per-step reward).
        return self._observe(), float(reward), False, truncated or success, info

    # ------------------------------------------------------------------ Algorithm 1 pieces

    def foothold(self, x: float) -> tuple[float, bool]:
        """(z, valid) of a foot centred at world x: valid when toe, centre and heel
        stand on one solid flat piece (not a gap, not across an edge)."""
        xs = x + np.array([self.params.heel_x, 0.5 * self.params.heel_x, 0.0,
                           0.5 * self.params.toe_x, self.params.toe_x])
        h = np.asarray(self.course.height_at(xs), dtype=float)
        if np.any(self.course.is_gap(xs)) or np.ptp(h) > self.config.flat_tol:
            return float(h[2]), False
        return float(h[2]), True

    def get_contact_loc(self, act: BgAction) -> tuple[np.ndarray, bool]:
        """getContactLoc: (2, 2) new footholds [left, right][x, z] (world), d_violate."""
        x_r = self.feet_W[1, 0]
        z_l, ok_l = self.foothold(x_r + act.step_x_left)
        z_r, ok_r = self.foothold(x_r + act.step_x_right)
        new = np.array([[x_r + act.step_x_left, z_l], [x_r + act.step_x_right, z_r]])
        return new, not (ok_l and ok_r)

    def make_problem(self, act: BgAction, new_feet: np.ndarray) -> to2d.ToProblem:
        """getContactSeqFromGait + getRef: the TO problem of this step."""
        feet = np.stack([np.stack([self.feet_W[j], new_feet[j]]) for j in range(2)])
        x_des = to2d.reference(self.x, act.v_des, self.feet_W[1, 1], new_feet[:, 1].mean(),
                               self.params)
        return to2d.ToProblem(act.gait, self.x.copy(), x_des, feet)

    # ------------------------------------------------------------------ reward terms

    def reward_vel(self, x_n: np.ndarray) -> float:
        """r_vel = a exp(−b (v_x − v_nominal)²) at the last TO state."""
        c = self.config
        return float(c.vel_a * np.exp(-c.vel_b * (x_n[3] - c.v_nominal) ** 2))

    def reward_opt(self, l_cost: float) -> float:
        """r_opt = c / (l_cost / N), clipped to [0, opt_clip]."""
        c = self.config
        return float(min(c.opt_c / max(l_cost / to2d.N, 1e-12), c.opt_clip))

    def reward_gait(self, gait: Gait, x_from: float, x_to: float) -> float:
        """r_gait = 1 when the gait is the proper one for the terrain the two steps
        cross (PROPER_GAIT of the first obstacle overlapping [x_from, x_to + toe]; WALK
        when none), else 0."""
        proper = Gait.WALK
        hi = x_to + self.params.toe_x
        for o in self.course.obstacles:
            if o.x_end >= x_from and o.x_start <= hi:
                proper = PROPER_GAIT[o.kind]
                break
        return float(Gait(gait) == proper)

    def combine(self, r_vel: float, r_opt: float, r_gait: float) -> float:
        """The step's reward from its terms (Env2dConfig.gate_by_velocity)."""
        c = self.config
        rest = c.w_opt * r_opt + c.w_gait * r_gait
        return float(c.w_vel * r_vel + (r_vel * rest if c.gate_by_velocity else rest))

    def reward_fail(self) -> float:
        """The penalty of a step into a gap or a failed TO."""
        return float(self.config.fail_penalty)

    # ------------------------------------------------------------------ observation

    def _observe(self) -> np.ndarray:
        x_obs = self.x + self._sigma * self.np_random.standard_normal(NX)
        return build_observation(x_obs[0:2], x_obs[3:5], x_obs[2], x_obs[5], self.feet_W[1],
                                 self.course.height_at)

    @property
    def sim_time(self) -> float:
        """Seconds of motion simulated this episode."""
        return self.t * GAIT_DURATION
