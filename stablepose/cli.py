"""The ``stablepose`` command. Each verb is a small function here that calls the library.

Add a verb by writing ``_add_<verb>(subparsers)`` that registers its parser with
``set_defaults(func=...)`` and listing it in ``_VERBS``. Heavy imports stay inside the
handlers so that ``stablepose --help`` is instant.
"""

from __future__ import annotations

import argparse
import sys


def _run_stability(args: argparse.Namespace) -> int:
    from stablepose.primitives import stability_table

    print(stability_table(n_points=args.points, seed=args.seed))
    return 0


def _add_stability(sub) -> None:
    p = sub.add_parser(
        "stability",
        help="geometric stability of canonical shapes: eigenvalues, slippable DoFs, score",
        description="Sample canonical shapes with normals and print the eigenvalues of their "
                    "6x6 stability covariance, the number of slippable DoFs and the score.")
    p.add_argument("--points", type=int, default=2000, help="points sampled per shape")
    p.add_argument("--seed", type=int, default=0, help="random seed for sampling")
    p.set_defaults(func=_run_stability)


def _run_generate(args: argparse.Namespace) -> int:
    from stablepose.data.generate import generate

    meta = generate(args.out, preset=args.preset, seed=args.seed, models=args.models,
                    workers=args.workers, progress=not args.quiet)
    if not args.quiet:
        for split, c in meta["counts"].items():
            print(f"{split}: {c['scenes']} scenes, {c['frames']} frames, "
                  f"{c['instances']} object instances")
        print(f"dataset written to {args.out}")
    return 0


def _add_generate(sub) -> None:
    p = sub.add_parser(
        "generate",
        help="generate a synthetic BOP dataset (depth, masks, patch labels) of CAD-like parts",
        description="Render random tabletop scenes of the built-in parts (or of the meshes of a "
                    "BOP models folder) with a Kinect-like sensor model and write a BOP "
                    "dataset with train_synt and test splits. Resumable: rerun the same "
                    "command to finish a killed run; the same seed gives the same bytes.")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--preset", choices=["tiny", "small", "full"], default="tiny",
                   help="tiny: seconds, for CI; small: a CPU afternoon (thousands of object "
                        "crops); full: T-LESS scale (tens of thousands)")
    p.add_argument("--seed", type=int, default=0, help="master random seed")
    p.add_argument("--models", default=None,
                   help="a BOP models/ folder (models_info.json + obj_*.ply meshes) to use "
                        "instead of the built-in parts")
    p.add_argument("--workers", type=int, default=1, help="processes generating scenes")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=_run_generate)


def _run_train(args: argparse.Namespace) -> int:
    from stablepose.data.trees import resolve_layout
    from stablepose.train import default_config, train

    config = default_config(
        args.profile, profile=args.network,
        split=args.split or resolve_layout(args.data).train_split, epochs=args.epochs,
        seed=args.seed, group_size=args.group_size, strategy=args.strategy,
        symmetric=args.backprop, max_samples=args.max_samples, batch_size=args.batch_size,
        patch_losses=False if args.no_patch_losses else None,
        context=False if args.no_context else None, method=args.method)
    summary = train(args.data, args.out, config, resume=args.resume, progress=not args.quiet)
    if not args.quiet and summary["final"] is not None:
        final = summary["final"]
        print(f"{summary['epochs']} epochs, train loss {final['train_loss']:.4f}, val loss "
              f"{final['val_loss']:.4f}; run in {summary['run_dir']}")
    return 0


def _add_train(sub) -> None:
    p = sub.add_parser(
        "train",
        help="train StablePoseNet on a BOP dataset (resumable, torchrun for several processes)",
        description="Prepare the dataset's samples (patches, stable groups; cached next to the "
                    "data), then train with the paper's recipe: patch losses alone for the "
                    "warm-up epochs, then every loss; Adam with a step learning-rate decay "
                    "(the authors' release's optimiser). "
                    "Writes config.json, metrics.csv, last.pt and best.pt to --out. Run it "
                    "under 'python -m torch.distributed.run --nproc_per_node N -m "
                    "stablepose.cli train ...' for data-parallel training.")
    p.add_argument("--data", required=True,
                   help="BOP dataset root (from 'generate', or a T-LESS / LM-O tree)")
    p.add_argument("--split", default=None,
                   help="training split (default: the root's: train_synt, else train_pbr, "
                        "else train_primesense)")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--profile", choices=["tiny", "cpu", "paper"], default="tiny",
                   help="training defaults and network size: tiny (seconds), cpu (the tiny "
                        "network, 180 epochs on the small preset, about 80 min on one "
                        "thread), paper (published sizes)")
    p.add_argument("--network", choices=["tiny", "cpu", "paper"], default=None,
                   help="network size (default: the profile's; 'cpu' is the wider network "
                        "the cpu profile trained before it took the tiny one)")
    p.add_argument("--epochs", type=int, default=None, help="epochs (default: the profile's)")
    p.add_argument("--batch-size", type=int, default=None,
                   help="objects per step over all processes (default: the profile's)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    p.add_argument("--no-patch-losses", action="store_true",
                   help="ablation: no point-to-plane / point-to-axis losses (and no warm-up)")
    p.add_argument("--no-context", action="store_true",
                   help="ablation: no inter-patch context feature")
    p.add_argument("--method", choices=["stablepose", "pointnet2", "pointnet2_sym"], default=None,
                   help="stablepose (default); pointnet2, the paper's PointNet++ "
                        "direct-regression baseline (same encoder on the whole object cloud, "
                        "DenseFusion's dense point loss); or pointnet2_sym, the kit's variant "
                        "of it with StablePose's symmetry handling")
    p.add_argument("--backprop", choices=["all", "best"], default=None,
                   help="discrete symmetry: optimal assignment of all hypotheses (the paper) "
                        "or the best one only (ablation)")
    p.add_argument("--group-size", type=int, default=None,
                   help="patches per group k (paper: 3; its ablation: 1, 2, 5)")
    p.add_argument("--strategy", choices=["stability", "size", "distance"], default=None,
                   help="how groups are chosen (default: stability)")
    p.add_argument("--max-samples", type=int, default=None,
                   help="train on at most this many samples (a seeded subset)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bars or summary")
    p.set_defaults(func=_run_train)


def _run_demo(args: argparse.Namespace) -> int:
    from stablepose.demo import run_demo

    result = run_demo(seed=args.seed, out=args.out, checkpoint=args.checkpoint, icp=args.icp)
    print(f"scene seed {args.seed}: {len(result.objects)} parts, T-LESS camera, default "
          f"sensor noise; detections = ground-truth visible masks; network {result.checkpoint}")
    print(result.report())
    return 0


def _add_demo(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="render a scene, estimate every part's pose with the shipped network, score it",
        description="Render a tabletop scene of 4-6 library parts (Kinect-like noise, T-LESS "
                    "camera), use the ground-truth visible masks as detections, run StablePose "
                    "with the small checkpoint shipped in the package (or --checkpoint), print "
                    "per-object errors and the route each took, and write OUT/demo.png. "
                    "Seconds on a laptop CPU; no downloads.")
    p.add_argument("--seed", type=int, default=0, help="scene seed")
    p.add_argument("--out", default="stablepose_demo", help="folder for demo.png")
    p.add_argument("--icp", action="store_true", help="refine the poses with ICP")
    p.add_argument("--checkpoint", default=None,
                   help="run folder or checkpoint of 'stablepose train' (default: the shipped "
                        "one)")
    p.set_defaults(func=_run_demo)


def _run_reproduce(args: argparse.Namespace) -> int:
    from stablepose.experiments import format_table, reproduce

    command = "stablepose " + " ".join(sys.argv[1:]) if sys.argv[1:] else None
    result = reproduce(args.profile, args.out or f"reproduce_{args.profile}", data=args.data,
                       seed=args.seed, progress=not args.quiet, command=command,
                       variants=args.variants.split(",") if args.variants else None,
                       classical=(None if args.classical is None else [] if args.classical == "none"
                                  else args.classical.split(",")),
                       epochs=args.epochs, max_samples=args.max_samples,
                       max_classical_targets=args.max_classical_targets,
                       category=args.category)
    print(f"report: {result['report']} ({result['seconds']:.0f} s)")
    print(format_table(result["main"]))
    print()
    print(format_table(result["ablation"], seconds=False))
    if result["options"]:
        print()
        print(format_table(result["options"], seconds=False))
    if result["category"] is not None:
        from stablepose.category import format_category_table

        print()
        print(format_category_table(result["category"]), end="")
    return 0


def _add_reproduce(sub) -> None:
    p = sub.add_parser(
        "reproduce",
        help="the paper's tables and figures: generate, train every variant, evaluate, report",
        description="Generate the profile's synthetic dataset (unless --data), train StablePose, "
                    "its ablations and the PointNet++ baseline, evaluate them and the classical "
                    "peers (PPF, FPFH) on the test split (SiSo and ViVo ADI / VSD, ADD(-S) "
                    "recalls), and write "
                    "OUT/report.md with CSVs and figures. Resumable: rerun the same command to "
                    "finish a killed run; complete runs are not trained again.")
    p.add_argument("--profile", choices=["tiny", "cpu", "paper"], default="tiny",
                   help="tiny: minutes (CI-sized data and network); cpu: the small preset, "
                        "hours on a CPU; paper: the full preset and the published recipe")
    p.add_argument("--data", default=None,
                   help="an existing BOP dataset root: the kit's (train_synt + test) or a "
                        "T-LESS / LM-O tree as BOP ships it (data_scripts/download_bop.py); "
                        "default: generate the profile's preset under OUT/data")
    p.add_argument("--out", default=None, help="output folder (default: reproduce_PROFILE)")
    p.add_argument("--seed", type=int, default=0, help="seed of data, training and evaluation")
    p.add_argument("--variants", default=None,
                   help="comma-separated variants to train (default: all), e.g. "
                        "stablepose,pointnet2,no_patch_pose")
    p.add_argument("--classical", default=None,
                   help="comma-separated classical peers (ppf, fpfh; default: both; 'none': skip)")
    p.add_argument("--epochs", type=int, default=None, help="epochs of every variant")
    p.add_argument("--max-samples", type=int, default=None,
                   help="train every variant on at most this many samples (a seeded subset)")
    p.add_argument("--max-classical-targets", type=int, default=None,
                   help="cap on the classical peers' test targets")
    p.add_argument("--category", action="store_true",
                   help="also the category-level experiment on unseen instances (the paper's "
                        "Table 4; as 'stablepose category', in OUT/category), in the report")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_run_reproduce)


def _run_category(args: argparse.Namespace) -> int:
    from stablepose.category import format_category_table, run_category

    table = run_category(args.profile, args.out or f"category_{args.profile}", seed=args.seed,
                         epochs=args.epochs, progress=not args.quiet)
    print(format_category_table(table), end="")
    return 0


def _add_category(sub) -> None:
    p = sub.add_parser(
        "category",
        help="category-level pose on unseen instances (the paper's Table 4): generate, "
             "train, evaluate",
        description="Generate procedural part categories (training instances in train_synt, "
                    "unseen instances in test), train StablePose and the PointNet++ baseline "
                    "on the training instances, evaluate both on the unseen ones with "
                    "10deg10cm, IoU25, R_err and T_err, and write OUT/category.csv, "
                    "OUT/category_table.csv and OUT/category.md beside the paper's Table 4. "
                    "A rerun reuses the dataset and finished runs.")
    p.add_argument("--profile", choices=["tiny", "cpu", "paper"], default="tiny",
                   help="tiny: minutes; cpu: the small preset, hours on a CPU; paper: full")
    p.add_argument("--out", default=None, help="output folder (default: category_PROFILE)")
    p.add_argument("--seed", type=int, default=0, help="seed of data, training and evaluation")
    p.add_argument("--epochs", type=int, default=None,
                   help="epochs of both methods (default: the profile's); StablePose's first "
                        "warm-up epochs train the patch losses only")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_run_category)


_VERBS = [_add_stability, _add_generate, _add_train, _add_demo, _add_reproduce, _add_category]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="stablepose",
        description="StablePose kit: 6D object poses from geometrically stable patches.")
    from stablepose import __version__

    parser.add_argument("--version", action="version", version=f"stablepose {__version__}")
    sub = parser.add_subparsers(title="verbs", dest="verb", metavar="VERB")
    for add in _VERBS:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError) as exc:  # OSError: missing files, --out on a file, ...
        print(f"stablepose {args.verb}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
