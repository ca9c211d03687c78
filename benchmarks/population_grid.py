"""Train the paper's grid (19 capacities x 4 minibatch sizes x 10 seeds = 760 agents) as populations,
and, in the same run, the same trainer with one agent at a time on a sample of the grid points.

    python benchmarks/population_grid.py [--episodes 50] [--seeds 10] [--workers 2] [--baseline-agents 32]
        [--engines native,torch] [--device cpu] [--against REF]

Prints one result line per engine and mode, the ratios, and with both engines how much faster native is. With
``--against REF`` it first runs this benchmark on the code of commit REF (a temporary git worktree), its lines
prefixed by REF, then prints how much faster this checkout trains the grid, in wall time and in the CPU time of
the processes (which another load on the machine affects less).
Agent-steps count every environment step an agent takes (memory prefill and training episodes); training
steps count episode steps only.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.checkouts import checkout  # noqa: E402
from src.engine.loop import train_population  # noqa: E402
from src.engine.spec import AgentSpec, SharedSpec  # noqa: E402
from src.execution.backends import LocalBackend  # noqa: E402
from src.execution.execute import Part  # noqa: E402
from src.execution.split import balanced_split  # noqa: E402

CAPACITIES = range(50, 1000, 50)
BATCH_SIZES = (10, 50, 100, 150)


def grid(seeds: int) -> list[AgentSpec]:
    return [AgentSpec(seed=s, capacity=c, batch_size=b) for c in CAPACITIES for b in BATCH_SIZES for s in range(seeds)]


def env_steps(results) -> tuple[float, float]:
    """(all env steps, training-episode steps) summed over agents."""
    return sum(r.env_steps for r in results), sum(r.episode_length.sum() for r in results)


def cpu_seconds() -> float:
    """User and system time of this process and its finished children (the worker processes)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def peak_rss_mb() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, children) / 1024


def run_engine(engine: str, args: argparse.Namespace, agents: list[AgentSpec]) -> tuple[float, float, float, float]:
    """Print one engine's result lines: N = 1 on a sample of the grid, then the grid as populations; returns both
    agent-steps/s and the grid's wall and CPU time."""
    device = "cpu"
    if engine == "torch":
        from src.engine.torch_engine import resolve_device  # torch is imported only for the torch engine

        device = resolve_device(args.device)
    shared = SharedSpec(episodes=args.episodes, engine=engine, device=device)
    # baseline: N = 1, one agent after the other, on evenly spaced grid points
    sample = [agents[i] for i in np.linspace(0, len(agents) - 1, args.baseline_agents).astype(int)]
    train_population(shared, sample[:1])  # imports and builds outside the timing
    start = time.perf_counter()
    base_results = [train_population(shared, [a])[0] for a in sample]
    base_time = time.perf_counter() - start
    base_steps, base_training = env_steps(base_results)
    base_rss = peak_rss_mb()

    start = time.perf_counter()
    results = [None] * len(agents)
    parts = [Part(shared, [agents[i] for i in p], p) for p in balanced_split(agents, args.workers)]
    part_of = {key: k for k, part in enumerate(parts) for key in part.keys}
    finished = [0.0] * len(parts)  # when each part's last agent arrived

    def receive(arrived: list) -> None:
        for key, result in arrived:
            results[key] = result
            finished[part_of[key]] = time.perf_counter() - start

    cpu = cpu_seconds()
    LocalBackend(args.workers).run(parts, receive, lambda _: None)
    pop_time, pop_cpu = time.perf_counter() - start, cpu_seconds() - cpu
    steps, training = env_steps(results)
    pop_rss = peak_rss_mb()

    base_rate, pop_rate = base_steps / base_time, steps / pop_time
    print(
        f"{engine} baseline   agents={len(sample)} processes=1 wall={base_time:.1f}s agent_steps={base_steps:.0f} "
        f"agent_steps_per_s={base_rate:.0f} training_steps_per_s={base_training / base_time:.0f} "
        f"peak_rss_mb={base_rss:.0f} grid_estimate={len(agents) * base_time / len(sample):.0f}s"
    )
    print(
        f"{engine} population agents={len(agents)} processes={args.workers} device={device} wall={pop_time:.1f}s "
        f"agent_steps={steps:.0f} agent_steps_per_s={pop_rate:.0f} training_steps_per_s={training / pop_time:.0f} "
        f"peak_rss_mb={pop_rss:.0f} cpu={pop_cpu:.1f}s"
    )
    print(f"{engine} ratio population/baseline agent_steps_per_s={pop_rate / base_rate:.1f}x")
    idle = sum(pop_time - t for t in finished)  # worker time after its part ended, while another still trained
    print(
        f"{engine} parts finished_at_s={','.join(f'{t:.1f}' for t in sorted(finished))} "
        f"idle_worker_s={idle:.1f} idle_share={idle / (pop_time * len(parts)):.0%}"
    )
    return base_rate, pop_rate, pop_time, pop_cpu


def run_against(ref: str, arguments: list[str]) -> dict[str, tuple[float, float]]:
    """This benchmark (this file, so that both sides measure alike) with ``arguments`` on the engines of commit
    ``ref``: print its lines prefixed by ``ref``; return the grid's wall and CPU time per engine."""
    with checkout(ref) as root:
        shutil.copy(__file__, root / "benchmarks" / "population_grid.py")
        env = {**os.environ, "PYTHONPATH": str(root)}
        command = [sys.executable, "benchmarks/population_grid.py", *arguments]
        out = subprocess.run(command, cwd=root, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(out.stderr[-3000:])
    for line in out.stdout.splitlines():
        print(f"{ref} {line}", flush=True)
    times = re.findall(r"^(\w+) population .* wall=([\d.]+)s .* cpu=([\d.]+)s", out.stdout, re.MULTILINE)
    return {engine: (float(wall), float(cpu)) for engine, wall, cpu in times}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--baseline-agents", type=int, default=32)
    parser.add_argument("--engines", default="native", help="comma-separated: native, torch (both: compared)")
    parser.add_argument("--device", default="cpu", help="the torch engine's device: cpu, cuda, cuda:N or auto")
    parser.add_argument("--against", help="a git ref to measure first in the same run, e.g. the main this change left")
    args = parser.parse_args()
    arguments = [f"--{name.replace('_', '-')}={value}" for name, value in vars(args).items() if name != "against"]
    against = run_against(args.against, arguments) if args.against else {}
    agents = grid(args.seeds)
    rates = {engine: run_engine(engine, args, agents) for engine in args.engines.split(",")}
    for engine, (wall, cpu) in against.items():
        _, _, now_wall, now_cpu = rates[engine]
        print(
            f"{engine} speed-up against {args.against}: wall {wall:.1f}s -> {now_wall:.1f}s ({wall / now_wall:.2f}x), "
            f"cpu {cpu:.1f}s -> {now_cpu:.1f}s ({cpu / now_cpu:.2f}x)"
        )
    if {"native", "torch"} <= rates.keys():
        (native_one, native_pop, *_), (torch_one, torch_pop, *_) = rates["native"], rates["torch"]
        print(
            f"native/torch agent_steps_per_s N=1: {native_one / torch_one:.1f}x, "
            f"N={len(agents)}: {native_pop / torch_pop:.1f}x"
        )


if __name__ == "__main__":
    main()
