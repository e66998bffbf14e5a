"""Benchmarks shipped with the package, so that ``laserkit bench`` runs them from any install.

Each module has ``run(quick=False, progress=None) -> dict`` and ``markdown(result) -> str``.
The scripts in the repository's ``benchmarks/`` folder call these and write docs/.
"""
