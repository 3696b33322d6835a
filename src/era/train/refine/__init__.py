"""Online refinement: the run (``run``), its config and modes (``config``), the per-step learner
(``learner``), what a run writes (``outputs``) and its resumable state (``state``)."""
