"""Test-wide settings: ``import lanebench`` first, which sets one BLAS thread before numpy loads
(lanebench/__init__.py, the one place that setting lives), as the runner's workers use."""

import lanebench  # noqa: F401
