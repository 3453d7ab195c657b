"""The tools around the daemon: replay, report, simulate, validate, demo.

replay (recorded logs at wall rate), report (tables and figures of a voyage), simulator
and simulate (error models and simulated logs), montecarlo and validate (the validation
matrix), demo (the live table), progress (a progress bar on stderr).
"""
