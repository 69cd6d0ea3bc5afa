#!/usr/bin/env python3
"""Generates the golden Meta-World rollouts that `envs/tests/metaworld_golden.rs` replays.

Run by hand, not by CI (it needs the Python anchors):

    deploy/setup.sh --python-anchors
    third_party/venv/bin/python scripts/make_metaworld_golden.py

Writes envs/tests/golden/{button-press,sweep-into}.json from metaworld 3.1.1 itself
(`gym.make("Meta-World/MT1", env_name=..., seed=...)`, the v3 tasks: PyPI's metaworld ships no
other) on MuJoCo 3.17.0. Floats are written with repr (exact float64 round trip); actions are
float32, as the env's action space gives them.

metaworld 3.1.1 cannot build its envs on MuJoCo 3.17.0 unmodified: `reset_mocap_welds` assigns
11 numbers to an `eq_data` row that 3.17.0 widened to 12. We write the same 11 and leave the
12th (unused by welds) at its compiled value, exactly as reed's port does.

Per task:
  * "random": seeds 0 and 1, `reset()`, 120 uniform random actions; then a second `reset()`
    of the same env (its task index comes from the same generator) and 60 more steps.
  * "expert": seed 2, the bundled scripted policy for a whole 500-step episode (contacts,
    success, the time limit).
"""
import json
import os
import warnings

os.environ.setdefault("MUJOCO_GL", "disable")
warnings.filterwarnings("ignore")  # gymnasium's passive checker: obs outside the observation space

import gymnasium as gym
import mujoco
import numpy as np

import metaworld  # noqa: F401  (registers Meta-World/MT1)
import metaworld.sawyer_xyz_env as sawyer
from metaworld.policies.sawyer_button_press_v3_policy import SawyerButtonPressV3Policy
from metaworld.policies.sawyer_sweep_into_v3_policy import SawyerSweepIntoV3Policy

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "envs", "tests", "golden")
TASKS = [
    ("button-press", "button-press-v3", SawyerButtonPressV3Policy),
    ("sweep-into", "sweep-into-v3", SawyerSweepIntoV3Policy),
]


def reset_mocap_welds(self):
    """metaworld's own, writing the first 11 fields of each weld's eq_data (see above)."""
    if self.model.nmocap > 0 and self.model.eq_data is not None:
        for i in range(self.model.eq_data.shape[0]):
            if self.model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
                self.model.eq_data[i, :11] = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0])


sawyer.SawyerMocapBase.reset_mocap_welds = reset_mocap_welds


def f64s(x):
    return [float(v) for v in np.asarray(x, dtype=np.float64).ravel()]


def rollout(env, actions):
    obs, rewards, success, truncated = [], [], [], []
    for a in actions:
        o, r, _term, trunc, info = env.step(a)
        obs.append(f64s(o))
        rewards.append(float(r))
        success.append(bool(info["success"] > 0))
        truncated.append(bool(trunc))
    return {"actions": [f64s(a) for a in actions], "obs": obs, "rewards": rewards, "success": success,
            "truncated": truncated}


def main():
    os.makedirs(OUT, exist_ok=True)
    for short, name, policy_cls in TASKS:
        doc = {"task": short, "metaworld": "3.1.1", "env_name": name, "mujoco": mujoco.__version__, "random": [],
               "expert": None}
        for seed in (0, 1):
            env = gym.make("Meta-World/MT1", env_name=name, seed=seed)
            rng = np.random.RandomState(1000 + seed)
            episodes = []
            for n in (120, 60):
                obs0, _ = env.reset()
                acts = rng.uniform(-1.0, 1.0, size=(n, 4)).astype(np.float32)
                episodes.append({"reset_obs": f64s(obs0), **rollout(env, acts)})
            doc["random"].append({"seed": seed, "episodes": episodes})
            env.close()
        env = gym.make("Meta-World/MT1", env_name=name, seed=2)
        policy = policy_cls()
        obs, _ = env.reset()
        first = f64s(obs)
        acts, rec = [], {"obs": [], "rewards": [], "success": [], "truncated": []}
        for _ in range(500):
            a = np.clip(policy.get_action(obs), -1.0, 1.0).astype(np.float32)
            obs, r, _term, trunc, info = env.step(a)
            acts.append(f64s(a))
            rec["obs"].append(f64s(obs))
            rec["rewards"].append(float(r))
            rec["success"].append(bool(info["success"] > 0))
            rec["truncated"].append(bool(trunc))
        doc["expert"] = {"seed": 2, "reset_obs": first, "actions": acts, **rec}
        env.close()
        path = os.path.join(OUT, f"{short}.json")
        with open(path, "w") as f:
            json.dump(doc, f)
        succ = sum(doc["expert"]["success"])
        print(f"{path}: expert succeeded on {succ}/500 steps")


if __name__ == "__main__":
    main()
