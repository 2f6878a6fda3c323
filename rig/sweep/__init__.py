"""Sweeps: many lockstep runs from one file, batched on a local process pool or Ray.

spec (the file) → plan (runs, configs resolved and keyed) → engines (batches of
worker.run_batch) → execute (resume, results.csv, timings.csv, summary.md).
"""
