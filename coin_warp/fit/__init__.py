"""The global optimisation: loss terms (``terms``), their plain-torch references, and COIN-SDS
(``coin_sds``, with its evidence S and M from ``sds_evidence``)."""
