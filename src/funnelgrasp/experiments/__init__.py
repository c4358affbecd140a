"""Reproducible studies that the ``funnelgrasp`` command runs."""
