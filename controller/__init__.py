"""The controller. Importing the package points numba's kernel cache at its directory
(controller/numba_cache.py) before any module defines a kernel."""

from cdrpr.controller import numba_cache

numba_cache.configure()
