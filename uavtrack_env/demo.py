"""A seeded rollout that saves a trajectory picture and prints the tracking error.

    python -m uavtrack_env.demo --scenario paper-2uav --seed 0 --out out/demo

The UAVs fly straight at the estimated target (pursuit), reading only the team picture.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import uavtrack_env
from uavtrack_env.models.kinematics import turn_fraction_for_heading


def pursuit_actions(env, infos) -> dict:
    """Head every UAV at the estimated target, at cruise speed."""
    sc = env.scenario
    team = next(iter(infos.values()))["team"]
    s = team["uav_states"]
    i, j = env.world.model.pos_idx
    est = team["estimate"][[i, j]]
    psi_cmd = np.arctan2(est[1] - s[:, 1], est[0] - s[:, 0])
    turn = turn_fraction_for_heading(psi_cmd, s[:, 2], sc.dt, sc.omega_max)
    speed = 2.0 * (sc.v_cruise - sc.v_min) / (sc.v_max - sc.v_min) - 1.0
    return {a: np.array([turn[k], speed], dtype=np.float32) for k, a in enumerate(env.agents)}


def main(argv=None) -> None:
    """Run one episode and write ``trajectory.png`` into ``--out``."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="paper-2uav", choices=uavtrack_env.scenarios.names())
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/demo")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = uavtrack_env.parallel_env(args.scenario, render_mode="rgb_array")
    obs, infos = env.reset(seed=args.seed)
    errors, t0 = [], time.perf_counter()
    while env.agents:
        obs, rew, term, trunc, infos = env.step(pursuit_actions(env, infos))
        info = next(iter(infos.values()))
        i, j = env.world.model.pos_idx
        est, true = info["team"]["estimate"], info["truth"]["target"]
        errors.append(np.hypot(est[i] - true[i], est[j] - true[j]))
    wall = time.perf_counter() - t0
    img = env.render()
    import matplotlib.pyplot as plt

    plt.imsave(out / "trajectory.png", img)
    errors = np.asarray(errors)
    print(f"{args.scenario}, seed {args.seed}, pursuit: {len(errors)} steps in {wall:.2f} s")
    print(f"position error: mean {errors.mean():.2f} m, final {errors[-1]:.2f} m")
    print(f"picture: {out / 'trajectory.png'}")


if __name__ == "__main__":
    main()
