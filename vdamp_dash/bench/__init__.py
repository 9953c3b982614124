"""Benchmarks: ``vdamp bench paper|speed|soak|pipeline|dash``. Each prints a table; none is a test."""
