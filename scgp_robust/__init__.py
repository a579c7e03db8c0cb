"""scgp_robust: Single-Cluster Spectral Graph Partitioning as a replacement for RANSAC."""

__version__ = "0.1.0"
