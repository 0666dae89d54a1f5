"""Benchmarks behind `dclpp-dist bench`; each module has `register(subparsers)` and prints JSON last."""
