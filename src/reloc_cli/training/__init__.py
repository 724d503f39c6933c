"""Training: ``loop.train(TrainConfig) -> TrainResult``; ``config`` and ``options`` hold
the configuration (no torch), ``checkpoint`` and ``run_folder`` what a run writes."""
