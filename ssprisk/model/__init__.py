"""The transient MDP model: :class:`SSP`, its sparse storage, validation and small examples.

Owns the SSP (:mod:`~ssprisk.model.mdp`), its padded and ragged transition atoms
(:mod:`~ssprisk.model.atoms`), the validation of user input (:mod:`~ssprisk.model.validation`),
tables of transition records (:mod:`~ssprisk.model.records`) and small reference models
(:mod:`~ssprisk.model.examples`). May import :mod:`ssprisk.errors` and :mod:`ssprisk.runtime`.
"""

from ssprisk.model.examples import chain_ssp, deterministic_ssp, one_state_example, random_ssp
from ssprisk.model.mdp import SSP, check_ssp
from ssprisk.model.records import TransitionArrays, transition_arrays

__all__ = [
    "SSP",
    "check_ssp",
    "TransitionArrays",
    "transition_arrays",
    "one_state_example",
    "chain_ssp",
    "deterministic_ssp",
    "random_ssp",
]
