"""Region growing: the engine's state, the network and its checkpoints, the search strategies and
what happens to the labels after growing."""

#: The search strategies of paper section III-E (see :mod:`lrgseg.grow.search`).
STRATEGIES = ("greedy", "restart-np", "restart-ml", "beam-np", "beam-ml")

#: Greedy regions grown in lockstep by default, one forward pass per step for all of them (see
#: :func:`lrgseg.grow.search.grow_greedy`).  1 (one after another): with 8, measured on 20 mOSD
#: test scans with ``rgbd``, PRC fell from .64-.67 (three sampling seeds) to .56, mIoU from .90-.91 to .88.
BATCH_REGIONS = 1
