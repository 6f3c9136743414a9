"""Choices shared by the pose plan and the map, in a module that imports nothing heavy.

A map's dask worker unpickles its tasks by importing ``app.workflows.workspace``: when the
two tuples came from ``app.workflows.plan``, each worker also imported the planner's
closed loop (``hardware.tracker``, scipy.spatial), about 0.5 s of CPU a worker process
that its tasks never use.
"""

from __future__ import annotations

ORIENTATIONS: tuple[str, ...] = ("current", "vertical", "free-z")
MESH_ROBOTS = ("ur5",)
"""Arms whose collision meshes ship with example-robot-data (the UR5's)."""
