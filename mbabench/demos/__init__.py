"""Demonstrations: the zarr store (DP3's layout), training windows, and demo generation."""
