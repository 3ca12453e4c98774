"""Training crops per second of the ``cpu`` profile: the earlier path and the kit's, in this
process, interleaved. The network is the ``cpu`` one (``--network``; the profile itself now
trains the ``tiny`` network, whose step ``--network tiny`` measures), the network of the
ratios recorded for issue 18.

- ``earlier``: every item re-reads its record's ``.npz`` file, each set abstraction
  samples its centroids with the torch loop and gathers ``[xyz - centroid, features]`` for
  every neighbour before its first layer,
  the continuous-symmetry loss rotates the points by a matrix per angle
  (``losses.axis_rotation_by_matrices``), and the loss is computed for every slot (padded
  patches and groups, groups of objects routed to a fallback), then masked
  (``stablepose_loss(every_slot=True)``): the kit's path before issue 18;
- ``kit``: records kept in memory after their first read, the centroids sampled by the
  compiled kernel (``stablepose.model.kernels``), each set abstraction's first layer applied
  once per point and then gathered (``SetAbstraction`` docstring),
  ``losses.axis_rotation_loss`` from three products of two fields per point (one matrix
  product for every angle), and the loss of the terms the total sums only, one flat row
  per term.

With ``--method pointnet2`` or ``pointnet2_sym`` (the PointNet++ baselines) the kit's path
also drops the patches before the network (``train.object_only``), which the earlier one
encoded although the baselines' loss never reads them.

Not in the ratio: the symmetric loss's shortcut for one hypothesis and one truth
(``losses._symmetric_loss``), which both paths take. Both start from the same weights and
take the same batches (data loading and collation included in the time, as in ``train``);
the script prints the crops per second of each (median over the steps after the first) and
the ratio, then how far apart their losses are: at the first step (same weights: rounding
only) and at any step (float32 rounding grows through the Adam steps). One torch thread,
as ``train`` uses on a CPU; the third line, ``kit, 2 threads``, is the kit's path on both
cores of the 2-core machine (``TrainConfig.num_threads=2``): the same arithmetic split
between the threads, so its losses differ from the kit's by rounding only.

The earlier path's loss is the kit's code with every slot (``every_slot=True``): the flat
layout costs it time, the kit's other changes to the loss (the reversed axis only where it
is used, one ``where`` in ``safe_norm``) save some. Against the code before issue 18, in one
process, interleaved, the two balance: 0.28 and 0.42 s against 0.30 and 0.40 s a batch of
the small preset (forward and backward, two runs).

Run: ``python benchmarks/bench_train.py`` (generates the tiny preset into a temporary
folder) or ``--data DIR`` for a dataset of ``stablepose generate``.
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import time
from contextlib import nullcontext
from dataclasses import replace
from unittest import mock

import numpy as np
import torch

from stablepose import losses
from stablepose import train as training
from stablepose.data.generate import generate
from stablepose.model.pointnet2 import SetAbstraction
from stablepose.model.profiles import get_profile
from stablepose.prepare import PreparedDataset, PrepareSettings, collate, prepare_dataset

TWO_THREADS = "kit, 2 threads"
THREADS = {"earlier": 1, "kit": 1, TWO_THREADS: 2}
"""Torch threads of each path: the kit's path also on both cores of the 2-core machine."""


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", help="dataset root; default: the tiny preset, generated")
    parser.add_argument("--steps", type=int, default=10, help="steps per path")
    parser.add_argument("--warmup", action="store_true", help="warm-up steps (patch loss only)")
    parser.add_argument("--network", default="cpu", choices=["tiny", "cpu", "paper"],
                        help="network size (default: cpu)")
    parser.add_argument("--method", default="stablepose", choices=training.METHODS,
                        help="the method trained (default: stablepose)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)

    with tempfile.TemporaryDirectory() as tmp:
        data = args.data or tmp
        if args.data is None:
            generate(tmp, preset="tiny", progress=False)
        config = training.default_config("cpu", profile=args.network, method=args.method)
        root = prepare_dataset(data, config.split, PrepareSettings(
            **config.prepare_settings_kwargs()), progress=False)
        datasets = {name: PreparedDataset(root, config.profile, config.seed,
                                          keep_records=name == "kit")
                    for name in ("earlier", "kit")}
        needed = max(datasets["kit"].record(i).n_poses for i in range(len(datasets["kit"])))
        config = replace(config, max_symmetries=max(get_profile(config.profile).max_symmetries,
                                                    needed - 1))
        torch.manual_seed(config.seed)
        objectives = {"kit": training._Objective(training._build_model(config), config)}
        objectives["earlier"] = copy.deepcopy(objectives["kit"])
        objectives["earlier"].object_only = False
        objectives["earlier"].every_slot = True
        for module in objectives["earlier"].modules():
            if isinstance(module, SetAbstraction):
                module.reference_path = True
        objectives[TWO_THREADS] = copy.deepcopy(objectives["kit"])
        datasets[TWO_THREADS] = datasets["kit"]
        optimizers = {name: torch.optim.Adam(o.parameters(), lr=config.lr,
                                             weight_decay=config.weight_decay)
                      for name, o in objectives.items()}

        B, n = config.batch_size, len(datasets["kit"])
        order = np.random.default_rng(config.seed).permutation(max(n, B * args.steps)) % n
        seconds = {name: [] for name in THREADS}
        differences = {name: [] for name in ("kit", TWO_THREADS)}
        for step in range(args.steps):
            items = order[step * B:(step + 1) * B]
            step_loss = {}
            for name, threads in THREADS.items():
                torch.set_num_threads(threads)
                ds = datasets[name]
                ds.set_epoch(1 + step * B // n)
                earlier_loss = (mock.patch.object(losses, "axis_rotation_loss",
                                                  losses.axis_rotation_by_matrices)
                                if name == "earlier" else nullcontext())
                start = time.perf_counter()
                with earlier_loss:
                    batch, targets = collate([ds[int(i)] for i in items])
                    total, _ = training.train_step(objectives[name], optimizers[name], batch,
                                                   targets, args.warmup)
                seconds[name].append(time.perf_counter() - start)
                step_loss[name] = total.item()
            torch.set_num_threads(1)
            for name, against in (("kit", "earlier"), (TWO_THREADS, "kit")):
                differences[name].append(abs(step_loss[name] - step_loss[against])
                                         / abs(step_loss[against]))
    # The first step of each path reads the files and warms the allocator: left out.
    rate = {name: B / float(np.median(s[1:])) for name, s in seconds.items()}
    print(f"cpu profile, {config.profile} network, {args.method}, batch {B}, {args.steps} "
          f"interleaved steps per path ({'warm-up' if args.warmup else 'full'} loss), {n} crops")
    print(f"{'path':<15} {'crops/s':>8} {'/ earlier':>9}")
    for name, r in rate.items():
        print(f"{name:<15} {r:8.1f} {r / rate['earlier']:9.2f}")
    print(f"ratio kit / earlier: {rate['kit'] / rate['earlier']:.2f}")
    for name, against in (("kit", "earlier"), (TWO_THREADS, "kit")):
        d = differences[name]
        print(f"losses, {name} against {against}: relative difference {d[0]:.1e} at the "
              f"first step, at most {max(d):.1e} over the {args.steps} steps")


if __name__ == "__main__":
    main()
