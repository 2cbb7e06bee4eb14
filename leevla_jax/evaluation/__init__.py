"""Closed-loop evaluation: protocol, jitted and Python-loop rollouts, results, videos, heatmaps."""
