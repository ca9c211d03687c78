"""The paper's grid end to end on a two-node Ray cluster on this host (``ray.cluster_utils.Cluster`` on 127.0.0.1,
one CPU a node, as the tests' fixture) against the local backend (two worker processes), in the same run:

    python benchmarks/ray_grid.py [--seeds 300]

Prints for each backend what ``benchmarks/paper_grid_e2e.py`` prints (wall, CPU, the driver's CPU and peak memory,
the store's check, the results' digests, the phases), then the ratios of Ray to local and whether the curves are
identical. The Ray nodes' processes are not the command's children: its CPU figure leaves them out.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.checkouts import ROOT  # noqa: E402
from benchmarks.paper_grid_e2e import measure, show  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=300)
    args = parser.parse_args()
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # Ray on 127.0.0.1 only
    import ray
    from ray.cluster_utils import Cluster

    local = measure("local backend", ROOT, args.seeds)
    show(local)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1, include_dashboard=False)
        cluster.wait_for_nodes()
        overrides = ("hydra.launcher.backend=ray", f"hydra.launcher.ray.address={cluster.address}")
        on_ray = measure("ray, 2 nodes", ROOT, args.seeds, overrides)
        show(on_ray)
    finally:
        ray.shutdown()
        cluster.shutdown()
    same = local["results"].split("/")[0] == on_ray["results"].split("/")[0]
    print(
        f"seeds={args.seeds}: ray/local wall {on_ray['wall'] / local['wall']:.2f}x, driver peak "
        f"{on_ray['peak_mb']:.0f} / {local['peak_mb']:.0f} MB, driver CPU {on_ray['driver_cpu']:.1f} / "
        f"{local['driver_cpu']:.1f} s; curves {'identical' if same else 'DIFFERENT'}"
    )


if __name__ == "__main__":
    main()
