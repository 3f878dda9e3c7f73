"""Benchmarks of otm's training loop (``make bench``); not part of the installed package."""
