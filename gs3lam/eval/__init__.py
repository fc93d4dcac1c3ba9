"""Evaluation: trajectory error, image and depth quality, semantic IoU."""
