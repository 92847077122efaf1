"""Self-contained HTML reports: figures embedded, tables, parameters, software versions."""

from hydrohaptic.report.page import Report, figure_to_data_uri, software_versions

__all__ = ["Report", "figure_to_data_uri", "software_versions"]
