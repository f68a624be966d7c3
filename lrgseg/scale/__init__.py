"""Segmentation at survey scale: LAS/LAZ streamed in chunks, tiles on every core or on a Dask cluster.

* :mod:`~lrgseg.scale.binning`: points binned into XY tiles in a file on disk, read back a tile at a time;
* :mod:`~lrgseg.scale.executor`: tiles as tasks (this process, a process pool, Dask);
* :mod:`~lrgseg.scale.stitch`: one id for an instance across tile borders, whatever the finishing order;
* :mod:`~lrgseg.scale.tiled`: the two front ends (a cloud in memory, LAS/LAZ files) and the automatic tile size;
* :mod:`~lrgseg.scale.merge`: big merges built from a real sample, for benchmarks.
"""
