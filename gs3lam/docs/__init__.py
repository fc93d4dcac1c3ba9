"""Reference pages generated from the code itself, so that they cannot drift from it.

``python -m gs3lam.docs`` (from a checkout) rewrites ``docs/api.md`` from the rasterizer's
docstrings and ``docs/config.md`` from the config schema; ``--check`` only compares.
"""

from gs3lam.docs.api_reference import render_api_reference
from gs3lam.docs.config_reference import render_config_reference

__all__ = ["render_api_reference", "render_config_reference"]
