"""The LEEVLA envs as brax Envs (issue 20, req. 1; docs/ENVS.md, "Brax").

Default suite: the registry, our `State` as a brax `State`, and the wrapper chain of
`wrap_for_training` (brax's own `VmapWrapper` + `EpisodeWrapper` under our `FreshResetWrapper`)
on a small pure-JAX brax Env with the goal env's done rule and info layout: shapes, done and
truncation flags, the step counters, the fresh reset. The goal scene's own reset and step are
tests/test_envs.py's. LEEVLA_SLOW_TESTS=1 adds the same chain on a compiled goal task (state
observation, 2 envs), the wrapped step vs a separately compiled `vmap(env.step)` and a short
brax PPO run (each compiles the MJX step again: about a minute on this CPU).
"""

import os

import brax.envs
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env as BraxEnv
from brax.envs.base import State as BraxState

import envs
from envs import brax_training
from envs.env import State

TASK = "press_the_button"
B, L = 2, 3  # envs, EpisodeWrapper episode_length
ENV_INFO = ("success", "diverged", "step_count", "phase", "phase_t", "phase_ref")  # Env.reset_with
slow = pytest.mark.skipif(
    not os.environ.get("LEEVLA_SLOW_TESTS"),
    reason="compiles the MJX step again (about a minute); set LEEVLA_SLOW_TESTS=1",
)


@pytest.fixture(scope="module")
def env():
    return brax.envs.get_environment(envs.brax_name(TASK), observation="state")


def test_every_task_is_registered_with_brax(env):
    names = envs.register_brax_envs()
    assert len(names) == len(set(names)) == sum(len(v) for v in envs.SUITES.values())
    assert envs.brax_name(TASK) == "leevla_goal_press_the_button"
    assert "leevla_long_open_the_drawer_and_press_the_button" in names
    assert isinstance(env, BraxEnv) and env.name == TASK and env.backend == "mjx"
    assert env.action_size == 7 and env.observation_size == 8 + 23  # proprio + 2 joints + 3 x 7
    pixels = brax.envs.get_environment(envs.brax_name(TASK), image_size=16)
    assert pixels.observation_size == {
        "agentview_rgb": (16, 16, 3),
        "eye_in_hand_rgb": (16, 16, 3),
        "proprio": (8,),
    }
    with pytest.raises(ValueError, match="observation must be one of"):
        envs.make(TASK, observation="depth")
    with pytest.raises(ValueError, match="unknown task 'no_such_task'"):
        envs.brax_name("no_such_task")
    with pytest.raises(ValueError, match="randomization_fn"):
        brax_training.wrap_for_training(env, episode_length=5, randomization_fn=lambda s: (s, s))


def test_state_is_brax_state_with_a_data_alias():
    z = jnp.zeros(())
    s = State(jnp.ones(3), jnp.zeros(2), z, z, {}, {"success": jnp.array(False)})
    assert isinstance(s, BraxState) and s.data is s.pipeline_state
    r = s.replace(data=jnp.full(3, 2.0))
    assert type(r) is State and float(r.pipeline_state[0]) == 2.0 and float(s.data[0]) == 1.0
    assert float(s.replace(pipeline_state=jnp.zeros(3)).data[0]) == 0.0
    with pytest.raises(ValueError, match="not both"):
        s.replace(data=z, pipeline_state=z)
    leaves, tree = jax.tree_util.tree_flatten(s)
    assert type(jax.tree_util.tree_unflatten(tree, leaves)) is State and len(leaves) == 5


class CountingEnv(BraxEnv):
    """A brax Env with the goal env's episode rules and info layout and no physics: the
    pipeline state is a position drawn from the reset key that moves by the action's first
    entry; the episode ends (env's own done) at `max_steps`."""

    max_steps = 4

    def reset(self, rng):
        pos = jax.random.uniform(rng, (3,))
        info = {"success": jnp.array(False), "step_count": jnp.array(0, jnp.int32)}
        zero = jnp.zeros((), jnp.float32)
        return State(pos, pos * 2.0, zero, zero, {"success": zero}, info)

    def step(self, state, action):
        pos = state.pipeline_state + action[0]
        steps = state.info["step_count"] + 1
        done = (steps >= self.max_steps).astype(jnp.float32)
        info = {**state.info, "step_count": steps}
        zero = jnp.zeros((), jnp.float32)
        return State(pos, pos * 2.0, zero, done, {"success": zero}, info)

    observation_size = 3
    action_size = 7
    backend = "none"


def run_chain(env, max_steps: int, action: float):
    """reset + L steps of B envs through wrap_for_training(env, episode_length=L), every action
    entry `action`. Env 0 starts one step before `max_steps` (the env's own done at step 1), env
    1 runs into the EpisodeWrapper's episode_length (truncation at step L). -> (rng, states)."""
    wenv = brax_training.wrap_for_training(env, episode_length=L)
    rng = jax.random.split(jax.random.PRNGKey(3), B)
    s0 = jax.jit(wenv.reset)(rng)
    count = s0.info["step_count"].at[0].set(max_steps - 1)
    s0 = s0.replace(info={**s0.info, "step_count": count})
    step = jax.jit(wenv.step)
    states = [s0]
    for _ in range(L):
        states.append(step(states[-1], jnp.full((B, 7), action, jnp.float32)))
    return rng, jax.device_get(states)


@pytest.fixture(scope="module")
def toy_run():
    """The chain on 2 toy envs, actions 0.5 (run_chain)."""
    toy = CountingEnv()
    return (toy, *run_chain(toy, toy.max_steps, 0.5))


def test_wrapper_chain_done_truncation_and_counters(toy_run):
    """The flags and counters of brax's EpisodeWrapper under FreshResetWrapper (the goal-scene
    version is test_brax_wrappers_shapes_and_done_flags, LEEVLA_SLOW_TESTS=1)."""
    toy, rng, states = toy_run
    for s in states:
        assert isinstance(s, BraxState) and s.data is s.pipeline_state
        assert s.obs.shape == (B, 3) and s.reward.shape == s.done.shape == (B,)
        np.testing.assert_array_equal(s.obs, 2.0 * s.pipeline_state)
        np.testing.assert_array_equal(s.info["episode_done"], s.done)
    s0, s1, s2, s3 = states
    np.testing.assert_array_equal(s1.done, [1.0, 0.0])  # env 0: its own done, not truncated
    np.testing.assert_array_equal(s1.info["truncation"], [0.0, 0.0])
    np.testing.assert_array_equal(s1.info["step_count"], [0, 1])
    np.testing.assert_array_equal(s3.done, [0.0, 1.0])  # env 1: episode_length reached
    np.testing.assert_array_equal(s3.info["truncation"], [0.0, 1.0])
    np.testing.assert_array_equal(s2.info["steps"], [1.0, 2.0])
    np.testing.assert_array_equal(s2.info["step_count"], [1, 2])
    np.testing.assert_array_equal(s3.info["steps"], [2.0, 3.0])
    np.testing.assert_array_equal(s3.info["step_count"], [2, 0])
    # env 1 moved 0.5 a step for 2 steps and was not reset before step 3
    np.testing.assert_allclose(s2.pipeline_state[1], s0.pipeline_state[1] + 1.0, rtol=1e-6)


def test_wrapper_chain_resets_from_a_fresh_key(toy_run):
    """The ended env restarts from reset(key split from info["reset_key"]), its info included;
    the other env carries on (brax's AutoResetWrapper would restore the first state)."""
    toy, rng, states = toy_run
    s0, s1 = states[0], states[1]
    first = jax.random.split(rng[0])
    expected = jax.device_get(toy.reset(jax.random.split(first[0])[1]))
    np.testing.assert_array_equal(s1.pipeline_state[0], expected.pipeline_state)
    np.testing.assert_array_equal(s1.obs[0], expected.obs)
    for k in ("success", "step_count"):
        np.testing.assert_array_equal(s1.info[k][0], expected.info[k], err_msg=k)
    assert not np.array_equal(s1.pipeline_state[0], s0.pipeline_state[0])
    np.testing.assert_allclose(s1.pipeline_state[1], s0.pipeline_state[1] + 0.5, rtol=1e-6)
    assert not np.array_equal(s1.info["reset_key"], s0.info["reset_key"])


@pytest.fixture(scope="module")
def wrapped_run(env):
    """The chain on 2 goal envs, zero actions (run_chain): FreshResetWrapper(EpisodeWrapper(
    VmapWrapper(env), L))."""
    return run_chain(env, env.max_steps, 0.0)


@slow
def test_brax_wrappers_shapes_and_done_flags(env, wrapped_run):
    _, states = wrapped_run
    nq = env.mj_model.nq
    state_obs = jax.jit(jax.vmap(env.state_obs))
    for s in states:
        assert isinstance(s, BraxState) and s.data is s.pipeline_state
        assert s.obs.shape == (B, env.observation_size) and s.obs.dtype == np.float32
        assert s.pipeline_state.qpos.shape == (B, nq)
        assert s.reward.shape == s.done.shape == (B,) and s.done.dtype == np.float32
        np.testing.assert_array_equal(s.obs, state_obs(s.pipeline_state))
        np.testing.assert_array_equal(s.info["episode_done"], s.done)
    s1, s2, s3 = states[1:]
    # Step 1: env 0 reached max_steps (the env's own done, not a truncation) and was reset.
    np.testing.assert_array_equal(s1.done, [1.0, 0.0])
    np.testing.assert_array_equal(s1.info["truncation"], [0.0, 0.0])
    np.testing.assert_array_equal(s1.info["step_count"], [0, 1])  # env 0: its fresh episode's
    # Step 3: env 1 ran L steps (EpisodeWrapper: done and truncated); env 0 is 2 steps into the next.
    np.testing.assert_array_equal(s3.done, [0.0, 1.0])
    np.testing.assert_array_equal(s3.info["truncation"], [0.0, 1.0])
    # brax's counter (info["steps"]) and the env's (info["step_count"]) count the same steps.
    np.testing.assert_array_equal(s2.info["steps"], [1.0, 2.0])
    np.testing.assert_array_equal(s2.info["step_count"], [1, 2])
    np.testing.assert_array_equal(s3.info["steps"], [2.0, 3.0])
    np.testing.assert_array_equal(s3.info["step_count"], [2, 0])  # env 1 restarted
    assert not any(s.info["success"].any() or s.info["diverged"].any() for s in states)


@slow
def test_fresh_reset_replaces_physics_obs_and_env_info(env, wrapped_run):
    """The ended env restarts from reset(key split from info["reset_key"]), info included; the
    other env carries on."""
    rng, states = wrapped_run
    s0, s1 = states[0], states[1]
    first = jax.random.split(rng[0])
    expected = jax.device_get(jax.jit(env.reset)(jax.random.split(first[0])[1]))
    np.testing.assert_array_equal(s1.pipeline_state.qpos[0], expected.pipeline_state.qpos)
    np.testing.assert_array_equal(s1.obs[0], expected.obs)
    for k in ENV_INFO:
        np.testing.assert_array_equal(s1.info[k][0], expected.info[k], err_msg=k)
    assert not np.array_equal(s1.pipeline_state.qpos[0], s0.pipeline_state.qpos[0])  # fresh key
    assert s1.pipeline_state.time[0] == 0.0 and s1.pipeline_state.time[1] > 0.0
    assert not np.array_equal(s1.info["reset_key"], s0.info["reset_key"])


@slow
def test_wrapped_step_equals_own_step(env, wrapped_run):
    """Step 2 (no episode ends) through the brax wrapper chain and through `jax.vmap(env.step)`
    compiled on its own, from the same state: physics and obs agree to rounding (XLA compiles the
    step inside two different graphs; not necessarily bitwise, cf. docs/EVALUATION.md), reward,
    done and the env's info exactly."""
    _, states = wrapped_run
    own = jax.device_get(jax.jit(jax.vmap(env.step))(states[1], jnp.zeros((B, 7), jnp.float32)))
    w = states[2]
    close = dict(rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(w.pipeline_state.qpos, own.pipeline_state.qpos, **close)
    np.testing.assert_allclose(w.pipeline_state.qvel, own.pipeline_state.qvel, rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(w.obs, own.obs, **close)
    np.testing.assert_array_equal(w.reward, own.reward)
    np.testing.assert_array_equal(w.done, own.done)
    for k in ENV_INFO:
        if k == "phase_ref":  # positions (f32)
            np.testing.assert_allclose(w.info[k], own.info[k], **close)
        else:
            np.testing.assert_array_equal(w.info[k], own.info[k], err_msg=k)


@slow
def test_brax_ppo_trains_on_the_state_observation(env):
    """A few PPO iterations (brax.training.agents.ppo) through `wrap_for_training`: runs, counts
    its steps, returns finite metrics and a policy that acts."""
    import functools

    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    factory = functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=(16,),
        value_hidden_layer_sizes=(16,),
    )
    make_policy, params, metrics = ppo.train(
        env,
        num_timesteps=48,
        episode_length=8,
        num_envs=4,
        batch_size=4,
        num_minibatches=1,
        unroll_length=4,
        num_updates_per_batch=1,
        num_evals=1,
        run_evals=False,
        num_eval_envs=4,
        wrap_env_fn=brax_training.wrap_for_training,
        use_pmap_on_reset=False,
        max_devices_per_host=1,
        network_factory=factory,
        seed=0,
    )
    losses = {k: v for k, v in metrics.items() if k.startswith("training/") and "loss" in k}
    assert losses, sorted(metrics)
    assert all(np.isfinite(np.asarray(v)).all() for v in metrics.values()), metrics
    obs = jax.jit(env.reset)(jax.random.PRNGKey(0)).obs
    action, _ = make_policy(params, deterministic=True)(obs[None], jax.random.PRNGKey(1))
    assert action.shape == (1, 7) and np.all(np.abs(np.asarray(action)) <= 1.0)
