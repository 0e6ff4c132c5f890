"""Offline replay engine, scenarios, baselines, metrics, reports and micro-benchmarks."""
