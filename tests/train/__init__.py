"""Tests of the training scripts in ``train/``."""
