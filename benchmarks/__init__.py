"""Benchmarks: ``python -m benchmarks.NAME [options] [--json | --out FILE]`` from the repository
root (how they run and what the JSON holds: :mod:`benchmarks._cli`; the one timing helper:
:mod:`benchmarks._timing`; the figures the docs quote: ``benchmarks/results/NAME.json``, put
into ``docs/benchmarks.md`` by :mod:`benchmarks.summary`). Never imported by ``tracker`` or
``workbench``.
"""
