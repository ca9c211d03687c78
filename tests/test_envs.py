"""The env backends agree: gymnasium's envs and EnvPool's, behind ``PopulationEnv``.

Where the state can be set (CartPole, MountainCar, Acrobot), both step from the same state with the same actions;
where it cannot (start-state draws differ; LunarLander's Box2D world), random-policy episodes are compared as
distributions (Kolmogorov-Smirnov) and a small grid's stability metrics with Welch's t-test.
"""

from __future__ import annotations

import time
import warnings

import gymnasium as gym
import numpy as np
import pytest
from mlflow.tracking import MlflowClient
from scipy.stats import ks_2samp, ttest_ind

from src.analysis.metrics import clip_to_bounds, convergence_stability
from src.config import ConfigError
from src.engine import rng
from src.engine.envs import (
    EnvPoolEnvs,
    GymnasiumEnvs,
    check_env,
    envpool_seeds,
    population_env,
    resolve_env_backend,
)
from src.engine.loop import train_population
from src.engine.native import kernel_random_bits
from src.engine.spec import AgentSpec, SharedSpec
from src.train import train
from tests.conftest import TINY, nothing_tracked

BACKENDS = {"gymnasium": GymnasiumEnvs, "envpool": EnvPoolEnvs}
SETTABLE = ("CartPole-v1", "MountainCar-v0", "Acrobot-v1")


def gymnasium_state(env_id: str, obs: np.ndarray) -> np.ndarray:
    """The state of gymnasium's env whose observation is ``obs`` (Acrobot observes cos and sin of its angles)."""
    o = obs.astype(np.float64)
    if env_id == "Acrobot-v1":
        return np.array([np.arctan2(o[1], o[0]), np.arctan2(o[3], o[2]), o[4], o[5]])
    return o


@pytest.mark.parametrize("env_id", SETTABLE)
def test_envpool_steps_as_gymnasium_from_the_same_state(env_id):
    """Gymnasium's env set to each EnvPool env's start state, then both stepped with the same random actions
    until the episode ends: next states within float32 rounding, rewards and terminations equal."""
    seeds = np.arange(6, dtype=np.uint64)
    pool = EnvPoolEnvs(env_id, seeds, max_episode_steps=150)
    obs = pool.reset()
    references = [gym.make(env_id, max_episode_steps=150) for _ in seeds]
    for reference, start in zip(references, obs, strict=True):
        reference.reset(seed=0)
        reference.unwrapped.state = gymnasium_state(env_id, start)
    running, steps = np.ones(len(seeds), dtype=np.bool_), 0
    actions = np.random.default_rng(1).integers(0, check_env(env_id)[1], (150, len(seeds)))
    for t in range(150):
        obs, reward, terminated, truncated = pool.step(actions[t], np.zeros(len(seeds), dtype=np.bool_))
        for i in np.flatnonzero(running):
            expected, r, term, trunc, _ = references[i].step(int(actions[t, i]))
            np.testing.assert_allclose(obs[i], expected, rtol=0, atol=1e-6)
            assert (reward[i], terminated[i], truncated[i]) == (r, term, trunc), (t, i)
            running[i] &= not (term or trunc)
            steps += 1
    assert steps > 150 and not running.any()


def play(env, actions: np.ndarray) -> list[tuple]:
    """Step ``env`` with ``actions`` ([steps, agents]), the loop's way: agent 0's (obs, reward, terminated,
    truncated) per step."""
    out, reset_step = [], np.zeros(actions.shape[1], dtype=np.bool_)
    for action in actions:
        obs, reward, terminated, truncated = env.step(action, reset_step)
        out.append((obs[0], reward[0], terminated[0], truncated[0]))
        reset_step = terminated | truncated
    return out


@pytest.mark.parametrize("backend", BACKENDS)
def test_an_episode_ending_on_the_limits_step_is_terminated_and_truncated(backend):
    """As gymnasium's time limit reports it (EnvPool's own limit would say truncated only); a step before, it is
    truncated only, and the step after either is a reset step: a start state, reward 0, neither flag."""
    seeds, actions = np.array([11], dtype=np.uint64), np.zeros((40, 1), dtype=np.int64)  # always push left: it falls
    free = BACKENDS[backend]("CartPole-v1", seeds, max_episode_steps=500)
    free.reset()
    length = next(t for t, (_, _, term, _) in enumerate(play(free, actions)) if term) + 1
    for limit, flags in ((length, (True, True)), (length - 1, (False, True))):
        env = BACKENDS[backend]("CartPole-v1", seeds, max_episode_steps=limit)
        env.reset()
        steps = play(env, actions[: limit + 1])
        assert [(s[2], s[3]) for s in steps[: limit - 1]] == [(False, False)] * (limit - 1)
        assert (steps[limit - 1][2], steps[limit - 1][3]) == flags
        start, reward, *flags_after = steps[limit]
        assert reward == 0 and flags_after == [False, False] and np.abs(start).max() <= 0.05


@pytest.mark.parametrize("env_id", ["Acrobot-v1", "MountainCar-v0"])
def test_envpool_episodes_never_pass_the_limit_and_restart_it(env_id):
    env = EnvPoolEnvs(env_id, np.arange(3, dtype=np.uint64), max_episode_steps=7)
    env.reset()
    steps = play(env, np.zeros((30, 3), dtype=np.int64))
    ends = [t for t, (_, _, term, trunc) in enumerate(steps) if term or trunc]
    assert ends == [6, 14, 22] and all(steps[t + 1][1] == 0 for t in ends)  # 7 steps, then a reset step


def test_envpool_episodes_depend_only_on_the_agents_seed():
    """Agent i is EnvPool env i, seeded from its own seed's ENV stream (the kernels' draw gives the same seed)."""
    seeds = np.array([3, 2**63 + 5, 3], dtype=np.uint64)
    np.testing.assert_array_equal(envpool_seeds(seeds, kernel_random_bits), envpool_seeds(seeds, rng.random_bits))
    together, alone = EnvPoolEnvs("Acrobot-v1", seeds), EnvPoolEnvs("Acrobot-v1", seeds[1:2])
    first = together.reset()
    np.testing.assert_array_equal(first[1:2], alone.reset())
    np.testing.assert_array_equal(first[0], first[2])  # one seed, one env
    assert not np.array_equal(first[0], first[1])
    actions = np.random.default_rng(0).integers(0, 3, (600, 3))
    reset_step, reset_alone = np.zeros(3, dtype=np.bool_), np.zeros(1, dtype=np.bool_)
    for a in actions:  # past the 500-step limit, so through a reset
        a[2] = a[0]
        obs, _, term, trunc = together.step(a, reset_step)
        obs_alone, _, term_alone, trunc_alone = alone.step(a[1:2], reset_alone)
        np.testing.assert_array_equal(obs[1:2], obs_alone)
        np.testing.assert_array_equal(obs[0], obs[2])
        reset_step, reset_alone = term | trunc, term_alone | trunc_alone


def test_envpool_steps_only_the_running_agents_envs_and_theirs_alike():
    """The loop passes the agents still running: a finished agent's env stops, the others step as before."""
    seeds = np.arange(4, dtype=np.uint64)
    every, some = EnvPoolEnvs("MountainCar-v0", seeds, 50), EnvPoolEnvs("MountainCar-v0", seeds, 50)
    every.reset(), some.reset()
    running, reset_all, reset_some = np.array([0, 2]), np.zeros(4, dtype=np.bool_), np.zeros(4, dtype=np.bool_)
    for a in np.random.default_rng(0).integers(0, 3, (120, 4)):  # through two resets
        out_all, out_some = every.step(a, reset_all), some.step(a, reset_some, running)
        for x, y in zip(out_all, out_some, strict=True):
            np.testing.assert_array_equal(x[running], y[running])
        assert not out_some[3][[1, 3]].any()  # the others neither step nor end
        reset_all, reset_some = out_all[2] | out_all[3], out_some[2] | out_some[3]
    np.testing.assert_array_equal(some.elapsed[[1, 3]], [0, 0])


def test_auto_is_cartpoles_own_path_else_envpool_where_it_has_the_env():
    assert resolve_env_backend("auto", "CartPole-v0")[0] == "gymnasium"
    for env_id in ("Acrobot-v1", "MountainCar-v0", "LunarLander-v3"):
        assert resolve_env_backend("auto", env_id)[0] == "envpool"
    assert resolve_env_backend("auto", "TestRanged-v0") == ("gymnasium", "EnvPool has no TestRanged-v0")
    assert resolve_env_backend("envpool", "CartPole-v0") == ("envpool", "")
    with pytest.raises(ValueError, match="unknown environment"):
        resolve_env_backend("auto", "NoSuchEnv-v9")
    with pytest.raises(ValueError, match="env backend must be one of"):
        population_env("jax", "CartPole-v0", np.zeros(1, dtype=np.uint64))


def test_an_env_backend_that_cannot_run_stops_before_any_run(make_cfg, tracking_uri):
    with pytest.raises(ConfigError, match=r"env.backend must be 'auto' or 'gymnasium' or 'envpool', got 'jax'"):
        train(make_cfg(*TINY, "env.backend=jax"))
    with pytest.raises(ConfigError, match=r"env.backend: EnvPool has no TestRanged-v0; use env.backend=gymnasium"):
        train(make_cfg(*TINY, "env.id=TestRanged-v0", "env.backend=envpool"))
    assert nothing_tracked(tracking_uri)
    run = train(make_cfg(*TINY, "env.id=TestRanged-v0"))  # auto: gymnasium, named in the params
    assert MlflowClient(tracking_uri).get_run(run.run_id).data.params["env.backend"] == "gymnasium"


# ---- distributions, where the state cannot be set ----


def random_play(backend: str, env_id: str, agents: int, episodes: int) -> dict[str, np.ndarray]:
    """Uniformly random actions for ``episodes`` episodes of each of ``agents`` envs: returns, lengths and the
    first observation of each episode."""
    env = population_env(backend, env_id, np.arange(agents, dtype=np.uint64) + 1000)
    obs, n_actions = env.reset(), check_env(env_id)[1]
    draw = np.random.default_rng(7)
    starts, returns, lengths = [obs], [], []
    ret, length = np.zeros(agents), np.zeros(agents)
    reset_step, finished = np.zeros(agents, dtype=np.bool_), np.zeros(agents, dtype=np.int64)
    while finished.min() < episodes:
        obs, reward, terminated, truncated = env.step(draw.integers(0, n_actions, agents), reset_step)
        if reset_step.any():
            starts.append(obs[reset_step & (finished < episodes)])
        ret, length = ret + reward, length + ~reset_step
        done = ~reset_step & (terminated | truncated)
        counted = done & (finished < episodes)
        returns.append(ret[counted]), lengths.append(length[counted])
        ret[done], length[done], finished = 0, 0, finished + done
        reset_step = done
    env.close()
    return {"return": np.concatenate(returns), "length": np.concatenate(lengths), "start": np.concatenate(starts)}


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["CartPole-v1", "Acrobot-v1", "MountainCar-v0", "LunarLander-v3"])
def test_random_play_has_the_same_distributions_on_both_backends(env_id):
    """300 random-policy episodes per backend: KS tests on returns, lengths and each start-state coordinate,
    Bonferroni-corrected at 1 %."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # Box2D's swig types
        played = {backend: random_play(backend, env_id, 150, 2) for backend in BACKENDS}
    a, b = played["gymnasium"], played["envpool"]
    p_values = {name: ks_2samp(a[name], b[name]).pvalue for name in ("return", "length")}
    p_values |= {f"start[{k}]": ks_2samp(a["start"][:, k], b["start"][:, k]).pvalue for k in range(a["start"].shape[1])}
    print(f"\n{env_id}: KS p-values {p_values}; mean return {a['return'].mean():.1f} vs {b['return'].mean():.1f}")
    assert len(a["return"]) == len(b["return"]) == 300
    assert min(p_values.values()) > 0.01 / len(p_values), p_values


@pytest.mark.slow
@pytest.mark.parametrize(
    "env_id, bounds, episodes",
    [("CartPole-v0", (0, 200), 30), ("Acrobot-v1", (-500, 0), 10), ("LunarLander-v3", (-1000, 350), 20)],
)
def test_a_small_grid_trains_alike_on_both_backends(env_id, bounds, episodes):
    """20 seeds x minibatch 10 and 150: Welch's t-test on convergence stability (eqs. 4-6, on returns clipped to
    the bounds, as runs compute it) and mean return per seed. MountainCar is left out: no agent reaches the flag
    in so few episodes, so every return is -200."""
    agents = [AgentSpec(seed=s, capacity=200, batch_size=b) for b in (10, 150) for s in range(20)]
    results, seconds = {}, {}
    for backend in BACKENDS:
        start = time.perf_counter()
        results[backend] = train_population(SharedSpec(env_id=env_id, env_backend=backend, episodes=episodes), agents)
        seconds[backend] = time.perf_counter() - start
    p_values = {}
    metrics = {
        "s_conv": lambda r: convergence_stability(clip_to_bounds(r.episode_return, *bounds)[0], *bounds),
        "mean": lambda r: r.episode_return.mean(),
    }
    for k, batch in enumerate((10, 150)):
        for name, metric in metrics.items():
            a, b = ([metric(r) for r in results[backend][20 * k : 20 * (k + 1)]] for backend in BACKENDS)
            p_values[batch, name] = ttest_ind(a, b, equal_var=False).pvalue
    print(f"\n{env_id}: wall times {seconds}; Welch p-values {p_values}")
    assert all(p > 0.01 for p in p_values.values()), p_values
