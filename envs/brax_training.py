"""Brax training wrappers for the LEEVLA envs: brax's own, except the auto-reset (docs/ENVS.md).

    import envs.brax_training   # registers the tasks with brax (as does `import envs.env`)
    from brax.training.agents.ppo import train as ppo
    env = brax.envs.get_environment("leevla_goal_open_the_drawer", observation="state")
    ppo.train(env, ..., wrap_env_fn=envs.brax_training.wrap_for_training)

`wrap_for_training` = brax's `VmapWrapper` and `EpisodeWrapper`, then `FreshResetWrapper`
instead of brax's `AutoResetWrapper`. brax's restores the first state's `pipeline_state` and
`obs` where an episode ended and keeps `info`: every later episode of a slot would start from
that slot's first initial state, and our env's latched `info` (success, divergence, step count,
expert phase) would carry into the next episode, where a latched success pays reward 1 and ends
the episode at every step. `FreshResetWrapper` resets from a new key instead, the env's `info`
included.

brax 0.14.2 (the newest) still calls `jax.device_put_replicated` in `ppo.train`, which jax 0.10
removed (google/brax#671); `wrap_for_training` puts back an equivalent made of public jax APIs
when it is missing (`_device_put_replicated`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers.training import EpisodeWrapper, VmapWrapper

import envs


def _select(done: jax.Array, new, old):
    """Per env of the batch: `new` where done [B] is set, else `old` (pytrees of [B, ...])."""

    def pick(n, o):
        return jnp.where(jnp.reshape(done, done.shape + (1,) * (n.ndim - 1)), n, o)

    return jax.tree_util.tree_map(pick, new, old)


class FreshResetWrapper(Wrapper):
    """Auto-reset to a fresh initial state: where an episode ended, `pipeline_state`, `obs` and
    the unwrapped env's `info` entries become those of `env.unwrapped.reset(key)`, key split from
    `info["reset_key"]` (one new key per env and step). Sits on a batched env (`VmapWrapper`, with
    brax's `EpisodeWrapper` between, as `wrap_for_training` builds it): rng and states carry a
    leading batch axis. The returned state of the ending step keeps `done` (and the reward, metrics
    and the wrappers' own `info`) of that step, with the new episode's obs, as brax's does."""

    def reset(self, rng: jax.Array) -> State:
        keys = jax.vmap(jax.random.split)(rng)  # [B, 2, 2]
        state = self.env.reset(keys[:, 1])
        return state.replace(info={**state.info, "reset_key": keys[:, 0]})

    def step(self, state: State, action: jax.Array) -> State:
        info = dict(state.info)
        if (
            "steps" in info
        ):  # EpisodeWrapper's counter restarts with the episode (brax's does this too)
            info["steps"] = jnp.where(state.done > 0, jnp.zeros_like(info["steps"]), info["steps"])
        state = self.env.step(state.replace(done=jnp.zeros_like(state.done), info=info), action)
        keys = jax.vmap(jax.random.split)(state.info["reset_key"])
        state = state.replace(info={**state.info, "reset_key": keys[:, 0]})
        done = state.done > 0

        def reset_ended() -> State:
            new = jax.vmap(self.env.unwrapped.reset)(keys[:, 1])
            env_info = {k: _select(done, v, state.info[k]) for k, v in new.info.items()}
            return state.replace(
                pipeline_state=_select(done, new.pipeline_state, state.pipeline_state),
                obs=_select(done, new.obs, state.obs),
                info={**state.info, **env_info},
            )

        # A real branch outside vmap: steps where no episode ended skip the reset.
        return jax.lax.cond(jnp.any(done), reset_ended, lambda: state)


def _device_put_replicated(x, devices):
    """`jax.device_put_replicated` from public APIs: every leaf of `x` stacked len(devices) times
    along a new leading axis, one slice on each device (the layout `jax.pmap` takes)."""
    devices = list(devices)
    sharding = jax.sharding.NamedSharding(
        jax.sharding.Mesh(np.array(devices), ("replica",)), jax.sharding.PartitionSpec("replica")
    )
    return jax.tree_util.tree_map(
        lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * len(devices)), sharding), x
    )


def _restore_device_put_replicated() -> None:
    if not hasattr(jax, "device_put_replicated"):  # removed in jax 0.10, still used by brax 0.14.2
        jax.device_put_replicated = _device_put_replicated


def wrap_for_training(
    env: Env, episode_length: int = 1000, action_repeat: int = 1, randomization_fn=None
) -> Wrapper:
    """brax's `envs.training.wrap` with `FreshResetWrapper` (module docstring); the signature of
    `ppo.train(wrap_env_fn=...)`. Also restores `jax.device_put_replicated` for brax's trainers
    where jax no longer has it (module docstring)."""
    if randomization_fn is not None:
        raise ValueError(
            "randomization_fn: domain randomization edits a brax System; the LEEVLA envs "
            "have none (their physics is an mjx.Model)"
        )
    if int(episode_length) < 1 or int(action_repeat) < 1:
        raise ValueError(
            f"episode_length and action_repeat must be >= 1, got {episode_length}, {action_repeat}"
        )
    _restore_device_put_replicated()
    return FreshResetWrapper(
        EpisodeWrapper(VmapWrapper(env), int(episode_length), int(action_repeat))
    )


envs.register_brax_envs()
