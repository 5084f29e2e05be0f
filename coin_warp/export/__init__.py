"""Exporting a fit: files for other tools, the fit drawn over its video, and a report page."""
