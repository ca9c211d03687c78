"""Trials per minute of the default Optuna study (``hparams_search=stability``: 20 trials of 10 seeds x 50
episodes, 10 trials per batch), wall time including start-up, fresh MLflow store and Optuna storage; on this
checkout and, with ``--against REF``, on commit REF in the same run.

    python benchmarks/optuna_trials.py [--against 8eb8f8c] [--trials 20] [--per-batch 10]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.checkouts import checkout, run_train  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--against", help="a git ref to measure in the same run, e.g. the main this change left")
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--per-batch", type=int, default=10)
    args = parser.parse_args()
    rates = {}
    for ref in ([args.against] if args.against else []) + [None]:
        name = ref or "this checkout"
        with checkout(ref) as root, tempfile.TemporaryDirectory() as folder:
            arguments = ["-m", "hparams_search=stability", f"hydra.sweeper.n_trials={args.trials}",
                         f"hydra.sweeper.trials_per_batch={args.per_batch}",
                         f"hydra.sweeper.storage=sqlite:///{folder}/optuna.db"]  # fmt: skip
            wall, _ = run_train(root, arguments, Path(folder))
        rates[name] = 60 * args.trials / wall
        print(
            f"{name:<16} trials={args.trials} seeds_per_trial=10 episodes=50 trials_per_batch={args.per_batch} "
            f"wall={wall:.1f}s trials_per_minute={rates[name]:.1f}"
        )
    if args.against:
        print(f"speed-up against {args.against}: {rates['this checkout'] / rates[args.against]:.2f}x")


if __name__ == "__main__":
    main()
