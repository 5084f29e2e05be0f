"""The global optimisation: loss terms, COIN-SDS and the fitter.

Loss terms (``terms``), their plain-torch references, COIN-SDS (``coin_sds``, with its evidence
S and M from ``sds_evidence``), and the fitter (``fitter``: the three stages over ``windows`` of
the ``variables``, started by ``init``, saved by ``checkpoint``; scored by ``coin_warp.eval``).
"""
