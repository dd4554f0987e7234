"""The test suite; a package so that benchmarks can share its helpers (tests/truth.py)."""
