"""Train the paper's grid (19 capacities x 4 minibatch sizes x N seeds) on each preset env in the same run, as
populations, and compare each env's agent-steps/s with CartPole's (issue 25, part 2: within 3x).

    python benchmarks/env_grid.py [--envs CartPole-v0,Acrobot-v1,MountainCar-v0,LunarLander-v3] [--seeds 10]
        [--episodes 50] [--workers 2] [--backend auto] [--repeats 1] [--against REF]

Prints one line per env and run (the envs alternate within a run, best of ``--repeats``), then each env's
agent-steps/s against CartPole's, per second of wall time and per second of the workers' CPU time (which other
load on the machine affects less). ``--backend`` is gymnasium, envpool or auto (auto: CartPole's own batched
gymnasium path, EnvPool for the others). With ``--against REF`` it first runs this file on the code of commit
REF (a temporary git worktree; a commit without env backends steps every env with gymnasium), its lines prefixed
by REF, then prints how much faster this checkout trains each env's grid. Agent-steps count every env step an
agent takes (memory prefill and training episodes).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.checkouts import checkout  # noqa: E402
from benchmarks.population_grid import cpu_seconds, env_steps, grid  # noqa: E402
from src.engine.spec import SharedSpec  # noqa: E402
from src.execution.backends import LocalBackend  # noqa: E402
from src.execution.execute import Part  # noqa: E402
from src.execution.split import balanced_split  # noqa: E402

CARTPOLE = "CartPole-v0"
ENVS = (CARTPOLE, "Acrobot-v1", "MountainCar-v0", "LunarLander-v3")
HAS_BACKENDS = "env_backend" in {f.name for f in dataclasses.fields(SharedSpec)}  # False before env backends


def backend_for(backend: str, env_id: str) -> str:
    if not HAS_BACKENDS:
        return "gymnasium"
    from src.engine.envs import resolve_env_backend

    return resolve_env_backend(backend, env_id)[0]


def run_env(env_id: str, backend: str, args: argparse.Namespace) -> tuple[float, float, float]:
    """Train the grid on ``env_id`` with ``args.workers`` processes; print its line; return (agent-steps/s, wall,
    CPU time)."""
    chosen = backend_for(backend, env_id)
    shared = SharedSpec(env_id=env_id, episodes=args.episodes, **({"env_backend": chosen} if HAS_BACKENDS else {}))
    agents = grid(args.seeds)
    results = [None] * len(agents)
    parts = [Part(shared, [agents[i] for i in p], p) for p in balanced_split(agents, args.workers)]

    def receive(arrived: list) -> None:
        for key, result in arrived:
            results[key] = result

    start, cpu = time.perf_counter(), cpu_seconds()
    LocalBackend(args.workers).run(parts, receive, lambda _: None)
    wall, cpu = time.perf_counter() - start, cpu_seconds() - cpu
    steps, training = env_steps(results)
    print(
        f"{env_id} backend={chosen} agents={len(agents)} processes={args.workers} wall={wall:.1f}s "
        f"agent_steps={steps:.0f} agent_steps_per_s={steps / wall:.0f} training_steps_per_s={training / wall:.0f} "
        f"cpu={cpu:.1f}s agent_steps_per_cpu_s={steps / cpu:.0f}",
        flush=True,
    )
    return steps / wall, wall, cpu, steps / cpu


def run_against(ref: str, arguments: list[str]) -> dict[str, tuple[float, float]]:
    """This file with ``arguments`` on the code of commit ``ref``: print its lines prefixed by ``ref``; return
    each env's best (wall, CPU time)."""
    with checkout(ref) as root:
        shutil.copy(__file__, root / "benchmarks" / "env_grid.py")
        env = {**os.environ, "PYTHONPATH": str(root)}
        out = subprocess.run(
            [sys.executable, "benchmarks/env_grid.py", *arguments], cwd=root, env=env, capture_output=True, text=True
        )
    if out.returncode != 0:
        raise SystemExit(out.stderr[-3000:])
    for line in out.stdout.splitlines():
        print(f"{ref} {line}", flush=True)
    best = re.findall(r"^(\S+) best .* wall=([\d.]+)s cpu=([\d.]+)s", out.stdout, re.MULTILINE)
    return {env_id: (float(wall), float(cpu)) for env_id, wall, cpu in best}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default=",".join(ENVS), help=f"comma-separated env ids ({CARTPOLE} is always run)")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--backend", default="auto", help="gymnasium, envpool or auto")
    parser.add_argument("--repeats", type=int, default=1, help="runs of every env, alternating; the best counts")
    parser.add_argument("--against", help="a git ref to measure first in the same run, e.g. the main this change left")
    args = parser.parse_args()
    arguments = [f"--{name.replace('_', '-')}={value}" for name, value in vars(args).items() if name != "against"]
    against = run_against(args.against, arguments) if args.against else {}
    envs = [CARTPOLE, *(e for e in args.envs.split(",") if e != CARTPOLE)]
    runs: dict[str, list[tuple[float, float, float, float]]] = {env_id: [] for env_id in envs}
    for _ in range(args.repeats):
        for env_id in envs:
            runs[env_id].append(run_env(env_id, args.backend, args))
    best = {env_id: max(r) for env_id, r in runs.items()}
    for env_id, (rate, wall, cpu, per_cpu) in best.items():
        print(
            f"{env_id} best of {args.repeats} agent_steps_per_s={rate:.0f} "
            f"cartpole/this={best[CARTPOLE][0] / rate:.2f}x "
            f"agent_steps_per_cpu_s={per_cpu:.0f} by_cpu cartpole/this={best[CARTPOLE][3] / per_cpu:.2f}x "
            f"wall={wall:.1f}s cpu={cpu:.1f}s",
            flush=True,
        )
    for env_id, (wall, cpu) in against.items():
        if env_id in best:
            now_wall, now_cpu = best[env_id][1:3]
            print(
                f"{env_id} speed-up against {args.against}: wall {wall:.1f}s -> {now_wall:.1f}s "
                f"({wall / now_wall:.2f}x), cpu {cpu:.1f}s -> {now_cpu:.1f}s ({cpu / now_cpu:.2f}x)"
            )


if __name__ == "__main__":
    main()
