"""Generators of test data for the tests and benchmarks (not part of the add-on): procedural BVH motion
(bvh_writer) and the synthetic ground-truth puppet (synthetic_puppet). Importable as `testdata` with
tests/ on sys.path (both suites' conftest.py put it there)."""
