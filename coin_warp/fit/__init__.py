"""The global optimisation: loss terms (``terms``) and their plain-torch references."""
