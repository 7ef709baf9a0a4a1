"""Datasets: nuScenes v1.0 (images, calibration, poses, GT vectors from the map expansion)."""
