"""Flight records: one MCAP file per run, written as the run goes, read back as arrays."""

from vitlctl.records.mcap_log import McapRecorder, read_topics

__all__ = ["McapRecorder", "read_topics"]
