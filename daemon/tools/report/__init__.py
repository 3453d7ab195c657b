"""``trinav report``: the paper's Table 1 and Figure 1 for the user's own logs.

voyage (the pipeline over the logs, the table, the figures, report.md) ← html (report.html)
← command (the command line: ``trinav report``).
"""
