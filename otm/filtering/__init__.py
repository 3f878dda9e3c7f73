"""Filtering with conditional transport maps (eq. max-min-OT-FPF)."""
