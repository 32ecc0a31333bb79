"""Pusher real-environment throughput: env steps per second of random-action collection
and of real rollouts with a policy in the loop (both through the batched twin on
``mujoco.rollout``), beside a raw ``mj_step`` loop and a loop over scalar Gymnasium envs.

One env step is ``frame_skip`` MuJoCo steps (0.1 s). The last line is JSON. Run:
``python benchmarks/pusher.py``.
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np
import torch

import competency as cp
from competency.evaluate import rollout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=2000, help="episodes stepped together")
    ap.add_argument("--variant", default="pusher-stochastic")
    args = ap.parse_args()
    task = cp.get_task(args.variant)
    env = task.make_env()
    p = env.unwrapped.params
    K, T = args.episodes, task.horizon

    t0 = time.perf_counter()
    cp.collect(env, K, T, seed=0)
    collect_rate = K * T / (time.perf_counter() - t0)

    rng = np.random.default_rng(0)
    policy = cp.policies.from_callable(lambda obs: rng.uniform(-1, 1, (len(obs), 2)), "random")
    seeds = np.arange(K)
    t0 = time.perf_counter()
    rollout(env, policy, seeds, T)
    rollout_rate = K * T / (time.perf_counter() - t0)

    model = mujoco.MjModel.from_xml_string(p.xml())
    data = mujoco.MjData(model)
    n = 20_000
    t0 = time.perf_counter()
    for i in range(n):
        data.ctrl[:] = (0.3, -0.2) if i % 10 < 5 else (-0.3, 0.2)
        mujoco.mj_step(model, data)
    raw = n / (time.perf_counter() - t0) / p.frame_skip  # in env steps

    scalar = cp.envs.PusherEnv(action_noise=(0.0, 0.2))
    scalar.reset(seed=0)
    a = np.zeros(2, np.float32)
    t0 = time.perf_counter()
    for _ in range(2000):
        scalar.step(a)
    scalar_rate = 2000 / (time.perf_counter() - t0)

    print(f"episodes {K} x {T} steps, {torch.get_num_threads()} torch threads")
    print(f"collect (random actions, batched twin): {collect_rate:12,.0f} env steps/s")
    print(f"rollout (policy in the loop, batched):  {rollout_rate:12,.0f} env steps/s")
    print(f"raw mj_step loop, one MjData:           {raw:12,.0f} env steps/s")
    print(f"scalar PusherEnv.step loop:             {scalar_rate:12,.0f} env steps/s")
    print(
        json.dumps(
            {
                "collect_steps_per_s": round(collect_rate),
                "rollout_steps_per_s": round(rollout_rate),
                "raw_mj_step_env_steps_per_s": round(raw),
                "scalar_env_steps_per_s": round(scalar_rate),
            }
        )
    )


if __name__ == "__main__":
    main()
