"""Limits on the work a user may ask for on the command line (docs/limits.md lists every limit).

Plain numbers, so the command line states them in its options without loading a model.
"""

#: the most worker processes `pm3rrr run` starts (each holds its variants' functions, ~0.3 GB for im)
MAX_RUN_WORKERS = 16
#: the most local worker processes a sweep starts
MAX_SWEEP_WORKERS = 256
