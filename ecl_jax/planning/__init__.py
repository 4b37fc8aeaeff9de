"""Geodesic distance on grids, frontiers and the explorer's selection rules, the local policy."""
