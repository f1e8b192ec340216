"""Speed benchmarks of ssprisk (not part of the test suite; ``--quick`` modes are smoke-tested).

Run ``python -m benchmarks.<name> [--quick] [--out DIR]`` with name one of ``risk_kernels``,
``solvers``, ``paper_sizes``, ``monte_carlo``. Each writes a CSV, a markdown table and a
log-log plot into ``DIR`` (default ``benchmarks/out``).
"""
