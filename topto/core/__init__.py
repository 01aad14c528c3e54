"""The core layer: the phase-plane grid, the problem and its constraints, time laws,
measurements, kinematic limits and the safety check, and topto's errors.

Nothing here imports another layer of topto (see docs/architecture.md).
"""
