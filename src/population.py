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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields

import numpy as np
import torch
from numpy.typing import NDArray

from src.envs import PopulationEnv, check_env
from src.rng import Stream, integers, random_bits, uniform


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


def exploration_schedule(spec: AgentSpec, episodes: int) -> NDArray[np.float64]:
    """Temperature (or epsilon) per episode, annealed from explore_start to explore_end."""
    fraction = np.arange(episodes) / max(episodes - 1, 1)
    start, end = spec.explore_start, spec.explore_end
    if spec.explore_schedule == "exponential":
        return start * (end / start) ** fraction
    return start + (end - start) * fraction


def layer_shapes(obs_size: int, hidden_sizes: Sequence[int], n_actions: int) -> list[tuple[int, int]]:
    sizes = [obs_size, *hidden_sizes, n_actions]
    return list(zip(sizes[:-1], sizes[1:]))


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
        x = torch.relu(torch.baddbmm(b, x, w))
    w, b = layers[-1]
    return torch.baddbmm(b, x, w)


def mse_gradient(
    layers: list[tuple[torch.Tensor, torch.Tensor]],
    grad_layers: list[tuple[torch.Tensor, torch.Tensor]],
    x: torch.Tensor,
    actions: torch.Tensor,
    targets: torch.Tensor,
    weights: torch.Tensor,
) -> torch.Tensor:
    """Write into ``grad_layers`` the gradient of sum_j weights_j (Q(x_j, a_j) - y_j)^2; return the squared errors."""
    inputs, pre_activations = [x], []
    for w, b in layers[:-1]:
        z = torch.baddbmm(b, inputs[-1], w)
        pre_activations.append(z)
        inputs.append(torch.relu(z))
    w, b = layers[-1]
    q = torch.baddbmm(b, inputs[-1], w)
    error = q.gather(2, actions) - targets
    delta = torch.zeros_like(q).scatter_(2, actions, 2 * error * weights)
    for layer in reversed(range(len(layers))):
        w, _ = layers[layer]
        gw, gb = grad_layers[layer]
        torch.bmm(inputs[layer].transpose(1, 2), delta, out=gw)
        gb.copy_(delta.sum(1, keepdim=True))
        if layer:
            delta = torch.bmm(delta, w.transpose(1, 2)) * (pre_activations[layer - 1] > 0)
    return error.squeeze(2) ** 2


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
    """Per-agent state of the agents still running, row i = agent ``ids[i]``; rows are dropped together."""

    ids: NDArray[np.int64]
    seeds: NDArray[np.uint64]
    params: torch.Tensor
    target: torch.Tensor
    adam_m: torch.Tensor
    adam_v: torch.Tensor
    adam_t: torch.Tensor
    lr: torch.Tensor
    gamma: torch.Tensor
    capacity: NDArray[np.int64]
    batch_size: NDArray[np.int64]
    fit_batch_size: NDArray[np.int64]
    fit_steps: NDArray[np.int64]
    sync_every: NDArray[np.int64]
    truncation_as_terminal: NDArray[np.bool_]
    schedule: NDArray[np.float64]  # [n, episodes]
    obs: torch.Tensor  # replay memory [n, C, obs]
    action: torch.Tensor
    reward: torch.Tensor
    next_obs: torch.Tensor
    terminal: torch.Tensor
    write: NDArray[np.int64] = field(default=None)  # next FIFO slot
    stored: NDArray[np.int64] = field(default=None)
    learning: NDArray[np.bool_] = field(default=None)  # memory filled and a training episode running
    episode: NDArray[np.int64] = field(default=None)  # finished training episodes
    ep_return: NDArray[np.float64] = field(default=None)
    ep_length: NDArray[np.float64] = field(default=None)
    ep_loss: NDArray[np.float64] = field(default=None)
    ep_max_q: NDArray[np.float64] = field(default=None)
    ep_grad_steps: NDArray[np.float64] = field(default=None)

    def __post_init__(self) -> None:
        n = len(self.ids)
        for name in ("write", "stored", "episode"):
            setattr(self, name, np.zeros(n, dtype=np.int64))
        self.learning = np.zeros(n, dtype=np.bool_)
        for name in ("ep_return", "ep_length", "ep_loss", "ep_max_q", "ep_grad_steps"):
            setattr(self, name, np.zeros(n))

    def keep(self, rows: NDArray[np.bool_]) -> None:
        index = torch.from_numpy(np.flatnonzero(rows))
        for f in fields(self):
            value = getattr(self, f.name)
            setattr(self, f.name, value[index] if isinstance(value, torch.Tensor) else value[rows])


Progress = Callable[[int, int], None]  # (agents finished, agents in population)


def train_population(
    shared: SharedSpec, agents: Sequence[AgentSpec], progress: Progress | None = None
) -> list[AgentResult]:
    """Train every agent for ``shared.episodes`` episodes; results in the order of ``agents``."""
    obs_size, n_actions = check_env(shared.env_id)
    shapes = layer_shapes(obs_size, shared.hidden_sizes, n_actions)
    n_total, episodes = len(agents), shared.episodes
    # Agents with more Adam steps per env step first: the agents active in fit step k are a prefix.
    order = np.array(sorted(range(n_total), key=lambda i: -agents[i].fit_steps), dtype=np.int64)
    specs = [agents[i] for i in order]
    seeds = np.array([s.seed for s in specs], dtype=np.uint64)
    c_max = max(s.capacity for s in specs)
    params = glorot_init(seeds, shapes)
    m = _Members(
        ids=order,
        seeds=seeds,
        params=params,
        target=params.clone(),
        adam_m=torch.zeros_like(params),
        adam_v=torch.zeros_like(params),
        adam_t=torch.zeros(n_total),
        lr=torch.tensor([s.lr for s in specs]),
        gamma=torch.tensor([s.gamma for s in specs]),
        capacity=np.array([s.capacity for s in specs]),
        batch_size=np.array([s.batch_size for s in specs]),
        fit_batch_size=np.array([s.fit_batch_size or s.batch_size for s in specs]),
        fit_steps=np.array([s.fit_steps for s in specs]),
        sync_every=np.array([s.target_sync_episodes for s in specs]),
        truncation_as_terminal=np.array([s.truncation_as_terminal for s in specs]),
        schedule=np.stack([exploration_schedule(s, episodes) for s in specs]),
        obs=torch.zeros(n_total, c_max, obs_size),
        action=torch.zeros(n_total, c_max, dtype=torch.int64),
        reward=torch.zeros(n_total, c_max),
        next_obs=torch.zeros(n_total, c_max, obs_size),
        terminal=torch.zeros(n_total, c_max),
    )
    curves = {name: np.zeros((n_total, episodes)) for name in (f.name for f in fields(AgentResult))}
    beta1, beta2 = shared.adam_betas
    grads = torch.zeros_like(params)

    env = PopulationEnv(shared.env_id, np.array([agents[i].seed for i in range(n_total)], dtype=np.uint64))
    env_obs = env.reset()
    reset_step = np.zeros(n_total, dtype=np.bool_)  # by original agent id
    actions = np.zeros(n_total, dtype=np.int64)
    step = 0
    finished_rows = np.zeros(n_total, dtype=np.bool_)
    while len(m.ids):
        n = len(m.ids)
        rows = torch.arange(n)
        obs = torch.from_numpy(env_obs[m.ids])

        # 1. act
        with torch.no_grad():
            q = q_values(unflatten(m.params, shapes), obs[:, None, :])[:, 0, :]
        max_q = q.max(1).values.numpy().astype(np.float64)
        explore = m.schedule[np.arange(n), np.minimum(m.episode, episodes - 1)]
        u = uniform(m.seeds, Stream.EXPLORE, step, 2)
        if shared.exploration == "boltzmann":
            probs = torch.softmax(q.double() / torch.from_numpy(explore)[:, None], dim=1).numpy()
            act = (u[:, :1] > np.cumsum(probs, axis=1)[:, :-1]).sum(1)
        else:
            greedy = q.argmax(1).numpy()
            act = np.where(u[:, 0] < explore, np.minimum((u[:, 1] * n_actions).astype(np.int64), n_actions - 1), greedy)
        actions[m.ids] = act

        # 2. step the envs and store transitions
        next_env_obs, reward_all, terminated_all, truncated_all = env.step(actions, reset_step)
        was_reset = reset_step[m.ids]
        reward, terminated, truncated = reward_all[m.ids], terminated_all[m.ids], truncated_all[m.ids]
        stores = ~was_reset
        store_rows = np.flatnonzero(stores)
        slots = m.write[store_rows]
        store_rows_t = torch.from_numpy(store_rows)
        index = (store_rows_t, torch.from_numpy(slots))
        m.obs[index] = obs[store_rows_t]
        m.action[index] = torch.from_numpy(act[store_rows])
        m.reward[index] = torch.from_numpy(reward[store_rows])
        m.next_obs[index] = torch.from_numpy(next_env_obs[m.ids[store_rows]])
        terminal = terminated | (truncated & m.truncation_as_terminal)
        m.terminal[index] = torch.from_numpy(terminal[store_rows].astype(np.float32))
        m.write[store_rows] = (slots + 1) % m.capacity[store_rows]
        m.stored[store_rows] += 1
        # A training episode starts at the first reset after the memory is full.
        m.learning |= was_reset & (m.stored >= m.capacity) & (m.episode < episodes)
        learn = m.learning & stores
        m.ep_return += np.where(learn, reward, 0.0)
        m.ep_length += learn
        m.ep_max_q += np.where(learn, max_q, 0.0)

        # 3. fit the minibatch targets, "one epoch" of fit_steps Adam steps
        if learn.any():
            b_max = int(m.batch_size.max())
            sample_t = torch.from_numpy(sample_slots(m.seeds, step, m.capacity, b_max, shared.sample_with_replacement))
            batch_rows = rows[:, None]
            s, a = m.obs[batch_rows, sample_t], m.action[batch_rows, sample_t]
            r, s2, done = m.reward[batch_rows, sample_t], m.next_obs[batch_rows, sample_t], m.terminal[batch_rows, sample_t]
            with torch.no_grad():  # eq. 3: the online net picks a', the target net evaluates it
                best = q_values(unflatten(m.params, shapes), s2).argmax(2, keepdim=True)
                q_next = q_values(unflatten(m.target, shapes), s2).gather(2, best).squeeze(2)
                y = r + m.gamma[:, None] * (1 - done) * q_next
            loss_sum = np.zeros(n)
            learn_f = learn.astype(np.float64)
            for k in range(int(m.fit_steps.max())):
                n_k = int((m.fit_steps > k).sum())
                width = int(m.fit_batch_size[:n_k].max())
                position = k * m.fit_batch_size[:n_k, None] + np.arange(width)[None, :]
                valid = (np.arange(width)[None, :] < m.fit_batch_size[:n_k, None]) & (position < m.batch_size[:n_k, None])
                count = valid.sum(1)
                active = learn_f[:n_k] * (count > 0)
                # Keras' MSE: the mean over the chunk's samples and over the Q outputs (only a_j has an error).
                weight = torch.from_numpy((valid * (active / np.maximum(count, 1) / n_actions)[:, None]).astype(np.float32))
                pos = torch.from_numpy(np.minimum(position, b_max - 1))
                sub = rows[:n_k, None]
                sq_error = mse_gradient(
                    unflatten(m.params[:n_k], shapes),
                    unflatten(grads[:n_k], shapes),
                    s[sub, pos],
                    a[sub, pos][:, :, None],
                    y[sub, pos][:, :, None],
                    weight[:, :, None],
                )
                loss_sum[:n_k] += (sq_error * weight).sum(1).numpy()
                # Keras' Adam, per agent; an agent without samples in this step keeps its state untouched.
                active_t = torch.from_numpy(active.astype(np.float32))
                t = m.adam_t[:n_k] + active_t
                alpha = m.lr[:n_k] * torch.sqrt(1 - beta2 ** t.clamp(min=1)) / (1 - beta1 ** t.clamp(min=1)) * active_t
                g = grads[:n_k]
                m.adam_m[:n_k] += (1 - beta1) * active_t[:, None] * (g - m.adam_m[:n_k])
                m.adam_v[:n_k] += (1 - beta2) * active_t[:, None] * (g * g - m.adam_v[:n_k])
                m.params[:n_k] -= alpha[:, None] * m.adam_m[:n_k] / (m.adam_v[:n_k].sqrt() + shared.adam_eps)
                m.adam_t[:n_k] = t
                m.ep_grad_steps[:n_k] += active
            m.ep_loss += loss_sum

        # 4. episode ends
        done_now = stores & (terminated | truncated)
        reset_step[m.ids] = done_now
        ended = np.flatnonzero(learn & done_now)
        if len(ended):
            e = m.episode[ended]
            ids = m.ids[ended]
            curves["episode_return"][ids, e] = m.ep_return[ended]
            curves["episode_length"][ids, e] = m.ep_length[ended]
            curves["loss"][ids, e] = m.ep_loss[ended] / np.maximum(m.ep_grad_steps[ended], 1)
            curves["exploration"][ids, e] = m.schedule[ended, e]
            curves["mean_max_q"][ids, e] = m.ep_max_q[ended] / m.ep_length[ended]
            curves["grad_steps"][ids, e] = m.ep_grad_steps[ended]
            for name in ("ep_return", "ep_length", "ep_loss", "ep_max_q", "ep_grad_steps"):
                getattr(m, name)[ended] = 0.0
            m.episode[ended] += 1
            sync = torch.from_numpy(ended[m.episode[ended] % m.sync_every[ended] == 0])
            m.target[sync] = m.params[sync]
            finished = ended[m.episode[ended] >= episodes]
            m.learning[finished] = False
            finished_rows[finished] = True
        # Drop finished agents once they are an eighth of the population: amortised copying.
        n_finished = int(finished_rows[:n].sum())
        if n_finished and (n_finished * 8 >= n or n_finished == n):
            m.keep(~finished_rows[:n])
            finished_rows[:] = False
            if progress is not None:
                progress(n_total - len(m.ids), n_total)
        env_obs = next_env_obs
        step += 1
    env.close()
    return [AgentResult(**{name: curve[i] for name, curve in curves.items()}) for i in range(n_total)]
