"""The package's version, in a module of its own so that any module can import it at the top.

``residual_mppi_gym/__init__.py`` re-exports it; the files this package writes record it
(``package_version`` of model and dataset files, ``versions`` of run directories and manifests).
"""

__version__ = "0.1.0"
