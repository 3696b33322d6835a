"""ERA: Event-Retrieve-Action, interpretable retrieval-based decisions for UAV avoidance."""

__version__ = "0.1.0"
