"""JaxMARL MPE simple_spread_v3 under jax.vmap, driven one round at a time over stdin/stdout.

Run by bench_vector.py with an interpreter that has ``jaxmarl`` (it conflicts with this
project's pins, so it usually lives in its own venv: see benchmarks/README.md). It imports
neither uavtrack nor torch. Protocol, one JSON object a line:

    -> {"cmd": "info"}                          <- {"jax": ..., "jaxmarl": ..., "devices": [...]}
    -> {"cmd": "run", "num_envs": B, "steps": K} <- {"seconds": s, "env_steps": B*K, "n_agents": 3}
    -> {"cmd": "quit"}

The first ``run`` of a (B, K) pair compiles (and is the caller's warm-up); the env state
carries over between rounds, so the envs auto-reset at their 25-step horizon as usual.
Actions are sampled before the clock starts (uniform in the Box(0, 1, (5,)) of each agent).
"""

from __future__ import annotations

import contextlib
import json
import sys
import time


def main() -> None:
    with contextlib.redirect_stdout(sys.stderr):  # jaxmarl prints on import; stdout is the protocol
        import jax
        import jaxmarl
        from jaxmarl.environments.mpe.default_params import CONTINUOUS_ACT

    env = jaxmarl.make("MPE_simple_spread_v3", action_type=CONTINUOUS_ACT)
    agents = list(env.agents)
    adim = env.action_space(agents[0]).shape[0]
    compiled: dict = {}
    states: dict = {}

    def build(B: int, K: int):
        vstep = jax.vmap(env.step)

        def rollout(key, state, acts):  # acts (K, A, B, adim)
            def body(carry, xs):
                st, k = carry
                (a,) = xs
                k, sub = jax.random.split(k)
                _, st, rew, _, _ = vstep(jax.random.split(sub, B), st, {ag: a[i] for i, ag in enumerate(agents)})
                return (st, k), rew[agents[0]].sum()

            (state, key), r = jax.lax.scan(body, (state, key), (acts,))
            return state, r.sum()

        return jax.jit(rollout)

    out = sys.stdout
    for line in sys.stdin:
        msg = json.loads(line)
        if msg["cmd"] == "quit":
            break
        if msg["cmd"] == "info":
            reply = {
                "jax": jax.__version__,
                "jaxmarl": getattr(jaxmarl, "__version__", None),
                "devices": [str(d) for d in jax.devices()],
                "n_agents": len(agents),
            }
        else:
            B, K = int(msg["num_envs"]), int(msg["steps"])
            if B not in states:
                _, states[B] = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), B))
            if (B, K) not in compiled:
                compiled[(B, K)] = build(B, K)
            seed = msg.get("seed", 0)
            acts = jax.random.uniform(jax.random.PRNGKey(seed + 1), (K, len(agents), B, adim))
            acts.block_until_ready()
            t0 = time.perf_counter()
            states[B], r = compiled[(B, K)](jax.random.PRNGKey(seed), states[B], acts)
            r.block_until_ready()
            jax.block_until_ready(states[B])
            dt = time.perf_counter() - t0
            reply = {"seconds": dt, "env_steps": B * K, "n_agents": len(agents)}
        out.write(json.dumps(reply) + "\n")
        out.flush()


if __name__ == "__main__":
    main()
