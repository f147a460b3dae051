"""Flight records: one MCAP file per run, written as the run goes, read back as arrays (each chunk checked)."""

from vitlctl.records.mcap_log import McapRecorder, read_log_arrays, read_topics
from vitlctl.records.reader import LogHealth, LogReadError, read_log

__all__ = ["LogHealth", "LogReadError", "McapRecorder", "read_log", "read_log_arrays", "read_topics"]
