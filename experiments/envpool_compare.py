"""envpool's C++ MuJoCo envs against gymnasium's v5 envs (issue 31): do their dynamics match,
and how fast is each on one core?

Dynamics. For each env, envpool (one env) is reset; gymnasium's env is put in the same
physics state (qpos from the observation and the info's positions, qvel from the observation)
and both take the same uniform random actions. Two errors, in the observation's max-abs
entry:

- ``one_step``: each step starts gymnasium from envpool's state of the step before (so it
  measures the models and the integrator, not chaos); the median and max over the steps;
- ``open_loop``: both run on their own from the shared start: the error after 1, 10, 100
  and 1000 steps (or at the first termination of either);

plus the largest reward difference in the one-step comparison and whether the two agreed on
termination at every step. Steps where a velocity is clipped in the observation (Hopper,
Walker2d: |qvel| > 10) cannot be re-synchronised and are skipped in the one-step statistics.

Speed, one core, no policy: steps/s of gymnasium's MuJoCo (``mujoco.mj_step`` × frame_skip on
the env's own model: the raw rate of ``bges-bench service``), of envpool with one env, and of
envpool stepping ``--batch`` envs in lockstep on one thread (steps of all envs per second).

Needs envpool (``pip install envpool``; not a bges dependency). Usage:
    python experiments/envpool_compare.py [--out results/envpool_compare.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ENVS = {
    # env: (qpos entries left out of the observation, whether qvel is clipped to ±10 there)
    "Swimmer-v5": (2, False),
    "HalfCheetah-v5": (1, False),
    "Hopper-v5": (1, True),
    "Walker2d-v5": (1, True),
}
MARKS = (1, 10, 100, 1000)


def _sync(env, obs: np.ndarray, info: dict, skip: int) -> None:
    """Put gymnasium's unwrapped MuJoCo env in the state envpool's observation shows."""
    import mujoco

    data, model = env.data, env.model
    nq = model.nq
    positions = [info["x_position"]] + ([info["y_position"]] if skip == 2 else [])
    data.qpos[:] = np.concatenate([np.ravel(positions), obs[: nq - skip]])
    data.qvel[:] = obs[nq - skip :]
    mujoco.mj_forward(model, data)


def _info(info: dict) -> dict:
    return {k: np.asarray(v)[0] for k, v in info.items() if k in ("x_position", "y_position")}


def compare(env_id: str, steps: int, seed: int) -> dict:
    import envpool
    import gymnasium as gym

    skip, clipped = ENVS[env_id]
    pool = envpool.make_gymnasium(env_id, num_envs=1, seed=seed)
    ref = gym.make(env_id).unwrapped
    ref.reset(seed=seed)
    rng = np.random.default_rng(seed)
    low, high = ref.action_space.low, ref.action_space.high
    actions = rng.uniform(low, high, size=(steps, low.size))

    # one step from envpool's own state, each step
    obs, info = pool.reset()
    one_step, reward_diff, agree, skipped = [], 0.0, True, 0
    for t in range(steps):
        state_ok = not (clipped and np.any(np.abs(obs[0, ref.model.nq - skip :]) >= 10.0))
        if state_ok:
            _sync(ref, obs[0], _info(info), skip)
        obs, reward, term, trunc, info = pool.step(actions[t][None])
        if state_ok:
            o, r, te, _, _ = ref.step(actions[t])
            one_step.append(float(np.max(np.abs(o - obs[0]))))
            reward_diff = max(reward_diff, abs(float(r) - float(reward[0])))
            agree = agree and bool(te) == bool(term[0])
        else:
            skipped += 1
        if term[0] or trunc[0]:
            obs, info = pool.reset()

    # open loop from one shared start
    pool = envpool.make_gymnasium(env_id, num_envs=1, seed=seed + 1)
    obs, info = pool.reset()
    _sync(ref, obs[0], _info(info), skip)
    open_loop = {}
    for t in range(steps):
        obs, _, term, trunc, info = pool.step(actions[t][None])
        o, _, te, _, _ = ref.step(actions[t])
        err = float(np.max(np.abs(o - obs[0])))
        if t + 1 in MARKS:
            open_loop[str(t + 1)] = err
        if term[0] or te or trunc[0]:
            open_loop[f"end at {t + 1}"] = err
            break
    return {
        "env": env_id,
        "one_step_median": float(np.median(one_step)),
        "one_step_max": float(np.max(one_step)),
        "one_step_skipped": skipped,
        "max_reward_diff": reward_diff,
        "termination_agrees": agree,
        "open_loop": open_loop,
    }


def speed(env_id: str, batch: int, seconds: float) -> dict:
    import envpool
    import gymnasium as gym
    import mujoco

    ref = gym.make(env_id).unwrapped
    ref.reset(seed=0)
    model, data, skip = ref.model, ref.data, ref.frame_skip
    nu = model.nu
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, size=(1024, nu))

    def rate(step_once, per_call: int) -> float:
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            for k in range(100):
                step_once(k)
            n += 100 * per_call
        return n / (time.perf_counter() - start)

    def raw(k: int) -> None:
        data.ctrl[:] = acts[k % 1024]
        mujoco.mj_step(model, data, nstep=skip)

    one = envpool.make_gymnasium(env_id, num_envs=1, num_threads=1, seed=0)
    one.reset()
    many = envpool.make_gymnasium(env_id, num_envs=batch, num_threads=1, seed=0)
    many.reset()
    batch_acts = rng.uniform(-1, 1, size=(16, batch, nu))
    out = {}
    for round_ in range(2):
        out[f"raw_mujoco_{round_}"] = rate(raw, 1)
        out[f"envpool_1_{round_}"] = rate(lambda k: one.step(acts[k % 1024][None]), 1)
        out[f"envpool_{batch}_{round_}"] = rate(lambda k: many.step(batch_acts[k % 16]), batch)
    return {"env": env_id, "batch": batch, **out}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--out", type=Path, default=Path("results/envpool_compare.json"))
    args = parser.parse_args(argv)
    try:
        import envpool
    except ImportError:
        print(
            "envpool_compare: error: envpool is not installed (pip install envpool)",
            file=sys.stderr,
        )
        return 2
    import mujoco

    rows = {
        "envpool": envpool.__version__,
        "mujoco": mujoco.__version__,
        "dynamics": [],
        "speed": [],
    }
    for env_id in ENVS:
        rows["dynamics"].append(compare(env_id, args.steps, args.seed))
        print(json.dumps(rows["dynamics"][-1]), flush=True)
    for env_id in ("Swimmer-v5", "Hopper-v5"):
        rows["speed"].append(speed(env_id, args.batch, args.seconds))
        print(json.dumps(rows["speed"][-1]), flush=True)
    args.out.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
