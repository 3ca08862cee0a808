"""Public robot datasets: readers for their log formats and the metrics they are scored by.

Plain functions over text (no asyncio, no Numba); :mod:`mbotd.datasets.slam_log` feeds a log
through :class:`mbotd.slam.slam.Slam`.
"""
