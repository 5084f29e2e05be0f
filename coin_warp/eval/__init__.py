"""Evaluation in the field's protocol: the metrics, the alignment they share and the paper's tables.

The metrics (``metrics``: W-MPJPE, WA-MPJPE, PA-MPJPE, W-RJE, ACCEL, the EMDB 100-frame chunks,
RTE, ROE, camera ATE / ATE-S / CAM ACCEL, scale error, foot skating; one entry point
``evaluate``), the alignment (``align``: Umeyama) and the tables (``tables``: markdown, CSV,
JSON and bar charts). docs/eval.md defines each.
"""

from coin_warp.eval.metrics import METRIC_LABELS, evaluate

__all__ = ["METRIC_LABELS", "evaluate", "write_tables"]


def write_tables(rows, out_dir, *, charts: bool = True):
    """The paper's tables of per-(sequence, method) metric rows: coin_warp.eval.tables.write_tables."""
    from coin_warp.eval.tables import write_tables as write

    return write(rows, out_dir, charts=charts)
