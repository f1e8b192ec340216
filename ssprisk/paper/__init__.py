"""Reproducing the paper: Table 1, its claims, the sensitivity study, the model panel, figures.

Owns the paper's table next to ours (:mod:`~ssprisk.paper.reproduction`), the nine candidate
models of the missing figures and the random-map study (:mod:`~ssprisk.paper.variants`), the
figures (:mod:`~ssprisk.paper.figures`, matplotlib on first use), the per-cell maps of J* and of
the nominal and worst-case visits (:mod:`~ssprisk.paper.value_maps`, matplotlib too), the exact
cost distributions of several policies side by side and their exceedance curves
(:mod:`~ssprisk.paper.cost_distributions`, matplotlib too), the diagram of the candidate models
next to an obstacle (:mod:`~ssprisk.paper.model_diagrams`), static EVaR's bracket closing over
beta (:mod:`~ssprisk.paper.evar_bracket`) and the stored data (``ssprisk/paper/data``). May import
everything except :mod:`ssprisk.cli`.
"""

from ssprisk.paper.reproduction import (
    PAPER_RISKS,
    bound_table,
    paper_claims,
    paper_table,
    sensitivity,
    table1,
    table1_markdown,
)
from ssprisk.paper.variants import MODEL_VARIANTS, model_panel, random_map_study, stored_study

__all__ = [
    "PAPER_RISKS",
    "paper_table",
    "table1",
    "table1_markdown",
    "paper_claims",
    "sensitivity",
    "bound_table",
    "MODEL_VARIANTS",
    "model_panel",
    "random_map_study",
    "stored_study",
]
