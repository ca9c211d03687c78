"""Trials per minute of the default Optuna study (``hparams_search=stability``: 20 trials of 10 seeds x 50
episodes, 10 trials per batch, then its confirmation), wall time including start-up, fresh MLflow store and Optuna
storage; on this checkout and, with ``--against REF``, on commit REF in the same run. Also its training time, the
worker processes' CPU seconds (the command's and its children's, less the driver's own) over the machine's cores,
and the wall time's ratio to it.

    python benchmarks/optuna_trials.py [--against 8eb8f8c] [--trials 20] [--per-batch 10] [--start warm,cold]
        [--repeat 1] [--override KEY=VALUE ...]

``--start cold`` runs each command as on a fresh machine: an empty kernel cache (the C kernels are compiled
first, ``DDQN_STABILITY_CACHE``) and no Python bytecode cache (``PYTHONPYCACHEPREFIX`` an empty folder); ``warm``
runs it with this machine's caches. A baseline checked out by ``--against`` is a new worktree: its bytecode is
compiled on its first run whatever ``--start`` says, so compare a baseline with ``--start cold`` or ``--repeat 2``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.checkouts import checkout, measured_run  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--against", help="a git ref to measure in the same run, e.g. the main this change left")
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--per-batch", type=int, default=10)
    parser.add_argument("--start", default="warm", help="warm, cold or both (warm,cold): the caches (see above)")
    parser.add_argument("--repeat", type=int, default=1, help="runs of each checkout and start, alternating")
    parser.add_argument("--override", nargs="*", default=[], help="more overrides of the study's command")
    args = parser.parse_args()
    refs = ([args.against] if args.against else []) + [None]
    for _ in range(args.repeat):
        for start in args.start.split(","):
            for ref in refs:
                name = ref or "this checkout"
                with checkout(ref) as root, tempfile.TemporaryDirectory() as folder:
                    arguments = ["-m", "hparams_search=stability", f"hydra.sweeper.n_trials={args.trials}",
                                 f"hydra.sweeper.trials_per_batch={args.per_batch}",
                                 f"hydra.sweeper.storage=sqlite:///{folder}/optuna.db", *args.override]  # fmt: skip
                    saved = dict(os.environ)
                    if start == "cold":
                        os.environ["DDQN_STABILITY_CACHE"] = str(Path(folder) / "kernels")
                        os.environ["PYTHONPYCACHEPREFIX"] = str(Path(folder) / "pycache")
                    try:
                        run = measured_run(root, arguments, Path(folder))
                    finally:
                        os.environ.clear()
                        os.environ.update(saved)
                training = (run.cpu - run.driver_cpu) / (os.cpu_count() or 1)
                print(
                    f"{name:<16} start={start} trials={args.trials} trials_per_batch={args.per_batch} "
                    f"{' '.join(args.override)} wall={run.wall:.1f}s "
                    f"trials_per_minute={60 * args.trials / run.wall:.1f} "
                    f"driver_cpu={run.driver_cpu:.1f}s workers_cpu={run.cpu - run.driver_cpu:.1f}s "
                    f"training={training:.1f}s wall/training={run.wall / training:.2f}x",
                    flush=True,
                )


if __name__ == "__main__":
    main()
