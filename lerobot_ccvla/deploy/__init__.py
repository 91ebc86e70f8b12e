"""Deploying a trained CC-VLA: the slow–fast loop (asynchronous chunks over a fast controller).

Plain numpy, like :mod:`lerobot_ccvla.control`: :class:`ChunkScheduler` turns asynchronously arriving chunks
into one action per control step (request timing from the measured latency, stale-head alignment, blending,
a safe hold when starved).
"""

from lerobot_ccvla.deploy.chunk_scheduler import ChunkScheduler, SchedulerConfig, SchedulerStats

__all__ = ["ChunkScheduler", "SchedulerConfig", "SchedulerStats"]
