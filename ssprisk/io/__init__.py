"""Importers and exporters: PRISM/Storm models, Storm's DRN format, Gymnasium environments.

stormpy and gymnasium are optional dependencies, imported on first use. May import
:mod:`ssprisk.model`, :mod:`ssprisk.runtime` and the foundation modules.
"""

from ssprisk.io.gym import from_gymnasium
from ssprisk.io.storm import build_prism, from_prism, from_storm, to_drn

__all__ = ["from_prism", "build_prism", "from_storm", "to_drn", "from_gymnasium"]
