"""Gymnasium environments built on :mod:`sbgrasp.sim`."""
