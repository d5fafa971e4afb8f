"""The suite's hypothesis profile: no per-example deadline and no too-slow health check, since
the first example of a test may compile numba kernels and CI machines are shared (timings are
benchmarks' business, not tests')."""

from __future__ import annotations

from hypothesis import HealthCheck, settings

settings.register_profile("dcbrl", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("dcbrl")
