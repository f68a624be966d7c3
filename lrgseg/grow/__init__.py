"""Region growing: the engine's state, the network and its checkpoints, the search strategies and
what happens to the labels after growing."""

#: The search strategies of paper section III-E (see :mod:`lrgseg.grow.search`).
STRATEGIES = ("greedy", "restart-np", "restart-ml", "beam-np", "beam-ml")
