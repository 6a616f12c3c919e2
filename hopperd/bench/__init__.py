"""Benchmarks run by `hopperd bench NAME`: one module per figure set, each `main(argv)` ending with one JSON line."""
