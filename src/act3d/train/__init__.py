"""Training: ``train(config) -> TrainResult`` behind ``act3d train``, the quickstart and the benchmark.

- :mod:`act3d.train.config`          ``TrainConfig`` (data, optim, log, checkpoint, model) and its loader
- :mod:`act3d.train.training_data`            data checks, train / validation split, batch -> model inputs
- :mod:`act3d.train.sampling`        ``StepBatches``: batch ``s`` of rank ``r`` is a function of (seed, s, r)
- :mod:`act3d.train.optim`           AdamW, learning-rate schedule, bf16 switch
- :mod:`act3d.train.validation`      offline metrics on held-out demos
- :mod:`act3d.train.distributed`     DDP process group, collectives
- :mod:`act3d.train.features`        frozen-backbone feature cache
- :mod:`act3d.train.checkpoint`      checkpoints: save, load, exact resume, ``resolve_pretrained_model``
- :mod:`act3d.train.loop`            ``train``: the loop, logging, checkpoints
- :mod:`act3d.train.local_processes` ``train_in_processes``: N DDP processes on this machine

Submodules are imported explicitly, so importing this package is cheap.
"""
