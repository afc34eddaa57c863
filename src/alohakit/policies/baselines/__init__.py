"""The paper's baselines (Section VI, Table I): BC-ConvMLP, VINN (on BYOL features), BeT and
RT-1, each a config with ``paper`` and ``cpu`` presets (``configs``), a ``build_*`` function,
a loss and a Policy wrapper; ``history`` holds the observation windows of the history-based
ones."""
