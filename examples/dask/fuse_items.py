"""Fuse STAC Items on a Dask cluster, one task per Item (``pansharp_cli.api.fuse_item``).

    python examples/dask/fuse_items.py ITEM.json [ITEM.json ...] -o fused/ [--workers 2] [--method mtf-glp-hpm]
    python examples/dask/fuse_items.py ... --scheduler tcp://HOST:8786     # a cluster already running

Each worker runs one thread (``threads=1``: pansharp's torch threads follow it), and each Item is a
batch of one: a rerun keeps what is finished, a task whose worker dies is redone by another, and
two tasks never leave half an output behind. ``--jobqueue-slurm N`` starts N Slurm jobs of one
worker each through ``dask-jobqueue`` instead of a local cluster (docs/guide/scale-out.md).
Needs the ``dask`` extra (``pip install 'pansharp[dask]'``; ``dask-jobqueue`` for Slurm).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def fuse_one(item: str, out_dir: str, method: str | None) -> tuple[str, str]:
    """One Item on a worker: the output Item's id and what was done (fused or kept)."""
    from pansharp_cli.api import fuse_item
    from pansharp_cli.pipelines.infer import Reporter

    said: list[str] = []

    class Say(Reporter):
        def info(self, line: str) -> None:
            said.append(line)

    options = {"threads": 1} | ({"method": method} if method else {})
    out = fuse_item(item, out_dir, reporter=Say(), **options)
    return out.id, "; ".join(said)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("items", nargs="+", help="STAC Item JSON files (or URLs)")
    ap.add_argument("-o", "--out", required=True, help="the output folder")
    ap.add_argument("--method", default=None, help="as pansharp infer --method (default: infer's default)")
    ap.add_argument("--workers", type=int, default=2, help="local worker processes (one thread each)")
    ap.add_argument("--scheduler", default=None, help="the address of a running Dask scheduler")
    ap.add_argument("--jobqueue-slurm", type=int, default=None, metavar="N", help="N Slurm jobs, one worker each")
    args = ap.parse_args(argv)

    from distributed import Client, LocalCluster, as_completed

    if args.scheduler:
        cluster = None
        client = Client(args.scheduler)
    elif args.jobqueue_slurm:
        from dask_jobqueue import SLURMCluster

        cluster = SLURMCluster(cores=1, processes=1, memory="4GB", walltime="01:00:00")
        cluster.scale(jobs=args.jobqueue_slurm)
        client = Client(cluster)
    else:
        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, dashboard_address=None)
        client = Client(cluster)
    failed = 0
    try:
        futures = client.map(fuse_one, [str(Path(i)) if "://" not in i else i for i in args.items],
                             out_dir=str(args.out), method=args.method, pure=False)
        for future in as_completed(futures):
            try:
                key, said = future.result()
                print(said)
            except Exception as e:  # one Item's failure is reported, the others go on
                failed += 1
                print(f"error: {e}", file=sys.stderr)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
