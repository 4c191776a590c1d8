"""Execution backends: ``sim`` (PyBullet with physics) and ``ur10`` (ur_rtde).

The contract and its named features are in :mod:`tamp.backends.base`; the
CLI opens a backend by name through :mod:`tamp.backends.registry`.
"""
