"""``era reproduce``: the paper's experimental section from one command (stages, experiments, report)."""
