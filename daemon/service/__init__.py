"""The service edges: what `trinav run` needs around the core.

daemon (the loop: inputs, clock, pipeline, outputs), outputs (serial, UDP, TCP, Signal K
sinks), acknowledge (the ACK/ACN input), state (the window kept across restarts), status
(the status file and `trinav status`), notify (sd_notify), logs (journald logging).
"""
