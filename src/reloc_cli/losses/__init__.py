"""Losses of the paper (docs/losses.md maps each equation).

- ``terms``: the terms as data (``TERMS``), the loss spec and its parser, the run's plan;
  ``options``: their weights and thresholds (both without torch).
- ``combined``: ``compute_loss`` for a TrainBatch, and each term's function over a step.
- ``reprojection``: Eq. 1 (rep), Eq. 2-3 (ang), DSAC++'s constant-depth targets
  and DSAC*'s invalid-prediction handling (rep+init); ``multiview``: Eq. 4, efficient
  form; ``photometric``: Eq. 5-7; pure functions of tensors.
- ``batch``: the sampler -> losses contract.
"""
