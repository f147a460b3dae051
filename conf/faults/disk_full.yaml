# The log's disk is full from 30 s (a file-size limit on the process that writes it): the recorder
# says so on /recording, the failsafe lands where the vehicle is, metrics come from what was logged.
# (vitlctl/config/faults.py documents every key; override any: faults.at_s=12)
defaults:
  - /schema/faults/default@_here_
  - _self_

kind: disk_full
at_s: 30.0
