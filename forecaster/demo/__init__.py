"""The one-command demo: the bundled clip, the run, its scoring and its report.

May import anything below it; nothing imports it.
"""
