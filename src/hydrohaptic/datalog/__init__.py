"""Run logs as MCAP files (JSON messages with JSON schemas, readable by Foxglove).

>>> from hydrohaptic.datalog import LogWriter, read_log
"""

from hydrohaptic.datalog.mcap_log import (
    SCHEMAS,
    LogData,
    LogError,
    LogWriter,
    read_log,
)

__all__ = ["SCHEMAS", "LogData", "LogError", "LogWriter", "read_log"]
