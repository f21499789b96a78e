"""Benchmark harness: the paper's tables (TSR / SSR %) over tasks x settings x ablations, in simulation."""
