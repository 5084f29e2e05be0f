"""Runs of the fitter over many inputs.

``dataset`` fits every observations bundle below a folder, surviving any one bad sequence and
resuming where a previous run stopped.
"""
