"""Observations (the one validated input), adapters for real tools' outputs, the synthetic world."""
