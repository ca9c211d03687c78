"""Double DQN (Witte, section 3 and 5.1) for a population of independent agents, trained in lockstep.

A single run is a population of one. Agent i's weights are row i of stacked tensors,
so one batched matmul serves every agent. All per-agent state (replay memory, Adam
moments and step counts, target network, episode counters, random streams) is kept
apart, so a member's curve does not depend on the others.

One lockstep step, for every agent still running:
  1. act with Boltzmann (softmax of Q / temperature) or epsilon-greedy exploration;
  2. step its env and store the transition (s, a, r, s', terminal) in its FIFO memory;
  3. if its memory has been filled, sample its minibatch uniformly, compute the
     Double DQN targets (eq. 3) with the weights before this step, and fit
     "one epoch" on them: ceil(batch / fit_batch_size) Adam steps, as Keras' fit does;
  4. at the end of an episode, record its return and every ``target_sync_episodes``
     episodes copy the online weights to the target network.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import signal
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import TypeVar

import numpy as np
import torch
from numpy.typing import NDArray

from src.envs import PopulationEnv, check_env
from src.rng import Stream, integers, random_bits, uniform

T = TypeVar("T")
R = TypeVar("R")


@dataclass(frozen=True)
class SharedSpec:
    """What every member of one population shares."""

    env_id: str = "CartPole-v0"
    hidden_sizes: tuple[int, ...] = (16, 16)
    episodes: int = 50
    exploration: str = "boltzmann"  # or "epsilon_greedy"
    sample_with_replacement: bool = True
    adam_betas: tuple[float, float] = (0.9, 0.999)
    adam_eps: float = 1e-7  # Keras' default


@dataclass(frozen=True)
class AgentSpec:
    """What may differ between members of one population."""

    seed: int = 0
    capacity: int = 500
    batch_size: int = 10
    fit_batch_size: int | None = 32  # None: one Adam step on the whole minibatch
    lr: float = 0.001
    gamma: float = 0.99
    target_sync_episodes: int = 10
    explore_start: float = 10.0  # temperature (Boltzmann) or epsilon
    explore_end: float = 0.1
    explore_schedule: str = "exponential"  # or "linear"
    truncation_as_terminal: bool = False

    @property
    def fit_steps(self) -> int:
        """Adam steps per environment step: Keras' fit splits the minibatch into chunks of fit_batch_size."""
        return 1 if self.fit_batch_size is None else math.ceil(self.batch_size / self.fit_batch_size)


@dataclass
class AgentResult:
    """Per-episode curves of one agent (index = episode - 1)."""

    episode_return: NDArray[np.float64]
    episode_length: NDArray[np.float64]
    loss: NDArray[np.float64]  # mean minibatch MSE of the episode's Adam steps
    exploration: NDArray[np.float64]  # temperature or epsilon of the episode
    mean_max_q: NDArray[np.float64]  # mean over the episode's states of max_a Q(s, a)
    grad_steps: NDArray[np.float64]  # Adam steps taken in the episode
    env_steps: int = 0  # all environment steps, memory prefill and reset steps included


CURVES = ("episode_return", "episode_length", "loss", "exploration", "mean_max_q", "grad_steps")


def exploration_schedule(spec: AgentSpec, episodes: int) -> NDArray[np.float64]:
    """Temperature (or epsilon) per episode, annealed from explore_start to explore_end."""
    fraction = np.arange(episodes) / max(episodes - 1, 1)
    start, end = spec.explore_start, spec.explore_end
    if spec.explore_schedule == "exponential":
        return start * (end / start) ** fraction
    return start + (end - start) * fraction


def layer_shapes(obs_size: int, hidden_sizes: Sequence[int], n_actions: int) -> list[tuple[int, int]]:
    sizes = [obs_size, *hidden_sizes, n_actions]
    return list(zip(sizes[:-1], sizes[1:], strict=True))


def glorot_init(seeds: NDArray[np.uint64], shapes: list[tuple[int, int]]) -> torch.Tensor:
    """Keras' defaults: glorot-uniform weights, zero biases; flat [agents, params], per layer W then b."""
    parts = []
    for layer, (fan_in, fan_out) in enumerate(shapes):
        limit = math.sqrt(6.0 / (fan_in + fan_out))
        parts.append((uniform(seeds, Stream.INIT, layer, fan_in * fan_out) * 2 - 1) * limit)
        parts.append(np.zeros((len(seeds), fan_out)))
    return torch.from_numpy(np.concatenate(parts, axis=1).astype(np.float32))


def unflatten(flat: torch.Tensor, shapes: list[tuple[int, int]]) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Views (W [n, in, out], b [n, 1, out]) into flat parameters [n, P]."""
    layers, offset = [], 0
    for fan_in, fan_out in shapes:
        w = flat[:, offset : offset + fan_in * fan_out].view(-1, fan_in, fan_out)
        offset += fan_in * fan_out
        b = flat[:, offset : offset + fan_out].view(-1, 1, fan_out)
        offset += fan_out
        layers.append((w, b))
    return layers


def q_values(layers: list[tuple[torch.Tensor, torch.Tensor]], x: torch.Tensor) -> torch.Tensor:
    """Q-network forward, [n, B, obs] -> [n, B, actions]: relu hidden layers, linear output."""
    for w, b in layers[:-1]:
        x = torch.baddbmm(b, x, w).relu_()
    w, b = layers[-1]
    return torch.baddbmm(b, x, w)


def mse_gradient(
    layers: list[tuple[torch.Tensor, torch.Tensor]],
    x: torch.Tensor,
    taken: torch.Tensor,
    targets: torch.Tensor,
    weights: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gradient [n, P] (layout of ``unflatten``) of L = sum_j w_j (Q(x_j, a_j) - y_j)^2, and L per agent.

    x [n, B, obs]; taken [n, B, actions] is one-hot in a_j; targets and weights are [n, B, 1].
    """
    inputs = [x]
    for w, b in layers[:-1]:
        inputs.append(torch.baddbmm(b, inputs[-1], w).relu_())
    w, b = layers[-1]
    error = (torch.baddbmm(b, inputs[-1], w) - targets) * taken
    delta = error * (2 * weights)
    loss = (error * delta).sum((1, 2)) / 2
    grads: list[torch.Tensor] = []
    for layer in reversed(range(len(layers))):
        grads += [delta.sum(1), torch.bmm(inputs[layer].transpose(1, 2), delta).flatten(1)]  # b, then W
        if layer:
            delta = torch.ops.aten.threshold_backward(
                torch.bmm(delta, layers[layer][0].transpose(1, 2)), inputs[layer], 0
            )
    return torch.cat(grads[::-1], dim=1), loss


def sample_slots(
    seeds: NDArray[np.uint64], step: int, capacity: NDArray[np.int64], size: int, with_replacement: bool
) -> NDArray[np.int64]:
    """Uniform minibatch slots [agents, size] of each agent's full memory; row i depends on seeds[i] and step only."""
    if with_replacement:
        return integers(random_bits(seeds, Stream.SAMPLE, step, size), capacity)
    c_max = int(capacity.max())
    keys = random_bits(seeds, Stream.SAMPLE, step, c_max).astype(np.int64)
    keys[np.arange(c_max)[None, :] >= capacity[:, None]] = 1 << 40  # slots beyond an agent's capacity sort last
    return np.argsort(keys, axis=1, kind="stable")[:, :size]


@dataclass
class _Members:
    """Per-agent state, row i = agent ``ids[i]``; rows are reordered and dropped together.

    Rows are kept in order: agents in a training episode first, those with more fit
    steps before those with fewer, so that the agents of fit step k are a prefix.
    The replay memory is not reordered: ``memory_row`` says where an agent's is.
    """

    ids: NDArray[np.int64]
    seeds: NDArray[np.uint64]
    params: torch.Tensor  # [n, P]
    twin: torch.Tensor  # [n, 2, P]: the online weights at the start of the step, the target network
    adam_m: torch.Tensor
    adam_v: torch.Tensor
    adam_t: NDArray[np.float64]
    lr: NDArray[np.float64]
    gamma: torch.Tensor  # [n, 1, 1]
    capacity: NDArray[np.int64]
    batch_size: NDArray[np.int64]
    fit_batch_size: NDArray[np.int64]
    fit_steps: NDArray[np.int64]
    sync_every: NDArray[np.int64]
    truncation_as_terminal: NDArray[np.bool_]
    schedule: NDArray[np.float64]  # [n, episodes]
    memory_row: NDArray[np.int64]
    write: NDArray[np.int64]  # next FIFO slot
    stored: NDArray[np.int64]
    learning: NDArray[np.bool_]  # memory filled and a training episode running
    episode: NDArray[np.int64]  # training episodes finished
    ep_return: NDArray[np.float64]
    ep_length: NDArray[np.float64]
    ep_loss: NDArray[np.float64]
    ep_max_q: NDArray[np.float64]
    ep_grad_steps: NDArray[np.float64]

    def take(self, rows: NDArray[np.int64]) -> None:
        index = torch.from_numpy(rows)
        for f in fields(self):
            value = getattr(self, f.name)
            setattr(self, f.name, value[index] if isinstance(value, torch.Tensor) else value[rows])

    def arrange(self) -> None:
        self.take(np.lexsort((-self.fit_steps, ~self.learning)))


@dataclass(frozen=True)
class _FitStep:
    """Fit step k of an env step: the first n agents (those with more than k chunks) fit their chunk k."""

    n: int
    sample_index: NDArray[np.int64]  # [n, width] into the flattened minibatch slots
    weight: NDArray[np.float32]  # [n, width]: Keras' MSE, 1 / (samples * actions) for valid samples, else 0
    has_samples: NDArray[np.bool_]
    layers: list[tuple[torch.Tensor, torch.Tensor]]  # views of params[:n]
    twin_layers: list[tuple[torch.Tensor, torch.Tensor]]  # views of twin[:n], agent-major
    params: torch.Tensor
    adam_m: torch.Tensor
    adam_v: torch.Tensor


def _fit_plan(
    m: _Members, n_learning: int, b_max: int, shapes: list[tuple[int, int]], n_actions: int
) -> list[_FitStep]:
    plan = []
    for k in range(int(m.fit_steps[:n_learning].max(initial=0))):
        n = int((m.fit_steps[:n_learning] > k).sum())
        chunk, batch = m.fit_batch_size[:n, None], m.batch_size[:n, None]
        offset = np.arange(int(chunk.max()))[None, :]
        position = k * chunk + offset
        valid = (offset < chunk) & (position < batch)
        count = valid.sum(1, keepdims=True)
        plan.append(
            _FitStep(
                n=n,
                sample_index=np.arange(n)[:, None] * b_max + np.minimum(position, batch - 1),
                weight=(valid / (np.maximum(count, 1) * n_actions)).astype(np.float32),
                has_samples=count[:, 0] > 0,
                layers=unflatten(m.params[:n], shapes),
                twin_layers=unflatten(m.twin[:n].view(2 * n, -1), shapes),
                params=m.params[:n],
                adam_m=m.adam_m[:n],
                adam_v=m.adam_v[:n],
            )
        )
    return plan


Progress = Callable[[int, int], None]  # (agents finished, agents in the population)
AgentDone = Callable[[int, AgentResult], None]  # (index in agents, its result), as soon as it has finished
StopEarly = Callable[[int, NDArray[np.float64]], bool]  # (index, returns so far) -> stop this agent now?


def train_population(
    shared: SharedSpec,
    agents: Sequence[AgentSpec],
    progress: Progress | None = None,
    on_agent_done: AgentDone | None = None,
    stop_early: StopEarly | None = None,
) -> list[AgentResult]:
    """Train every agent for ``shared.episodes`` episodes; the results are in the order of ``agents``.

    ``stop_early`` is asked at each of an agent's episode ends; an agent it stops (a pruned trial's)
    is dropped at once, and its curves are NaN after its last episode.
    """
    obs_size, n_actions = check_env(shared.env_id)
    shapes = layer_shapes(obs_size, shared.hidden_sizes, n_actions)
    n_total, episodes = len(agents), shared.episodes
    seeds = np.array([a.seed for a in agents], dtype=np.uint64)
    c_max = max(a.capacity for a in agents)
    # a transition: obs, next obs, one-hot action, reward, terminal
    obs_cols, next_cols = slice(0, obs_size), slice(obs_size, 2 * obs_size)
    action_cols = slice(2 * obs_size, 2 * obs_size + n_actions)
    reward_col, terminal_col = slice(action_cols.stop, action_cols.stop + 1), slice(action_cols.stop + 1, None)
    width = action_cols.stop + 2
    memory = torch.zeros(n_total * c_max, width)
    params = glorot_init(seeds, shapes)
    zeros = np.zeros(n_total)
    m = _Members(
        ids=np.arange(n_total),
        seeds=seeds,
        params=params,
        twin=torch.stack([params, params], dim=1),  # the target network starts with the online weights
        adam_m=torch.zeros_like(params),
        adam_v=torch.zeros_like(params),
        adam_t=zeros.copy(),
        lr=np.array([a.lr for a in agents]),
        gamma=torch.tensor([a.gamma for a in agents], dtype=torch.float32)[:, None, None],
        capacity=np.array([a.capacity for a in agents]),
        batch_size=np.array([a.batch_size for a in agents]),
        fit_batch_size=np.array([a.fit_batch_size or a.batch_size for a in agents]),
        fit_steps=np.array([a.fit_steps for a in agents]),
        sync_every=np.array([a.target_sync_episodes for a in agents]),
        truncation_as_terminal=np.array([a.truncation_as_terminal for a in agents]),
        schedule=np.stack([exploration_schedule(a, episodes) for a in agents]),
        memory_row=np.arange(n_total),
        write=np.zeros(n_total, dtype=np.int64),
        stored=np.zeros(n_total, dtype=np.int64),
        learning=np.zeros(n_total, dtype=np.bool_),
        episode=np.zeros(n_total, dtype=np.int64),
        **{name: zeros.copy() for name in ("ep_return", "ep_length", "ep_loss", "ep_max_q", "ep_grad_steps")},
    )
    n_learning, b_max, plan = 0, 0, []
    curves = {name: np.zeros((n_total, episodes)) for name in CURVES}
    results: list[AgentResult] = [None] * n_total  # type: ignore[list-item]
    beta1, beta2 = shared.adam_betas
    one_hot = np.eye(n_actions, dtype=np.float32)

    env = PopulationEnv(shared.env_id, seeds)
    env_obs = env.reset()
    reset_step = np.zeros(n_total, dtype=np.bool_)  # by agent id: the previous step ended an episode
    actions = np.zeros(n_total, dtype=np.int64)
    n_done = 0
    step = 0
    while len(m.ids):
        n = len(m.ids)
        obs = env_obs[m.ids]

        # 1. act: Boltzmann (softmax of Q / temperature) or epsilon-greedy
        q = q_values(unflatten(m.params, shapes), torch.from_numpy(obs)[:, None, :])[:, 0, :]
        explore = m.schedule[np.arange(n), np.minimum(m.episode, episodes - 1)]
        u = uniform(m.seeds, Stream.EXPLORE, step, 2)
        if shared.exploration == "boltzmann":
            probs = torch.softmax(q / torch.from_numpy(explore.astype(np.float32))[:, None], dim=1)
            act = (torch.from_numpy(u[:, :1].astype(np.float32)) > probs.cumsum(1)[:, :-1]).sum(1).numpy()
        else:
            random_action = np.minimum((u[:, 1] * n_actions).astype(np.int64), n_actions - 1)
            act = np.where(u[:, 0] < explore, random_action, q.argmax(1).numpy())
        actions[m.ids] = act

        # 2. step the envs; store (s, a, r, s', terminal) unless this was a reset step
        next_env_obs, reward_all, terminated_all, truncated_all = env.step(actions, reset_step)
        was_reset = reset_step[m.ids]
        reward, terminated, truncated = reward_all[m.ids], terminated_all[m.ids], truncated_all[m.ids]
        terminal = terminated | (truncated & m.truncation_as_terminal)
        stores = np.flatnonzero(~was_reset)
        transition = np.concatenate(
            [obs, next_env_obs[m.ids], one_hot[act], reward[:, None], terminal[:, None]], axis=1, dtype=np.float32
        )
        slots = m.memory_row[stores] * c_max + m.write[stores]
        memory.index_copy_(0, torch.from_numpy(slots), torch.from_numpy(transition[stores]))
        m.write[stores] = (m.write[stores] + 1) % m.capacity[stores]
        m.stored[stores] += 1
        learn = m.learning & ~was_reset
        m.ep_return += np.where(learn, reward, 0.0)
        m.ep_length += learn
        m.ep_max_q += np.where(learn, q.max(1).values.numpy(), 0.0)

        # 3. fit "one epoch" on the minibatch: one Adam step per chunk of fit_batch_size samples
        if learn.any():
            sample = sample_slots(
                m.seeds[:n_learning], step, m.capacity[:n_learning], b_max, shared.sample_with_replacement
            ).ravel()
            memory_base = m.memory_row * c_max
            m.twin[:n_learning, 0] = m.params[:n_learning]  # Keras predicts all targets before it fits
            for fit in plan:
                k = fit.n
                active = learn[:k] & fit.has_samples
                rows = memory_base[:k, None] + sample[fit.sample_index]
                batch = memory.index_select(0, torch.from_numpy(rows.ravel())).view(k, -1, width)
                # eq. 3: the online network picks a', the target network evaluates it
                q_twin = q_values(fit.twin_layers, batch[:, :, next_cols].repeat_interleave(2, 0))
                q_twin = q_twin.view(k, 2, -1, n_actions)
                q_next = q_twin[:, 1].gather(2, q_twin[:, 0].argmax(2, keepdim=True))
                y = batch[:, :, reward_col] + m.gamma[:k] * (1 - batch[:, :, terminal_col]) * q_next
                weight = torch.from_numpy(fit.weight * active[:, None])[:, :, None]
                grad, loss = mse_gradient(fit.layers, batch[:, :, obs_cols], batch[:, :, action_cols], y, weight)
                m.ep_loss[:k] += loss.numpy()
                # Keras' Adam per agent; an agent without samples in this fit step keeps its state untouched.
                t = np.maximum(m.adam_t[:k] + active, 1)
                alpha = active * m.lr[:k] * np.sqrt(1 - beta2**t) / (1 - beta1**t)
                fit.adam_m.lerp_(grad, torch.from_numpy(((1 - beta1) * active).astype(np.float32))[:, None])
                fit.adam_v.lerp_(grad * grad, torch.from_numpy(((1 - beta2) * active).astype(np.float32))[:, None])
                step_size = torch.from_numpy(alpha.astype(np.float32))[:, None]
                fit.params.addcdiv_(fit.adam_m * step_size, fit.adam_v.sqrt().add_(shared.adam_eps), value=-1)
                m.adam_t[:k] += active
                m.ep_grad_steps[:k] += active

        # 4. episode ends: record the curves, sync the target network every sync_every episodes
        done = ~was_reset & (terminated | truncated)
        reset_step[m.ids] = done
        ended = np.flatnonzero(learn & done)
        if len(ended):
            e, ids = m.episode[ended], m.ids[ended]
            curves["episode_return"][ids, e] = m.ep_return[ended]
            curves["episode_length"][ids, e] = m.ep_length[ended]
            curves["loss"][ids, e] = m.ep_loss[ended] / np.maximum(m.ep_grad_steps[ended], 1)
            curves["exploration"][ids, e] = m.schedule[ended, e]
            curves["mean_max_q"][ids, e] = m.ep_max_q[ended] / m.ep_length[ended]
            curves["grad_steps"][ids, e] = m.ep_grad_steps[ended]
            for name in ("ep_return", "ep_length", "ep_loss", "ep_max_q", "ep_grad_steps"):
                getattr(m, name)[ended] = 0.0
            m.episode[ended] += 1
            if stop_early is not None:
                for row in ended[m.episode[ended] < episodes]:
                    i = m.ids[row]
                    if stop_early(int(i), curves["episode_return"][i, : m.episode[row]]):
                        for curve in curves.values():
                            curve[i, m.episode[row] :] = np.nan
                        m.episode[row] = episodes
            sync = torch.from_numpy(ended[m.episode[ended] % m.sync_every[ended] == 0])
            m.twin[sync, 1] = m.params[sync]
            done_training = ended[m.episode[ended] >= episodes]
            m.learning[done_training] = False
            for i in m.ids[done_training]:
                results[i] = AgentResult(**{name: curve[i] for name, curve in curves.items()}, env_steps=step + 1)
                if on_agent_done is not None:
                    on_agent_done(int(i), results[i])

        # 5. a training episode starts at the first reset once the memory is full; rearrange rows on any change
        starts = was_reset & (m.stored >= m.capacity) & (m.episode < episodes) & ~m.learning
        m.learning |= starts
        finished = m.episode >= episodes
        if starts.any() or len(ended) and finished.any():
            if finished.sum() * 8 >= n:  # drop finished agents once they are an eighth: the copying stays amortised
                kept = np.flatnonzero(~finished)
                memory = memory.view(n, c_max, width)[torch.from_numpy(m.memory_row[kept])].view(-1, width)
                m.take(kept)
                m.memory_row = np.arange(len(kept))
            m.arrange()
            n_learning = int(m.learning.sum())
            b_max = int(m.batch_size[:n_learning].max(initial=0))
            plan = _fit_plan(m, n_learning, b_max, shapes, n_actions)
            if progress is not None and int(finished.sum()) + n_total - n > n_done:
                n_done = int(finished.sum()) + n_total - n
                progress(n_done, n_total)
        env_obs = next_env_obs
        step += 1
    env.close()
    return results


def split_agents(agents: Sequence[AgentSpec], parts: int, groups: Sequence | None = None) -> list[list[int]]:
    """Indices of ``agents`` in ``parts`` parts of about equal cost (fit steps), largest first to the lightest part.

    Agents with the same ``groups`` entry (e.g. the seeds of one Optuna trial) stay in one part;
    a None entry groups nothing.
    """
    keys = list(groups) if groups is not None else [None] * len(agents)
    members: dict = {}
    for i, key in enumerate(keys):
        members.setdefault(("agent", i) if key is None else ("group", key), []).append(i)
    cost = {key: sum(agents[i].fit_steps for i in group) for key, group in members.items()}
    chunks: list[list[int]] = [[] for _ in range(max(1, min(parts, len(members))))]
    loads = [0] * len(chunks)
    for key in sorted(members, key=lambda k: -cost[k]):  # largest first, to the least loaded part
        k = loads.index(min(loads))
        chunks[k] += members[key]
        loads[k] += cost[key]
    return [sorted(chunk) for chunk in chunks]


def run_forked(function: Callable[[T], R], arguments: Sequence[T]) -> list[R]:
    """``function(argument)`` for each argument in a forked process of its own; the results in order.

    With one argument it runs in this process. If this process is interrupted (Ctrl-C,
    SIGTERM), the children get SIGTERM too, so that they can end their own work cleanly.
    """
    if len(arguments) == 1:
        return [function(arguments[0])]
    context = multiprocessing.get_context("fork")
    queue = context.SimpleQueue()

    def child(k: int) -> None:
        torch.set_num_threads(1)
        try:
            queue.put((k, None, function(arguments[k])))
        except BaseException:  # noqa: BLE001  reported to the parent
            queue.put((k, traceback.format_exc(), None))

    processes = [context.Process(target=child, args=(k,), daemon=True) for k in range(len(arguments))]
    results: list = [None] * len(arguments)
    try:
        for process in processes:
            process.start()
        for _ in processes:
            k, error, result = queue.get()
            if error is not None:
                raise RuntimeError(f"worker process {k} failed:\n{error}")
            results[k] = result
    except BaseException:
        for process in processes:
            if process.is_alive():
                os.kill(process.pid, signal.SIGTERM)
        for process in processes:
            process.join(timeout=60)
        raise
    for process in processes:
        process.join()
    return results


def train_in_processes(
    shared: SharedSpec,
    agents: Sequence[AgentSpec],
    workers: int,
    progress: Progress | None = None,
    on_agent_done: AgentDone | None = None,
) -> list[AgentResult]:
    """``train_population`` split over ``workers`` processes: the same results, since members are independent.

    ``progress`` and ``on_agent_done`` run in the worker processes.
    """

    def part(indices: list[int]) -> list[AgentResult]:
        def done(j: int, result: AgentResult) -> None:
            on_agent_done(indices[j], result)

        return train_population(shared, [agents[i] for i in indices], progress, done if on_agent_done else None)

    parts = split_agents(agents, workers)
    results: list[AgentResult] = [None] * len(agents)  # type: ignore[list-item]
    for indices, part_results in zip(parts, run_forked(part, parts), strict=True):
        for i, result in zip(indices, part_results, strict=True):
            results[i] = result
    return results
