"""Experiments over the engines: basin boundary, convergence rate, heatmaps, switching."""
