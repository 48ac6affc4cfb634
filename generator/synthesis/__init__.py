"""Stages 5-6 and their check: LMI synthesis, realization of the controller, verification."""
