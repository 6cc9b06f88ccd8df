"""``act3d train``: train from a named config (``act3d/configs/``) or file, with ``--set`` overrides.

    act3d train --config cpu-quickstart --set data.paths=demos.hdf5 --out runs/quick
    act3d train --resume --out runs/quick                 # continue from runs/quick/checkpoints/last
    act3d train --resume --extend --out runs/quick --set optim.steps=3000   # more steps: the cosine restarts
    act3d train --procs 2 --config cpu-quickstart --set optim.batch_size=4 ...   # 2 DDP processes here
    torchrun --nproc_per_node 4 -m act3d.cli train --config paper-multi-task --set data.paths=...
"""

from __future__ import annotations

import argparse

from act3d.errors import ConfigError


def register(subparsers) -> None:
    parser = subparsers.add_parser("train", help="train an Act3D model (checkpoints, TensorBoard, validation)")
    parser.add_argument("--config", help="named config (cpu-quickstart, paper-single-task, "
                                         "paper-multi-task) or a .json / .toml file; with --resume: optional, "
                                         "default the checkpoint's own config")
    parser.add_argument("--set", dest="overrides", nargs="+", default=[], metavar="KEY=VALUE",
                        help="overrides, e.g. optim.lr=3e-4 model.embedding_dim=120 data.paths=a.hdf5,b.hdf5 "
                             "(values are JSON, else strings)")
    parser.add_argument("--out", help="output folder (config output_dir): checkpoints/, logs/, feature_cache/")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in <out>/checkpoints/last exactly (same optim.steps for a cosine)")
    parser.add_argument("--extend", action="store_true",
                        help="with --resume and a larger optim.steps: extend the run; a cosine learning rate "
                             "restarts at the resume step from optim.lr and decays to 0 at the new optim.steps")
    parser.add_argument("--procs", type=int, default=1,
                        help="data-parallel processes on this machine (DDP; optim.batch_size is per process)")
    parser.set_defaults(func=_train)


def _train(args: argparse.Namespace) -> int:
    from act3d.train.config import load_train_config
    from act3d.train.local_processes import train_in_processes
    from act3d.train.resume import extend_run, resume_config

    if args.extend and not args.resume:
        raise ConfigError("--extend: needs --resume (it extends an existing run)")
    if args.config is None:
        if not args.resume:
            raise ConfigError("--config: required (a named config or a file) unless --resume")
        if not args.out:
            raise ConfigError("--out: required with --resume and no --config (the run to continue)")
        config = resume_config(args.out, args.overrides)
    else:
        config = load_train_config(args.config, args.overrides)
        if args.out:
            config.output_dir = args.out
    if args.extend:
        config = extend_run(config)
    train_in_processes(config, args.procs, resume=args.resume)
    return 0
